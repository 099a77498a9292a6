"""Figures of one rollout: the seed's time-series panels, stick figures along the member, a GIF.

Every function takes the ``(Summary, Trace)`` of a rollout run with
``SimConfig(output="trace")`` and the :class:`SimParams` it ran with. Link positions come from
``trace.q``, ``trace.support`` and ``trace.handhold`` through :func:`jaxbrach.chain` and
:func:`jaxbrach.points`. Figures are drawn on matplotlib's Agg canvas without touching pyplot's
global state, and files are written atomically.
"""

from __future__ import annotations

import functools
import math
import textwrap

import jax
import jax.numpy as jnp
import numpy as np

from ..io.atomic import atomic_output
from ..physics.body import body_of
from ..sim.config import FAILURES, SimConfig, SimParams, Summary, Trace

LINK_COLORS = ("#1d4f91", "#e3842b")  # physical link 0 (holds at the start), link 1
TAIL_COLOR = "#2a9d5c"
THETA_COLOR, ALPHA_COLOR, TAU_COLOR, LIMIT_COLOR = "#1d4f91", "#e3842b", "#2a7f62", "#c0392b"
MEMBER_COLOR, GRASP_COLOR = "#6b6b6b", "#111111"


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _wrap(fig, text: str, points: float) -> str:
    return textwrap.fill(text, int(fig.get_figwidth() * 120 / points))


def _title(fig, text: str | None, default: str):
    fig.suptitle(_wrap(fig, text or default, 11), fontsize=11, x=0.01, ha="left")


def _map_size(x_span: float, y_span: float, *, max_width: float, max_height: float, margin):
    """Figure size (in) for a map drawn at equal aspect: at most 4 in per m, within the bounds."""
    scale = min(4.0, max_width / x_span, max_height / y_span)
    return max(5.0, scale * x_span + margin[0]), scale * y_span + margin[1]


def _save(fig, path: str | None, dpi: int = 110):
    if path is not None:
        with atomic_output(path) as tmp:
            fig.savefig(tmp, dpi=dpi)
    return fig


def link_positions(trace: Trace, robot, swap: str = "physical") -> np.ndarray:
    """Global handhold, elbow and free-gripper positions (m) of every sample, shape (T, 3, 2);
    with a tail, its tip too, shape (T, 4, 2).

    ``swap`` must be the ``SimConfig.swap`` the trace was run with (``"relabel"`` keeps the
    start's link parameters on every swing).
    """

    return np.asarray(_positions(robot, trace.q, trace.support, trace.handhold, swap=swap))


@functools.partial(jax.jit, static_argnames="swap")
def _positions(robot, q, support, handhold, *, swap):
    body = body_of(robot)

    def one(q, support, handhold):
        p = body.points(body.chain(robot, support if swap == "physical" else 0), q)
        return jnp.stack(
            [handhold, handhold + p.elbow, handhold + p.gripper, *(handhold + x for x in body.strikers(p))]
        )

    return jax.vmap(one)(q, support, handhold)


def _samples(summary: Summary, trace: Trace) -> int:
    """Number of trace samples up to the end of the rollout (later samples are frozen)."""
    t = np.asarray(trace.t)
    after = np.nonzero(t >= float(summary.end_time) - 1e-6)[0]
    return int(after[0]) + 1 if after.size else t.size


def _grasps(summary: Summary):
    k = int(summary.strides)
    return np.asarray(summary.grasp_times)[:k], np.asarray(summary.grasp_points)[:k]


def _outcome(summary: Summary) -> str:
    k = int(summary.strides)
    peaks = np.atleast_1d(np.asarray(summary.max_abs_torque))
    peak = f"peak |τ| {float(peaks[0]):.2f} N m" + (f" (tail {float(peaks[1]):.2f})" if peaks.size > 1 else "")
    if bool(summary.success):
        first = float(np.asarray(summary.grasp_times)[0])
        what = f"bar at {first:.2f} s" if k == 1 else f"{k} strides in {float(summary.end_time):.2f} s"
        return f"{what}, {peak}"
    why = FAILURES[int(summary.failure)].replace("_", " ")
    return f"{k} strides, then {why} at {float(summary.end_time):.2f} s, {peak}"


def _broken(t, stride, *values):
    """Insert NaN where the stride changes, so lines do not join across a grasp's relabelling."""
    cut = np.nonzero(np.diff(stride) != 0)[0] + 1
    return [np.insert(np.asarray(v, dtype=float), cut, np.nan) for v in (t, *values)]


def _mark_grasps(axes, times, summary):
    for ax in axes:
        for t in times:
            ax.axvline(t, color=GRASP_COLOR, lw=0.8, ls=":", alpha=0.7, zorder=0)
    top = axes[0]
    for k, t in enumerate(times):
        top.annotate(
            f"{k + 1}",
            (t, 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(2, -2),
            textcoords="offset points",
            ha="left",
            va="top",
            fontsize=8,
        )
    if not bool(summary.success):
        end = float(summary.end_time)
        for ax in axes:
            ax.axvline(end, color=LIMIT_COLOR, lw=1.2, alpha=0.8)
        top.annotate(
            FAILURES[int(summary.failure)].replace("_", " "),
            (end, 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(-3, -12),
            textcoords="offset points",
            ha="right",
            va="top",
            fontsize=8,
            color=LIMIT_COLOR,
        )


def plot_panels(
    summary: Summary, trace: Trace, params: SimParams, *, title: str | None = None, path: str | None = None
):
    """The seed's layout (its Figs. 2-5): theta and alpha (rad) on top, elbow torque below.

    Grasps are dotted vertical lines numbered by stride, the torque limit is dashed, a failure
    is a red line. Returns the matplotlib ``Figure``; writes it to ``path`` if given.
    """
    n = _samples(summary, trace)
    torques = np.asarray(trace.tau)[:n].reshape(n, -1)  # (T, motors): the elbow, then a tail
    t, theta, alpha, tau, *tail_tau = _broken(
        np.asarray(trace.t)[:n],
        np.asarray(trace.stride)[:n],
        np.asarray(trace.theta)[:n],
        np.asarray(trace.alpha)[:n],
        *torques.T,
    )
    times, _ = _grasps(summary)
    fig = _figure(9.0, 5.2)
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(3, 2))
    top.plot(t, alpha, color=ALPHA_COLOR, lw=2.2, ls="--", label="α, virtual oscillator")
    top.plot(t, theta, color=THETA_COLOR, lw=1.6, label="θ = θ1 + θ2/2, robot")
    top.set_ylabel("angle [rad]")
    top.legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=2, fontsize=8, frameon=False, borderaxespad=0.1)
    bottom.plot(t, tau, color=TAU_COLOR, lw=1.3, label="elbow torque τ")
    for extra in tail_tau:
        bottom.plot(t, extra, color=TAIL_COLOR, lw=1.1, label="tail torque")
        bottom.legend(loc="lower right", fontsize=8, frameon=False)
    u_max = float(np.max(np.asarray(params.u_max)))
    if math.isfinite(u_max):
        for sign in (1, -1):
            bottom.axhline(sign * u_max, color=LIMIT_COLOR, lw=1.0, ls="--")
        bottom.text(
            1.0,
            u_max,
            f" ±{u_max:g} N m",
            transform=bottom.get_yaxis_transform(),
            va="center",
            ha="left",
            fontsize=8,
            color=LIMIT_COLOR,
        )
    bottom.set_ylabel("τ [N m]")
    bottom.set_xlabel("time [s]")
    for ax in (top, bottom):
        ax.grid(alpha=0.25)
        ax.set_xlim(0.0, 1.02 * float(np.nanmax(t)))
    _mark_grasps((top, bottom), times, summary)
    _title(fig, title, "rollout")
    top.set_title(_outcome(summary), fontsize=9, loc="left", color="#444444")
    return _save(fig, path)


def _draw_world(ax, world, x_range):
    """The world's :meth:`~jaxbrach.World.sketch`: ``points`` (rungs), a ``line`` (a member)."""
    sketch = world.sketch()
    if "points" in sketch:
        rungs = np.asarray(sketch["points"])
        ax.plot(rungs[:, 0], rungs[:, 1], "o", ms=9, mfc="white", mec=MEMBER_COLOR, mew=2.5, zorder=1)
    if "line" in sketch:
        slope = sketch["line"]["slope"]
        start = max(sketch["line"]["start"], x_range[0] / math.cos(slope))
        s = np.array([start, x_range[1] / math.cos(slope)])
        ax.plot(s * math.cos(slope), s * math.sin(slope), color=MEMBER_COLOR, lw=5, solid_capstyle="butt", zorder=1)


def _link_legend(ax, robot, below: bool = True):
    from matplotlib.lines import Line2D

    handles = [
        Line2D(
            [],
            [],
            color=LINK_COLORS[k],
            lw=3,
            label=f"link {k}, {float(robot.links[k].mass):.2f} kg" + (" (holds at the start)" if k == 0 else ""),
        )
        for k in (0, 1)
    ]
    if robot.tail is not None:
        handles.append(Line2D([], [], color=TAIL_COLOR, lw=3, label=f"tail, {float(robot.tail.mass):.2f} kg"))
    handles.append(Line2D([], [], marker="o", ls="", mfc="white", mec=GRASP_COLOR, label="grasp"))
    if below:  # under the axes, outside the data
        ax.figure.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8, frameon=False)
    else:
        ax.legend(handles=handles, loc="lower right", fontsize=7, framealpha=0.9)


def _segments(pos, support):
    """Per sample: (holding link segment, swinging link segment) and their colours."""
    hold = pos[:, 0:2]
    swing = pos[:, 1:3]
    return hold, swing, [LINK_COLORS[s] for s in support], [LINK_COLORS[1 - s] for s in support]


def _frame_limits(pos, grasp_points, pad=0.12):
    xy = np.concatenate([pos.reshape(-1, 2), grasp_points.reshape(-1, 2), np.zeros((1, 2))])
    low, high = xy.min(axis=0) - pad, xy.max(axis=0) + pad
    return (low[0], high[0]), (low[1], high[1])


def plot_configurations(
    summary: Summary,
    trace: Trace,
    params: SimParams,
    config: SimConfig,
    *,
    every: float = 0.1,
    title: str | None = None,
    path: str | None = None,
):
    """Stick figures along the member (the seed's Figs. 6-7), one every ``every`` seconds.

    The member is drawn at its slope, each physical link in its own colour, the configuration
    just after each grasp in full strength and the others faded; grasps are numbered circles.
    """
    from matplotlib.collections import LineCollection

    n = _samples(summary, trace)
    pos = link_positions(trace, params.robot, config.swap)[:n]
    support = np.asarray(trace.support)[:n]
    stride = np.asarray(trace.stride)[:n]
    _, grasp_points = _grasps(summary)
    sample_dt = config.dt * config.decimate
    step = max(1, round(every / sample_dt))
    picks = np.arange(0, n, step)
    keys = np.concatenate([[0], np.nonzero(np.diff(stride) != 0)[0] + 1, [n - 1]])
    (x0, x1), (y0, y1) = _frame_limits(pos, grasp_points)
    fig = _figure(*_map_size(x1 - x0, y1 - y0, max_width=12.5, max_height=5.5, margin=(1.2, 1.8)))
    ax = fig.subplots()
    _draw_world(ax, params.world, (x0 - 0.2, x1 + 0.2))
    for idx, alpha, lw in ((picks, 0.28, 1.4), (np.unique(keys), 1.0, 2.6)):
        hold, swing, c_hold, c_swing = _segments(pos[idx], support[idx])
        ax.add_collection(
            LineCollection(
                np.concatenate([hold, swing]),
                colors=c_hold + c_swing,
                linewidths=lw,
                alpha=alpha,
                capstyle="round",
                zorder=2,
            )
        )
        ax.plot(pos[idx, 1, 0], pos[idx, 1, 1], "o", ms=lw + 1, color="#333333", alpha=alpha, zorder=3)
        if pos.shape[1] > 3:  # the tail, elbow to tip
            ax.add_collection(
                LineCollection(
                    pos[idx][:, [1, 3]], colors=TAIL_COLOR, linewidths=lw, alpha=alpha, capstyle="round", zorder=1.8
                )
            )
    _, gx, gy = _broken(np.zeros(n), stride, pos[:, 2, 0], pos[:, 2, 1])
    ax.plot(gx, gy, color="#999999", lw=0.7, zorder=1.5)
    ax.plot([0.0], [0.0], "s", ms=7, color=GRASP_COLOR, zorder=4)
    for k, (x, y) in enumerate(grasp_points):
        ax.plot(x, y, "o", ms=8, mfc="white", mec=GRASP_COLOR, mew=1.6, zorder=4)
        ax.annotate(f"{k + 1}", (x, y), xytext=(0, 7), textcoords="offset points", ha="center", fontsize=8)
    struck = {"elbow_strike": 1, "gripper_strike": 2, "tail_strike": 3}.get(FAILURES[int(summary.failure)])
    if struck is not None:  # where the bar was hit
        ax.plot(*pos[-1, struck], "X", ms=13, color=LIMIT_COLOR, mec="white", zorder=5)
    ax.set_aspect("equal")
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1 + 0.08)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.2)
    _link_legend(ax, params.robot)
    _title(fig, title, "configurations")
    ax.set_title(
        _wrap(fig, f"{_outcome(summary)}; one configuration every {step * sample_dt:g} s", 9),
        fontsize=9,
        loc="left",
        color="#444444",
    )
    return _save(fig, path)


def animate_rollout(
    summary: Summary,
    trace: Trace,
    params: SimParams,
    config: SimConfig,
    path: str,
    *,
    fps: int = 20,
    speed: float = 1.0,
    tail: float = 0.6,
    title: str | None = None,
    dpi: int = 70,
) -> str:
    """Write a GIF of the rollout to ``path`` (real time at ``speed = 1``); returns ``path``.

    Shows the member, the robot with its two physical links coloured, the free gripper's recent
    path (``tail`` seconds), the grasps made so far, the clock and the stride count.
    """
    from matplotlib.animation import PillowWriter

    n = _samples(summary, trace)
    pos = link_positions(trace, params.robot, config.swap)[:n]
    support = np.asarray(trace.support)[:n]
    stride = np.asarray(trace.stride)[:n]
    t = np.asarray(trace.t)[:n]
    times, grasp_points = _grasps(summary)
    sample_dt = config.dt * config.decimate
    step = max(1, round(speed / (fps * sample_dt)))
    frames = list(range(0, n, step)) + [n - 1] * max(1, fps // 2)  # hold the last frame
    keep = max(1, round(tail / sample_dt))
    (x0, x1), (y0, y1) = _frame_limits(pos, grasp_points)
    fig = _figure(*_map_size(x1 - x0, y1 - y0, max_width=8.5, max_height=4.0, margin=(0.3, 0.5)))
    ax = fig.subplots()
    _draw_world(ax, params.world, (x0 - 0.2, x1 + 0.2))
    ax.plot([0.0], [0.0], "s", ms=6, color=GRASP_COLOR, zorder=4)
    (trail,) = ax.plot([], [], color="#999999", lw=1.0, zorder=1.5)
    (hold_line,) = ax.plot([], [], lw=4, solid_capstyle="round", zorder=3)
    (swing_line,) = ax.plot([], [], lw=4, solid_capstyle="round", zorder=3)
    (elbow,) = ax.plot([], [], "o", ms=5, color="#333333", zorder=4)
    (tail_line,) = ax.plot([], [], lw=3, color=TAIL_COLOR, solid_capstyle="round", zorder=2.5)
    (grasps,) = ax.plot([], [], "o", ms=7, mfc="white", mec=GRASP_COLOR, mew=1.5, ls="", zorder=4)
    clock = ax.text(0.01, 0.97, "", transform=ax.transAxes, va="top", fontsize=9, family="monospace")
    ax.set_aspect("equal")
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1 + 0.05)
    ax.set_xticks([])
    ax.set_yticks([])
    _link_legend(ax, params.robot, below=False)
    if title:
        ax.set_title(title, fontsize=10, loc="left")

    def update(i):
        s = int(support[i])
        hold_line.set_data(pos[i, 0:2, 0], pos[i, 0:2, 1])
        hold_line.set_color(LINK_COLORS[s])
        swing_line.set_data(pos[i, 1:3, 0], pos[i, 1:3, 1])
        swing_line.set_color(LINK_COLORS[1 - s])
        elbow.set_data(pos[i, 1:2, 0], pos[i, 1:2, 1])
        if pos.shape[1] > 3:
            tail_line.set_data(pos[i, [1, 3], 0], pos[i, [1, 3], 1])
        lo = max(0, i - keep)
        lo += int(np.searchsorted(stride[lo : i + 1], stride[i]))  # this stride's path only
        trail.set_data(pos[lo : i + 1, 2, 0], pos[lo : i + 1, 2, 1])
        made = int(np.searchsorted(times, t[i], side="right"))
        grasps.set_data(grasp_points[:made, 0], grasp_points[:made, 1])
        clock.set_text(f"t = {t[i]:5.2f} s   strides {int(stride[i])}")

    fig.canvas.draw()
    fig.set_layout_engine("none")  # freeze the layout: constrained layout on every frame is slow
    writer = PillowWriter(fps=fps)
    with atomic_output(path) as tmp:
        with writer.saving(fig, tmp, dpi):
            for i in frames:  # one draw per frame (FuncAnimation would draw each one three times)
                update(i)
                writer.grab_frame()
    return path
