"""A law-free bound: is there *any* torque history that climbs ``strides`` single-swing strides?

The tuner asks how steep a feedback law climbs; this asks the physics. Each stride's motor
torques are free: piecewise linear through ``knots`` values per motor over the stride's free
duration ``T`` (s). Multiple shooting: stride ``k`` starts from a free state ``X_k`` (``X_0`` is
the rest state ``q0``) integrated by RK4 in ``steps`` steps of the body's own equations
(``body.terms``/``body.acceleration``), and ``X_{k+1}`` must equal the plastic impact
(``body.impact``) of stride ``k``'s end. The rollout's rules become residuals (zero when met):

* the stride ends on the grasp: the guard is zero at ``T``, rising at ``>= rise`` m/s, the
  gripper ``>= min_stride + along`` m ahead along the member, theta rising (a forward swing);
* before ``T - GUARD_WINDOW`` no earlier grasp: the guard is ``<= -MARGIN`` wherever the gripper is
  far enough ahead to grasp;
* no strike: the elbow and the body's other strikers (the tail tip) stay ``clearance`` below the
  member, and the gripper ``MARGIN`` below it wherever it is ahead of the handhold;
* single swing: once theta's rate has passed ``SWING_RATE``, it stays above ``-SWING_RATE +
  rate`` (no second forward swing can begin);
* ``|tau| <= u_max - headroom`` per motor (at the knots, which bound a piecewise linear history), the
  strides' total time within ``duration``.

``clearance``, ``along``, ``rise``, ``rate`` and ``headroom`` are the problem's :class:`Margins` (by
default 1 mm, 2 cm, 0.05 m/s, 0.01 rad/s and 0 N m): the room a plan leaves for a robot that is
not the nominal one.

Each stride is split into ``segments`` shooting segments (their starts are variables too), so
no integration runs long enough for the swing's instability to blow up. Levenberg-Marquardt
drives the residuals to zero with a forward-mode Jacobian taken stride by stride (each stride
reads only its own entries); a plan whose largest residual is below ``FEASIBLE`` is a torque
history that climbs. :func:`steepest` walks the slope upwards from a solved start, each solve
warm-started from the last plan turned with the member (:func:`tilt`), and halves its step where
a solve fails. What it finds is a *lower* bound on what the physics allows (a local method may
miss a solution, and its result depends on the start), and :func:`verify` solves the plan
again at several times the steps to show it is not an artefact of the step size.

The same question with a tail, from the same start (``bound(..., tails=...)``): a tail is hung
from the two-link plan, held straight down by its motor (:func:`hang_tail`), at a small share of
its mass, inertia and joint friction (:func:`tail_scaled`: the share keeps the tail joint's
stiffness to RK4, ``coulomb / (coulomb_scale * inertia)``, the whole tail's), grown to the whole
tail at the start slope (:func:`grow_tail`) and walked up the slope as the two-link robot was.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

import jaxbrach as jb

from .. import _checkpoint
from .._frontier import tail_of
from .problem import (
    DEFAULT_MARGINS,
    FEASIBLE,
    HANG_SHARE,
    Problem,
    durations,
    unpack,
)
from .solve import levenberg_marquardt
from .tails import Grown, grow_tail, hang_tail, tail_scaled, with_tail
from .walk import MAX_MARGIN, Frontier, describe, from_trace, problem_of, source_of, steepest, verify


def bound(
    path: str,
    *,
    step=0.025,
    min_step=0.00625,
    stop=1.5,
    iters=800,
    knots=40,
    segments=4,
    steps=300,
    refine=4,
    descend=0,
    margin=0.0,
    margins=DEFAULT_MARGINS,
    refine_iters=None,
    tails=(),
    tail_u_max=None,
    walk_two_link=True,
    out="out/bound",
    progress=True,
) -> dict:
    """The law-free bound from a parameter file whose rollout climbs (see the module's text).

    Replays the file at 1 ms in float64 with every step traced, fits the free torques to that
    climb, solves at the file's slope, then walks the slope up (:func:`steepest`). Writes
    ``out/bound.json`` (the report, also returned) and ``out/plan.npz`` (the steepest plan: torque
    knots ``u`` (N m), ``durations`` (s), segment starts ``x``, ``slope``; also the checkpoint a
    rerun of the same command resumes from) and ``out/refined.npz`` (the steepest plan re-solved
    at ``refine`` times the steps, :func:`save_plan`: what ``python -m tuning track`` replays).
    Needs float64 (``jax_enable_x64``).

    ``tails``: ``[(mass, length)]`` (kg, m, tip-mass tails as the frontier's), for a two-link
    file: each tail is hung from the plan fitted to the file's climb at its slope, the walk's
    first (:func:`hang_tail`, at
    ``HANG_SHARE`` of its mass), grown to its mass there (:func:`grow_tail`) and walked up the slope as the
    two-link robot was, its motor limited to ``tail_u_max`` (N m, default the elbow's): the bound
    against tail mass from one start. Each writes ``out/tail-MxL/plan.npz`` (its checkpoint) and
    ``out/tail-MxL/refined.npz``. ``walk_two_link=False`` (with ``tails`` only) walks the tails
    alone: the two-link plan is solved at the file's slope, where they hang, and not walked up
    (the report's ``steepest`` is then None).

    ``descend``: where the steepest plan does not solve again at the finer step, turn it down by
    ``min_step`` up to ``descend`` times and solve there (:func:`verify`), so ``refined.npz`` holds
    the steepest slope the finer step confirms; each re-solve runs ``refine_iters`` iterations
    (default ``iters``). ``margin`` (rad, in [0, ``MAX_MARGIN``)): confirm each steepest plan turned down by this much
    first (:func:`verify`), a plan with the clearance of a steeper member. ``margins``
    (:class:`Margins`): what every plan the walk solves keeps inside the rules."""
    if not jax.config.jax_enable_x64:
        raise jb.InputError("the bound needs float64: jax.config.update('jax_enable_x64', True) first")
    for name, value, low in (
        ("step", step, 0.0),
        ("min_step", min_step, 0.0),
        ("iters", iters, 0),
        ("refine", refine, 0),
        ("descend", descend + 1, 0),
        ("refine_iters", iters if refine_iters is None else refine_iters, 0),
    ):
        if not value > low:
            raise jb.InputError(f"{name}={value} must be > {low}")
    if not 0.0 <= margin < MAX_MARGIN:  # NaN fails too
        raise jb.InputError(f"margin={margin} rad must be in [0, {MAX_MARGIN:g})")
    sc = jb.load_params(path)
    problem = problem_of(sc, knots=knots, segments=segments, steps=steps, margins=margins)
    margins.validate(problem.u_max)
    tail_u_max = float(sc.u_max if tail_u_max is None else tail_u_max)
    if tails and sc.robot.tail is not None:
        raise jb.InputError(f"--tails are hung from a two-link plan; {path} has a tail already")
    if not (walk_two_link or tails):
        raise jb.InputError("walk_two_link=False walks the tails alone: give at least one tail")
    if tails and not (np.isfinite(tail_u_max) and tail_u_max > 0):
        raise jb.InputError(f"tail_u_max={tail_u_max} N m must be finite and > 0")
    slope = float(sc.world.slope)
    settings = dict(
        step=step,
        min_step=min_step,
        stop=stop,
        iters=iters,
        knots=knots,
        segments=segments,
        steps=steps,
        refine=refine,
        margins=dataclasses.asdict(margins),
    )
    source = source_of(sc)
    fingerprint = json.dumps({"file": source, **settings}, sort_keys=True)  # what the walks' checkpoints depend on
    check = dict(
        refine=refine,
        iters=iters if refine_iters is None else refine_iters,
        descend=descend,
        down_step=min_step,
        margin=margin,
    )
    os.makedirs(out, exist_ok=True)
    plan_path = os.path.join(out, "plan.npz")
    say = (lambda text: print(text, file=sys.stderr, flush=True)) if progress else (lambda text: None)
    fitted = []

    def start_plan():
        """The plan fitted to the file's climb and solved at its slope (fitted once, on first use)."""
        if not fitted:
            fitted.append(_fit_climb(problem, sc, path, iters, say))
        return fitted[0]

    def save(frontier: Frontier, next_step: float, start_worst: float):
        plan = unpack(problem, jnp.asarray(frontier.z))
        _checkpoint.save(
            plan_path,
            fingerprint,
            dict(
                z=frontier.z,
                slope=frontier.slope,
                step=next_step,
                start_worst=start_worst,
                solves=np.asarray(frontier.solves, float).reshape(-1, 4),
                u=plan.u,
                durations=durations(plan),
                x=plan.x,
            ),
        )

    def walk_two() -> dict:
        """The two-link robot walked up from the file's slope: its report entries."""
        if os.path.exists(plan_path):
            saved, _ = _checkpoint.load(plan_path, fingerprint)
            frontier = Frontier(float(saved["slope"]), saved["z"], [tuple(row) for row in saved["solves"]])
            next_step, start_worst = float(saved["step"]), float(saved["start_worst"])
            say(f"bound: resuming at {frontier.slope:g} rad (step {next_step:g})")
        else:
            first = start_plan()
            frontier, next_step, start_worst = (
                Frontier(slope, first.z, [(slope, first.worst, first.iterations, first.seconds)]),
                step,
                first.worst,
            )
            save(frontier, next_step, start_worst)

        def report_solve(at, s, ok):
            say(
                f"bound: {at:g} rad: {'solved' if ok else 'no plan'} (largest residual {s.worst:.2e}, "
                f"{s.iterations} iterations, {s.seconds:.0f} s)"
            )

        frontier = steepest(
            problem,
            frontier.z,
            frontier.slope,
            step=next_step,
            min_step=min_step,
            stop=stop,
            iters=iters,
            solves=frontier.solves,
            progress=report_solve,
            checkpoint=lambda f, s: save(f, s, start_worst),
        )
        return _walked(problem, frontier, out, source, check)

    report = {
        "params": path,
        "robot": "two-link" if problem.robot.tail is None else "tail",
        "tail": None
        if sc.robot.tail is None
        else {f.name: float(getattr(sc.robot.tail, f.name)) for f in dataclasses.fields(sc.robot.tail)},
        "friction": bool(float(sc.robot.elbow_viscous) > 0 or float(sc.robot.elbow_coulomb) > 0),
        "u_max": [float(v) for v in problem.u_max],
        "strides": problem.strides,
        "start_slope": slope,
        **(walk_two() if walk_two_link else {"steepest": None}),
        "settings": {**settings, "descend": descend, "margin": margin, "refine_iters": check["iters"]},
    }
    if tails:
        report["tails"] = [
            _tail_bound(
                problem,
                start_plan,
                slope,
                tail_of(*tail),
                tail_u_max,
                fingerprint,
                source,
                out,
                say,
                step=step,
                min_step=min_step,
                stop=stop,
                iters=iters,
                check=check,
            )
            for tail in tails
        ]
    jb.write_text(os.path.join(out, "bound.json"), json.dumps(report, indent=1) + "\n")
    if tails:
        tail_figure(report, os.path.join(out, "tails.png"))
    return report


def _fit_climb(problem: Problem, sc, path, iters, say):
    """The free torques fitted to the file's own climb (replayed at 1 ms, every step traced) and
    solved at its slope: the walk's first plan and the one every tail is hung from."""
    slope = float(sc.world.slope)
    config = dataclasses.replace(sc.config, output="trace", decimate=1, dt=1e-3)
    params = jb.cast(sc.params(), jnp.float64)
    summary, trace = jb.simulate(config, params, jnp.asarray(sc.q0, jnp.float64))
    if int(summary.strides) < problem.strides:
        raise jb.InputError(
            f"{path}: its rollout makes {int(summary.strides)} of {problem.strides} strides at "
            "1 ms; the bound starts from a climb"
        )
    first = levenberg_marquardt(problem, from_trace(problem, trace), slope, iters=iters)
    say(
        f"bound: {slope:g} rad (the file's climb): largest residual {first.worst:.2e}, {first.iterations} "
        f"iterations, {first.seconds:.0f} s"
    )
    if first.worst >= FEASIBLE:
        raise jb.InputError(
            f"{path}: no plan fitted to its climb solves at {slope:g} rad (largest residual "
            f"{first.worst:.3g}); try more --iters or --knots"
        )
    return first


def _tail_bound(
    two: Problem,
    start_plan,
    slope,
    tail,
    u_max,
    fingerprint,
    source,
    out,
    say,
    *,
    step,
    min_step,
    stop,
    iters,
    check,
) -> dict:
    """One tail of :func:`bound`'s ``tails`` (``(mass, inertia, length, com)``): hung from the
    two-link plan ``start_plan()`` solved at ``slope``, grown to its mass, walked up; its report
    entry."""
    mass, inertia, length, com = tail
    tailed = with_tail(two, jb.Link(mass=mass, inertia=inertia, length=length, com=com), u_max)
    label = f"tail {mass:g} kg x {length:g} m"
    folder = os.path.join(out, f"tail-{mass:g}x{length:g}")
    os.makedirs(folder, exist_ok=True)
    plan_path = os.path.join(folder, "plan.npz")
    fingerprint = json.dumps({"two_link": fingerprint, "tail": list(tail), "u_max": u_max, "hung_from": "climb"})

    def save(grown: Grown, walk: Frontier | None, next_step: float):
        walked = walk or Frontier(float("nan"), grown.z, [])
        _checkpoint.save(
            plan_path,
            fingerprint,
            dict(
                share=grown.share,
                grown_z=grown.z,
                growth=np.asarray(grown.solves, float).reshape(-1, 4),
                factor=grown.factor,
                walked=walk is not None,
                slope=walked.slope,
                z=walked.z,
                solves=np.asarray(walked.solves, float).reshape(-1, 4),
                step=next_step,
            ),
        )

    if os.path.exists(plan_path):
        saved, _ = _checkpoint.load(plan_path, fingerprint)
        grown = Grown(
            float(saved["share"]), saved["grown_z"], [tuple(r) for r in saved["growth"]], float(saved["factor"])
        )
        walk = (
            Frontier(float(saved["slope"]), saved["z"], [tuple(r) for r in saved["solves"]])
            if saved["walked"]
            else None
        )
        next_step = float(saved["step"])
        say(f"bound: {label}: resuming ({'walking' if walk else 'growing'})")
    else:
        light = tail_scaled(tailed, HANG_SHARE)
        s = levenberg_marquardt(light, hang_tail(two, start_plan().z, light), slope, iters=iters)
        hung = s.worst < FEASIBLE
        say(
            f"bound: {label}: hung at {HANG_SHARE * mass:.3g} kg, {slope:g} rad: {'solved' if hung else 'no plan'} "
            f"(largest residual {s.worst:.2e}, {s.iterations} iterations, {s.seconds:.0f} s)"
        )
        grown = Grown(
            HANG_SHARE if hung else 0.0, s.z, [(HANG_SHARE, s.worst, s.iterations, s.seconds)], 2.0 if hung else 0.0
        )
        walk, next_step = None, step
        save(grown, walk, next_step)
    if walk is None and grown.share > 0:
        grown = grow_tail(
            tailed,
            grown.z,
            slope,
            grown.share,
            factor=grown.factor,
            iters=iters,
            solves=grown.solves,
            progress=lambda m, s, ok: say(
                f"bound: {label}: {m * mass:.3g} kg at {slope:g} rad: {'solved' if ok else 'no plan'} "
                f"(largest residual {s.worst:.2e}, {s.iterations} iterations, {s.seconds:.0f} s)"
            ),
            checkpoint=lambda g: save(g, None, step),
        )
        if grown.share >= 1.0:
            walk = Frontier(slope, grown.z, [(slope, *grown.solves[-1][1:])])
            save(grown, walk, next_step)
    entry = {
        "tail": dict(mass=mass, inertia=inertia, length=length, com=com),
        "u_max": [float(v) for v in tailed.u_max],
        "mass_reached": grown.share * mass,
        "growth": [
            dict(mass=a * mass, largest_residual=b, iterations=int(c), seconds=round(d, 1))
            for a, b, c, d in grown.solves
        ],
    }
    if walk is None:
        say(
            f"bound: {label}: the tail could not be carried to {mass:g} kg at {slope:g} rad (reached {grown.share * mass:.3g} kg)"
        )
        return {**entry, "steepest": None}
    walk = steepest(
        tailed,
        walk.z,
        walk.slope,
        step=next_step,
        min_step=min_step,
        stop=stop,
        iters=iters,
        solves=walk.solves,
        progress=lambda a, s, ok: say(
            f"bound: {label}: {a:g} rad: {'solved' if ok else 'no plan'} (largest residual {s.worst:.2e}, "
            f"{s.iterations} iterations, {s.seconds:.0f} s)"
        ),
        checkpoint=lambda f, s: save(grown, f, s),
    )
    return {**entry, **_walked(tailed, walk, folder, source, check)}


def _walked(problem: Problem, walk: Frontier, folder, source, check) -> dict:
    """A walk's report entries: its steepest slope, that plan confirmed at the finer step (written
    to ``folder/refined.npz``), its solves and the plan's strides."""
    return {
        "steepest": walk.slope,
        "refined": verify(
            problem, walk.z, walk.slope, save=os.path.join(folder, "refined.npz"), source=source, **check
        )._asdict(),
        "solves": [
            dict(slope=a, largest_residual=b, iterations=int(c), seconds=round(d, 1)) for a, b, c, d in walk.solves
        ],
        **describe(problem, walk.z, walk.slope),
    }


def table(report: dict) -> str:
    """The report as Markdown: the steepest slope, and the plan's strides there."""
    walked = report["steepest"] is not None
    lines = []
    if walked:
        lines += [
            f"steepest slope with {report['strides']} single-swing strides from rest, any torque history within "
            f"{report['u_max']} N m: **{report['steepest']:g} rad** (from {report['start_slope']:g} rad)",
            "at {refine}x the steps: largest residual {residual_before:.1e}; at {slope:g} rad solved again to "
            "{residual_after:.1e} in {iterations} iterations, torques moved by {torque_change:.2g} N m".format(
                **{"slope": report["steepest"], **report["refined"]}
            ),
            "",
            "| stride | duration (s) | length (m) | peak torque (N m) | knots at the limit | clearance (m) |",
            "|---|---|---|---|---|---|",
        ]
        for k, row in enumerate(report["per_stride"]):
            lines.append(
                f"| {k + 1} | {row['duration']:.3f} | {row['stride']:.3f} | {row['peak_torque']} | "
                f"{row['at_limit']} | {row['clearance']:.4f} |"
            )
    if report.get("tails"):

        def refined(r):
            return f"{r['residual_before']:.1e} -> {r['residual_after']:.1e} at {r.get('slope', 0):g} rad"

        lines += [
            "",
            f"against tail mass, every tail hung from the two-link plan at {report['start_slope']:g} rad:",
            "",
            "| robot | carried to (kg) | steepest (rad) | at the finer steps: residual -> re-solved, at |",
            "|---|---|---|---|",
            f"| two-link | - | {report['steepest']:g} | {refined(report['refined'])} |"
            if walked
            else f"| two-link | - | not walked: solved at {report['start_slope']:g} | - |",
        ]
        for t in report["tails"]:
            walk = (
                f"{t['steepest']:g} | {refined(t['refined'])}"
                if t["steepest"] is not None
                else "not carried to its mass | -"
            )
            lines.append(
                f"| tail {t['tail']['mass']:g} kg x {t['tail']['length']:g} m | {t['mass_reached']:g} | {walk} |"
            )
    return "\n".join(lines).strip("\n")


def tail_figure(report: dict, path: str) -> None:
    """The steepest slope solved against tail mass (the two-link robot at 0 kg), one line per
    tail length; a tail not carried to its mass is drawn hollow at the start slope."""
    import matplotlib  # noqa: PLC0415 (figures only)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for length in sorted({t["tail"]["length"] for t in report["tails"]}):
        rows = sorted((t for t in report["tails"] if t["tail"]["length"] == length), key=lambda t: t["tail"]["mass"])
        two_link = [] if report["steepest"] is None else [(0.0, report["steepest"])]  # not walked: no point
        walked = two_link + [(t["tail"]["mass"], t["steepest"]) for t in rows if t["steepest"] is not None]
        masses, slopes = zip(*walked) if walked else ((), ())  # none: the two-link robot not walked, no tail carried
        (line,) = ax.plot(masses, slopes, "o-", label=f"tail {length:g} m")
        stuck = [t["tail"]["mass"] for t in rows if t["steepest"] is None]
        if stuck:
            ax.plot(stuck, [report["start_slope"]] * len(stuck), "o", mfc="none", color=line.get_color())
    ax.axhline(report["start_slope"], color="0.6", lw=0.8, ls=":", label="start slope")
    ax.set_xlabel("tail mass (kg)")
    ax.set_ylabel("steepest slope solved (rad)")
    ax.set_title(
        f"law-free bound, {report['strides']} single-swing strides, |tau| <= {report['u_max'][0]:g} N m", fontsize=9
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    jb.save_figure(fig, path, dpi=120)
