"""A law that replays a planned climb: feed-forward torques plus time-varying LQR (TVLQR).

:func:`tracker` turns a solved plan of :mod:`tuning._bound` (torque knots, durations, shooting
starts) into a :class:`jaxbrach.PlanTracking` controller: each stride's planned path is
integrated again at the plan's own steps, every RK4 step linearised about it
(``A_i = dF/dy``, ``B_i = dF/du`` for a torque held over the step) and the discrete Riccati
recursion run backwards from the stride's end,

    ``K_i = (R + B_i' P B_i)^-1 B_i' P A_i``,  ``P <- Q + A_i' P (A_i - B_i K_i)``,

from ``P = terminal Q`` at the planned grasp, plus the next stride's ``P_0`` carried back
through the grasp's saltation matrix (the impact and the change of the grasp's time, linearised). The gains and the planned states are sampled on
``samples`` even points per stride (the controller interpolates between them) and kept in the
parameter file with the torque knots, so a replay needs nothing but the file.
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
from jaxbrach.control.plan import ANGLE, RATE, check_retime, error_weights

from .. import _checkpoint
from .._replay import command, replay
from .problem import (
    FEASIBLE,
    body_and_size,
    durations,
    knot_field,
    plan_size,
    plan_step,
    stride_columns,
    stride_path,
    unpack,
)
from .tails import with_tail
from .walk import problem_of, source_of

# Bryson's weights: the angle (rad) and rate (rad/s) of equal cost (jaxbrach.control.plan's, which
# a retimed law measures its distance from the plan in), the torque (N m) of equal cost, the
# grasp's state cost in running costs, and the samples per stride; chosen on the 1 kg tail's
# plans at 0.9375 and 0.98125 rad (Monte-Carlo seed 0; docs/plans.md)
TORQUE, TERMINAL, SAMPLES = 1.0, 1.0, 121


def _weights(n: int, m: int, angle: float, rate: float, torque: float):
    """``Q = diag(angle^-2 ..., rate^-2 ...)``, ``R = torque^-2 I``: the errors (rad, rad/s) and
    the torque (N m) of equal cost (Bryson's rule)."""
    return jnp.diag(error_weights(n, angle, rate)), jnp.eye(m) / torque**2


def _linearised(problem, k, z):
    """Stride ``k``'s planned path (steps + 1, 2 n) and each of its RK4 steps linearised about it:
    ``A_i = dF/dy`` (steps, 2 n, 2 n), ``B_i = dF/du`` (steps, 2 n, motors) for a torque held
    over the step."""
    body, n, m = body_and_size(problem)
    v = z[stride_columns(problem, k)]
    c, duration, path, _ = stride_path(problem, k, v)
    u_k = v[: problem.knots * m].reshape(problem.knots, m)
    steps = problem.steps
    h, df = duration / steps, 1.0 / steps

    def step_map(y, du, i):
        return plan_step(body, c, u_k, y, i * df, df, h, du)

    index = jnp.arange(steps, dtype=z.dtype)
    zero = jnp.zeros(m, z.dtype)
    a, b = jax.vmap(jax.jacfwd(step_map, argnums=(0, 1)), in_axes=(0, None, 0))(path[:-1], zero, index)
    return path, a, b


def saltation(problem, z, k, slope, end):
    """The grasp that ends stride ``k`` linearised (its saltation matrix ``Xi``, (2n, 2n)): a
    deviation ``dx`` of the state ``end`` (the planned pre-impact state) becomes ``Xi dx`` after
    the impact, the earlier or later grasp included, ``Xi = J + (f+ - J f-) dg' / (dg . f-)``:
    ``J`` the impact map's Jacobian, ``f-`` and ``f+`` the vector fields before and after it
    (the two strides' planned torques), ``dg`` the gradient of the gripper's height above the
    member (the guard)."""
    body, n, _ = body_and_size(problem)
    c, c_next = body.chain(problem.robot, k % 2), body.chain(problem.robot, (k + 1) % 2)
    plan = unpack(problem, z)
    _, normal = jb.Member(slope=slope).frame()

    def field(chain, knots, frac, x):
        return jnp.concatenate(knot_field(body, chain, knots, frac, x[:n], x[n:]))

    def impact(x):
        return jnp.concatenate(body.impact(c, c_next, x[:n], x[n:]))

    jac = jax.jacfwd(impact)(end)
    before, after = field(c, plan.u[k], 1.0, end), field(c_next, plan.u[k + 1], 0.0, impact(end))
    dg = jax.grad(lambda x: normal @ body.points(c, x[:n]).gripper)(end)
    return jac + jnp.outer(after - jac @ before, dg) / (dg @ before)


def lqr_gains(a, b, q_cost, r_cost, terminal):
    """Finite-horizon discrete LQR of ``x_{i+1} = A_i x_i + B_i u_i`` (``a`` (N, d, d), ``b``
    (N, d, m)) with cost ``sum x' Q x + u' R u + x_N' terminal x_N``: the gains ``K_i`` (N, m, d)
    of ``u_i = -K_i x_i``, by the Riccati recursion backwards from ``terminal``, and the cost-to-go
    matrix ``P_0`` (d, d) at the start."""

    def riccati(p, ab):
        a_i, b_i = ab
        pb = p @ b_i
        gain = jnp.linalg.solve(r_cost + b_i.T @ pb, pb.T @ a_i)
        p = q_cost + a_i.T @ p @ (a_i - b_i @ gain)
        return 0.5 * (p + p.T), gain

    start_cost, gains = jax.lax.scan(riccati, terminal, (a, b), reverse=True)
    return gains, start_cost


def tracker(
    problem,
    z,
    slope,
    *,
    samples: int = SAMPLES,
    angle: float = ANGLE,
    rate: float = RATE,
    torque: float = TORQUE,
    terminal: float = TERMINAL,
    retime: float = 0.0,
) -> jb.PlanTracking:
    """The :class:`jaxbrach.PlanTracking` law of the plan ``z`` of ``problem`` solved on a member
    at ``slope`` (rad).

    ``angle`` (rad), ``rate`` (rad/s), ``torque`` (N m): the errors and torque of equal cost;
    ``terminal``: the stride end's state cost in units of the running cost, to which every stride
    but the last adds the next stride's cost-to-go carried back through the grasp
    (:func:`saltation`), so that the gains of one stride see what its errors cost the next.
    ``samples`` reference points per stride, ``problem.steps`` a multiple of ``samples - 1``.
    ``retime`` (0...1): the law's re-timing by the state (:class:`jaxbrach.PlanTracking`).
    """
    if samples < 2 or problem.steps % (samples - 1):
        raise jb.InputError(f"samples={samples}: samples - 1 must divide the plan's {problem.steps} steps per stride")
    for name, value in (("angle", angle), ("rate", rate), ("torque", torque), ("terminal", terminal)):
        if not (np.isfinite(value) and value > 0):
            raise jb.InputError(f"{name}={value}: expected a positive finite number")
    check_retime("retime", retime)
    _, n, m = body_and_size(problem)
    z = jnp.asarray(z)
    q_cost, r_cost = _weights(n, m, angle, rate, torque)
    every = problem.steps // (samples - 1)
    paths, gains, start_cost = {}, {}, None
    for k in reversed(range(problem.strides)):
        paths[k], a, b = _linearised(problem, k, z)
        end_cost = terminal * q_cost
        if k + 1 < problem.strides:  # the next stride's cost-to-go, through the grasp
            jump = saltation(problem, z, k, slope, paths[k][-1])
            end_cost = end_cost + jump.T @ start_cost @ jump
        g, start_cost = lqr_gains(a, b, q_cost, r_cost, end_cost)
        gains[k] = jnp.concatenate([g, g[-1:]])  # the last repeated at the grasp
    plan = unpack(problem, z)
    return jb.PlanTracking(
        duration=durations(plan),
        torque=plan.u,
        reference=jnp.stack([paths[k][::every] for k in range(problem.strides)]),
        gain=jnp.stack([gains[k][::every] for k in range(problem.strides)]),
        retime=retime,
    )


REPLAY_DTS = (5e-4, 1e-3, 2e-3)  # s: a replay that holds at one step only is not a result


def _row(s: jb.Summary, dt: float, law: str) -> dict:
    s = jax.tree.map(np.asarray, s)
    k = int(s.strides)
    return {
        "law": law,
        "dt": dt,
        "strides": k,
        "success": bool(s.success),
        "failure": jb.FAILURES[int(s.failure)],
        "end_time": float(s.end_time),
        "stride_lengths": [round(float(v), 4) for v in s.stride_lengths[:k]],
        "swings": [int(v) for v in s.swings[:k]],
        **jb.torque_fields(s),
    }


# a plan file's entries (save_plan's), how many values each holds (None: any), and whether integer
_PLAN_FIELDS = {
    "z": (None, False),
    "slope": (1, False),
    "largest_residual": (1, False),
    "knots": (1, True),
    "segments": (1, True),
    "steps": (1, True),
    "tail": (None, False),
    "u_max": (None, False),
}


def _plan_fields(plan_path: str, saved: dict) -> dict:
    """The plan's entries, checked: present, numeric, finite, of the right size; else
    :class:`jaxbrach.InputError` naming the file and the entry."""
    for name, (count, integer) in _PLAN_FIELDS.items():
        if name not in saved:
            raise jb.InputError(f"{plan_path}: {name}: missing (not a plan written by `python -m tuning bound`)")
        value = saved[name]
        kind = "iu" if integer else "iuf"
        if value.dtype.kind not in kind or (count is not None and value.size != count):
            what = "an integer" if integer else "a number" if count == 1 else "numbers"
            raise jb.InputError(f"{plan_path}: {name}: expected {what}, got {value.dtype} of shape {value.shape}")
        if not np.all(np.isfinite(value)):
            raise jb.InputError(f"{plan_path}: {name}: holds NaN or infinity; the plan is damaged")
        if integer and int(value) < 1:
            raise jb.InputError(f"{plan_path}: {name}={int(value)} must be >= 1")
    if saved["z"].ndim != 1 or saved["tail"].size not in (0, 4) or saved["u_max"].size < 1:
        raise jb.InputError(f"{plan_path}: z, tail or u_max has the wrong shape; the plan is damaged")
    return saved


def track(
    path: str,
    plan_path: str,
    *,
    out: str = "out/track",
    samples: int = SAMPLES,
    angle: float = ANGLE,
    rate: float = RATE,
    torque: float = TORQUE,
    terminal: float = TERMINAL,
    retime: float = 0.0,
    progress: bool = True,
) -> dict:
    """Turn the solved plan ``plan_path`` (a bound's ``refined.npz``, :func:`tuning.save_plan`)
    of the parameter file ``path`` into a :class:`jaxbrach.PlanTracking` law (:func:`tracker`), write
    it as the parameter file ``out/plan-tracking.json`` on the plan's slope, and replay that file
    through ``jaxbrach run --params FILE --dt DT`` at each step of :data:`REPLAY_DTS` (float32,
    as the CLI does), and once with the gains zeroed (the plan's torques alone) at 1 ms.
    ``retime`` (0...1): the law's re-timing by the state (:class:`jaxbrach.PlanTracking`).
    Writes ``out/track.json`` (the report, also returned); ``progress``: a line on stderr per
    stage. Needs float64 (``jax_enable_x64``)."""
    if not jax.config.jax_enable_x64:
        raise jb.InputError("track needs float64: jax.config.update('jax_enable_x64', True) first")
    check_retime("retime", retime)
    sc = jb.load_params(path)
    source = source_of(sc)
    try:
        saved, _ = _checkpoint.load(plan_path, source)  # a missing, junk, truncated or pickled file: InputError
    except _checkpoint.Mismatch:
        raise jb.InputError(
            f"{plan_path} is not a plan solved from {path} (a bound's refined.npz of that file)"
        ) from None
    saved = _plan_fields(plan_path, saved)
    if float(saved["largest_residual"]) >= FEASIBLE:
        raise jb.InputError(
            f"{plan_path}: the plan does not climb (largest residual {float(saved['largest_residual']):.3g} "
            f">= {FEASIBLE:g})"
        )
    problem = problem_of(sc, knots=int(saved["knots"]), segments=int(saved["segments"]), steps=int(saved["steps"]))
    if saved["tail"].size and sc.robot.tail is None:  # a tail the bound hung from the file's two-link robot
        problem = with_tail(problem, jb.Link(*(float(v) for v in saved["tail"])), float(saved["u_max"][-1]))
    size = plan_size(problem)
    if saved["z"].shape != (size,):
        raise jb.InputError(
            f"{plan_path}: z: shape {saved['z'].shape}, expected ({size},) for {problem.strides} strides of "
            f"{problem.knots} knots and {problem.segments} segments"
        )
    slope = float(saved["slope"])
    say = (lambda text: print(text, file=sys.stderr, flush=True)) if progress else (lambda text: None)
    settings = dict(samples=samples, angle=angle, rate=rate, torque=torque, terminal=terminal, retime=retime)
    law = tracker(problem, saved["z"], slope, **settings)
    say(
        f"track: TVLQR gains of {problem.strides} strides x {problem.steps} steps, largest {float(jnp.max(jnp.abs(law.gain))):.3g}"
    )
    robot = problem.robot
    scenario = sc.replace(
        name="plan-tracking",
        summary=f"a planned climb of {problem.strides} strides on a {slope:g} rad member, tracked by TVLQR",
        seed_result="",
        notes="",
        controller=law,
        robot=robot,
        q0=tuple(float(v) for v in problem.q0),
        world=dataclasses.replace(sc.world, slope=slope),
        config=dataclasses.replace(sc.config, dt=1e-3),
        tail_controller=None,
        tail_u_max=float(problem.u_max[-1]) if robot.tail is not None else float("inf"),
        provenance=jb.provenance_now(
            "python -m tuning track",
            params=path,
            plan=plan_path,
            **settings,
            plan_steps_per_stride=problem.steps,
        ),
    )
    os.makedirs(out, exist_ok=True)
    file = os.path.join(out, "plan-tracking.json")
    jb.save_params(file, scenario)
    rows = []
    for dt in REPLAY_DTS:
        rows.append(_row(replay(f"{command(file)} --dt {dt:g}"), dt, "plan-tracking"))
        say(f"track: {file} at {dt * 1e3:g} ms: {rows[-1]['strides']} strides ({rows[-1]['failure']})")
    loaded = jb.load_params(file)
    free = loaded.replace(
        controller=dataclasses.replace(loaded.controller, gain=jnp.zeros_like(loaded.controller.gain))
    )
    rows.append(
        _row(
            jb.simulate(free.config, jb.cast(free.params(), jnp.float32), jnp.asarray(free.q0, jnp.float32)),
            1e-3,
            "plan torques alone",
        )
    )
    report = {
        "params": path,
        "plan": plan_path,
        "params_file": file,
        "replay": command(file),
        "slope": slope,
        "strides": problem.strides,
        "robot": "two-link" if robot.tail is None else "tail",
        "tail": None
        if robot.tail is None
        else {f.name: float(getattr(robot.tail, f.name)) for f in dataclasses.fields(robot.tail)},
        "u_max": [float(v) for v in problem.u_max],
        "planned_durations": [float(v) for v in law.duration],
        "settings": settings,
        "replays": rows,
    }
    jb.write_text(os.path.join(out, "track.json"), json.dumps(report, indent=1) + "\n")
    return report


def table(report: dict) -> str:
    """The replays as Markdown."""
    lines = [
        f"{report['replay']} on {report['slope']:g} rad, {report['strides']} strides planned in "
        f"{sum(report['planned_durations']):.3f} s",
        "",
        "| law | dt (ms) | strides | failure | end (s) | stride lengths (m) | peak torque (N m) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in report["replays"]:
        peak = (
            r["max_abs_torque"]
            if r.get("max_abs_tail_torque") is None
            else f"{r['max_abs_torque']:.2f}, {r['max_abs_tail_torque']:.2f}"
        )
        lines.append(
            f"| {r['law']} | {r['dt'] * 1e3:g} | {r['strides']} | {r['failure']} | {r['end_time']:.3f} | "
            f"{', '.join(f'{v:.3f}' for v in r['stride_lengths'])} | {peak} |"
        )
    return "\n".join(lines)
