"""A law-free bound: is there *any* torque history that climbs ``strides`` single-swing strides?

The tuner asks how steep a feedback law climbs; this asks the physics. Each stride's motor
torques are free: piecewise linear through ``knots`` values per motor over the stride's free
duration ``T`` (s). Multiple shooting: stride ``k`` starts from a free state ``X_k`` (``X_0`` is
the rest state ``q0``) integrated by RK4 in ``steps`` steps of the body's own equations
(``body.terms``/``body.acceleration``), and ``X_{k+1}`` must equal the plastic impact
(``body.impact``) of stride ``k``'s end. The rollout's rules become residuals (zero when met):

* the stride ends on the grasp: the guard is zero at ``T``, rising at ``>= RISE`` m/s, the
  gripper ``>= min_stride + ALONG_MARGIN`` m ahead along the member, theta rising (a forward swing);
* before ``T - GUARD_WINDOW`` no earlier grasp: the guard is ``<= -MARGIN`` wherever the gripper is
  far enough ahead to grasp;
* no strike: the elbow and the body's other strikers (the tail tip) stay ``MARGIN`` below the
  member, and the gripper wherever it is ahead of the handhold;
* single swing: once theta's rate has passed ``SWING_RATE``, it stays above ``-SWING_RATE +
  RATE_MARGIN`` (no second forward swing can begin);
* ``|tau| <= u_max`` per motor (at the knots, which bound a piecewise linear history), the
  strides' total time within ``duration``.

Each stride is split into ``segments`` shooting segments (their starts are variables too), so
no integration runs long enough for the swing's instability to blow up. Levenberg-Marquardt
drives the residuals to zero with a forward-mode Jacobian taken stride by stride (each stride
reads only its own entries); a plan whose largest residual is below ``FEASIBLE`` is a torque
history that climbs. :func:`steepest` walks the slope upwards from a solved start, each solve
warm-started from the last plan turned with the member (:func:`tilt`), and halves its step where
a solve fails. What it finds is a *lower* bound on what the physics allows (a local method may
miss a solution, and its result depends on the start), and :func:`verify` solves the plan
again at several times the steps to show it is not an artefact of the step size.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import jaxbrach as jb

from . import _checkpoint
from ._sweep import _atomic_text

MARGIN = 1e-3  # m, clearance from the member and from an early grasp
ALONG_MARGIN = 0.02  # m, beyond min_stride at the grasp
RISE = 0.05  # m/s, the guard's least rate at the grasp
GUARD_WINDOW = 0.03  # s before the grasp without the early-grasp margin
SWING_RATE = 0.05  # rad/s, the rollout's swing hysteresis (jaxbrach._rollout.SWING_RATE)
RATE_MARGIN = 0.01  # rad/s
FEASIBLE = 1e-7  # the largest residual of a solution
MIN_DURATION = 0.3  # s, a stride's shortest duration (T = MIN_DURATION + softplus(raw))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Problem:
    """What must be climbed: ``robot`` from rest at ``q0`` (rad), ``strides`` strides on a member
    with ``capture_tol``, ``min_stride`` (m), motor limits ``u_max`` (N m, one per motor), the
    total ``duration`` (s); ``knots`` torque values per motor and stride, ``segments`` shooting
    segments per stride, ``steps`` RK4 steps per stride (a multiple of ``segments``; static)."""

    robot: jb.Robot
    q0: jax.Array
    u_max: jax.Array
    capture_tol: float = 0.01
    min_stride: float = 0.1
    duration: float = 10.0
    strides: int = dataclasses.field(default=5, metadata=dict(static=True))
    knots: int = dataclasses.field(default=40, metadata=dict(static=True))
    segments: int = dataclasses.field(default=4, metadata=dict(static=True))
    steps: int = dataclasses.field(default=300, metadata=dict(static=True))


class Plan(NamedTuple):
    """The decision variables: torque knots ``u`` (N m, (strides, knots, motors)), raw durations
    ``t_raw`` ((strides,), duration ``MIN_DURATION + softplus``), segment starts ``x``
    ((strides * segments - 1, 2 n), rad and rad/s: every segment's but the first stride's first,
    which is rest; a stride's first segment starts from the previous stride's impact)."""

    u: jax.Array
    t_raw: jax.Array
    x: jax.Array


def body_and_size(problem: Problem):
    body = jb.body_of(problem.robot)
    return body, body.coordinates, body.motors


def pack(plan: Plan) -> jax.Array:
    return jnp.concatenate([plan.u.ravel(), plan.t_raw, plan.x.ravel()])


def unpack(problem: Problem, z) -> Plan:
    _, n, m = body_and_size(problem)
    s, k = problem.strides, problem.knots
    nu = s * k * m
    return Plan(z[:nu].reshape(s, k, m), z[nu:nu + s], z[nu + s:].reshape(s * problem.segments - 1, 2 * n))


def durations(plan: Plan):
    return MIN_DURATION + jax.nn.softplus(plan.t_raw)


def _torque(u_k, frac):
    """The piecewise linear torque (motors,) at ``frac`` of the stride, from knots (knots, motors)."""
    grid = jnp.linspace(0.0, 1.0, u_k.shape[0])
    return jax.vmap(lambda col: jnp.interp(frac, grid, col), in_axes=1)(u_k)


def segment_path(body, c, x0, u_k, duration, steps, first, last):
    """RK4 over fractions ``first...last`` of one stride (``duration`` s, torque knots ``u_k``) in
    ``steps`` steps: the states (steps + 1, 2 n)."""
    n = body.coordinates
    h = duration * (last - first) / steps
    df = (last - first) / steps

    def step(y, i):
        f0 = first + i * df

        def field(state, stage):  # the simulator's RK4 (jaxbrach.rk4_stages), stage fraction 0...1
            q, dq = state
            tau = _torque(u_k, f0 + stage * df)
            return (dq, body.acceleration(body.terms(c, q, dq), tau[0] if body.motors == 1 else tau)), None

        y0 = (y[:n], y[n:])
        ks, _ = jb.rk4_stages(field, y0, h)
        y1 = jnp.concatenate(jb.dense_state(y0, ks, h, 1.0))
        return y1, y1

    _, ys = jax.lax.scan(step, x0, jnp.arange(steps, dtype=x0.dtype))
    return jnp.concatenate([x0[None], ys])


class StrideRules(NamedTuple):
    """One stride's path read against the member (handhold-relative), each (steps + 1,)."""

    guard: jax.Array
    guard_rate: jax.Array
    along: jax.Array
    gripper_height: jax.Array
    striker_heights: jax.Array  # (strikers, steps + 1): elbow first
    theta_rate: jax.Array


def rules(problem: Problem, body, c, path, slope, stride) -> StrideRules:
    n = body.coordinates
    along_dir, normal = jb.Member(slope=slope).frame()
    # after a grasp the handhold is the gripper where the guard crossed: capture_tol below the member
    offset = jnp.where(stride == 0, 0.0, -problem.capture_tol)

    def one(y):
        q, dq = y[:n], y[n:]
        p, dp = jax.jvp(lambda qq: body.points(c, qq), (q,), (dq,))
        height = normal @ p.gripper + offset
        strikers = jnp.stack([normal @ p.elbow + offset] + [normal @ tip + offset for tip in body.strikers(p)])
        return StrideRules(height + problem.capture_tol, normal @ dp.gripper, along_dir @ p.gripper, height, strikers,
                           dq[0] + 0.5 * dq[1])

    r = jax.vmap(one)(path)
    return r._replace(striker_heights=r.striker_heights.T)


def stride_residuals(problem: Problem, r: StrideRules, duration):
    """The rules of one stride as residuals (zero when met)."""
    relu = jax.nn.relu
    steps = problem.steps
    t = duration * jnp.arange(steps + 1) / steps
    inner = jnp.arange(steps + 1) < steps  # all but the grasp sample
    grasp_zone = r.along >= problem.min_stride - ALONG_MARGIN
    early = relu(r.guard + MARGIN) * (grasp_zone & (t < duration - GUARD_WINDOW))
    ahead = relu(r.gripper_height + MARGIN) * ((r.along > 0.0) & inner)
    struck = relu(r.striker_heights + MARGIN).ravel()
    swung = jax.lax.cummax(r.theta_rate) > SWING_RATE
    second = relu(-SWING_RATE + RATE_MARGIN - r.theta_rate) * swung
    end = jnp.stack([
        r.guard[-1] / MARGIN,  # in mm: the grasp
        relu(RISE - r.guard_rate[-1]),
        relu(problem.min_stride + ALONG_MARGIN - r.along[-1]),
        relu(SWING_RATE + RATE_MARGIN - r.theta_rate[-1]),
    ])
    return jnp.concatenate([end, early, ahead, struck, second])


def stride_columns(problem: Problem, k: int) -> np.ndarray:
    """The entries of ``z`` stride ``k`` reads: its torque knots and duration, its segments'
    starts and, but for the last stride, the next stride's first start (its impact's target)."""
    _, n, m = body_and_size(problem)
    s, g, km = problem.strides, problem.segments, problem.knots * m
    nu = s * km
    rows = [r - 1 for r in range(k * g, (k + 1) * g) if r > 0] + ([(k + 1) * g - 1] if k + 1 < s else [])
    return np.concatenate([np.arange(k * km, (k + 1) * km), [nu + k]]
                          + [nu + s + 2 * n * r + np.arange(2 * n) for r in rows]).astype(int)


def stride_path(problem: Problem, k: int, v):
    """Stride ``k`` from its entries ``v = z[stride_columns(problem, k)]``: its chain, duration (s),
    path (steps + 1, 2 n) and shooting defects (each segment's end against the next segment's
    start; the last, after the plastic impact, against the next stride's first start)."""
    body, n, m = body_and_size(problem)
    g, km = problem.segments, problem.knots * m
    u_k = v[:km].reshape(problem.knots, m)
    duration = MIN_DURATION + jax.nn.softplus(v[km])
    rows = v[km + 1:].reshape(-1, 2 * n)
    rest = jnp.concatenate([problem.q0, jnp.zeros_like(problem.q0)])[None]
    starts = jnp.concatenate([rest, rows]) if k == 0 else rows
    c, c_next = body.chain(problem.robot, k % 2), body.chain(problem.robot, (k + 1) % 2)
    per = problem.steps // g
    edges = jnp.arange(g + 1, dtype=v.dtype) / g
    # the segments side by side: one integration to compile per stride
    pieces = jax.vmap(lambda x0, a, b: segment_path(body, c, x0, u_k, duration, per, a, b))(
        starts[:g], edges[:-1], edges[1:])
    defects = [(starts[1:g] - pieces[:-1, -1]).ravel()]
    if k + 1 < problem.strides:
        q_post, dq_post = body.impact(c, c_next, pieces[-1, -1, :n], pieces[-1, -1, n:])
        defects.append(starts[g] - jnp.concatenate([q_post, dq_post]))
    path = jnp.concatenate([pieces[0, :1], pieces[:, 1:].reshape(-1, 2 * n)])
    return c, duration, path, jnp.concatenate(defects)


def stride_block(v, slope, problem: Problem, k: int):
    """Stride ``k``'s residuals (its rules, then its defects) from its entries ``v``."""
    body = jb.body_of(problem.robot)
    c, duration, path, defects = stride_path(problem, k, v)
    return jnp.concatenate([stride_residuals(problem, rules(problem, body, c, path, slope, k), duration), defects])


def limits(z, problem: Problem):
    """The motor limits at the knots and the total time budget, as residuals."""
    _, _, m = body_and_size(problem)
    plan = unpack(problem, z)
    excess = 10.0 * jax.nn.relu(jnp.abs(plan.u) - jnp.broadcast_to(problem.u_max, (m,))).ravel()
    return jnp.concatenate([excess, jax.nn.relu(jnp.sum(durations(plan)) - problem.duration)[None]])


def residual(z, slope, problem: Problem):
    """All residuals of the plan ``z`` at ``slope`` (rad); zero where it climbs."""
    blocks = [stride_block(z[stride_columns(problem, k)], slope, problem, k) for k in range(problem.strides)]
    return jnp.concatenate(blocks + [limits(z, problem)])


def linearise(z, slope, problem: Problem):
    """``(residual, Jacobian)``: each stride's block differentiated (forward mode) in the entries
    it reads only, so the work grows with the strides once, not with their square."""
    rows, blocks = [], []
    for k in range(problem.strides):
        cols = stride_columns(problem, k)
        block = functools.partial(stride_block, slope=slope, problem=problem, k=k)
        r = block(z[cols])
        j = jax.jacfwd(block)(z[cols])
        rows.append(r)
        blocks.append(jnp.zeros((r.shape[0], z.shape[0]), z.dtype).at[:, cols].set(j))
    r = limits(z, problem)
    rows.append(r)
    blocks.append(jax.jacfwd(limits)(z, problem))
    return jnp.concatenate(rows), jnp.concatenate(blocks)


_residual = jax.jit(residual)
_linearise = jax.jit(linearise)


class Solve(NamedTuple):
    z: np.ndarray
    cost: float
    worst: float  # the largest |residual|
    iterations: int
    seconds: float


def levenberg_marquardt(problem: Problem, z, slope, iters=800, mu=1e-3, tol=FEASIBLE) -> Solve:
    """Drive the residuals of plan ``z`` at ``slope`` (rad) to zero: damped Gauss-Newton steps,
    ``mu`` scaled by the diagonal of ``J^T J`` (Marquardt), raised on a rejected step, lowered on
    an accepted one; stops when the largest residual is below ``tol`` or no step helps."""
    start = time.perf_counter()
    z = jnp.asarray(z)
    args = (jnp.asarray(slope, z.dtype), problem)
    r, j = _linearise(z, *args)
    cost = float(r @ r)
    it = 0
    for it in range(1, iters + 1):
        if float(jnp.max(jnp.abs(r))) < tol:
            break
        jtj = j.T @ j
        g = j.T @ r
        d = jnp.diag(jtj) + 1e-12
        accepted = False
        for _ in range(12):
            step = -jnp.linalg.solve(jtj + mu * jnp.diag(d), g)
            r_new = _residual(z + step, *args)
            cost_new = float(r_new @ r_new)
            if np.isfinite(cost_new) and cost_new < cost:
                z, cost, accepted = z + step, cost_new, True
                mu = max(mu / 3.0, 1e-9)
                break
            mu *= 4.0
        if not accepted:
            break
        r, j = _linearise(z, *args)
    worst = float(jnp.max(jnp.abs(r)))
    return Solve(np.asarray(z), cost, worst, it, time.perf_counter() - start)


def _fit_knots(knots, frac, values):
    """The piecewise linear history through ``knots`` evenly spaced values closest (least squares)
    to ``values`` (samples, motors) at ``frac`` (samples,) of the stride."""
    hat = np.maximum(0.0, 1.0 - np.abs(frac[:, None] * (knots - 1) - np.arange(knots)[None]))
    return np.linalg.lstsq(hat, values, rcond=None)[0]


def from_trace(problem: Problem, trace) -> np.ndarray:
    """An initial plan from a simulated rollout's trace (``output="trace"``, ``decimate=1``) that
    makes ``problem.strides`` strides: each stride's torque sampled at the knots, its duration,
    and the post-impact states it starts from."""
    _, n, m = body_and_size(problem)
    t = np.asarray(trace.t)
    stride = np.asarray(trace.stride)
    tau = np.asarray(trace.tau).reshape(len(t), -1)[:, :m]
    y = np.concatenate([np.asarray(trace.q), np.asarray(trace.dq)], axis=1)
    u, t_raw, x = [], [], []
    for k in range(problem.strides):
        idx = np.flatnonzero(stride == k)
        if idx.size < 2:
            raise ValueError(f"the trace makes {int(stride.max())} strides; {problem.strides} are needed")
        t0, t1 = t[idx[0]] if k == 0 else t[idx[0] - 1], t[idx[-1]]
        u.append(_fit_knots(problem.knots, (t[idx] - t0) / (t1 - t0), tau[idx]))
        duration = max(t1 - t0, MIN_DURATION + 1e-3)
        t_raw.append(np.log(np.expm1(duration - MIN_DURATION)))
        for j in range(problem.segments):
            if k > 0 or j > 0:
                at = t0 + (t1 - t0) * j / problem.segments
                x.append(y[idx[0]] if j == 0 else np.array([np.interp(at, t[idx], col) for col in y[idx].T]))
    return np.asarray(pack(Plan(np.clip(np.asarray(u), -problem.u_max, problem.u_max), np.asarray(t_raw),
                                np.asarray(x).reshape(-1, 2 * n))))


def tilt(problem: Problem, z, delta) -> np.ndarray:
    """Plan ``z`` turned with a member ``delta`` rad steeper, as a warm start: every segment start
    rotated about the handhold (``theta1 + delta``), the first stride's by the share of the
    stride it starts at (that stride starts from rest)."""
    _, n, _ = body_and_size(problem)
    plan = unpack(problem, jnp.asarray(z))
    g = problem.segments
    share = np.array([min(1.0, r / g) for r in range(1, problem.strides * g)])
    return np.asarray(pack(plan._replace(x=plan.x.at[:, 0].add(delta * share))))


class Frontier(NamedTuple):
    """The slope walk: the steepest slope (rad) solved, its plan, and every solve as
    ``(slope, largest residual, iterations, seconds)``."""

    slope: float
    z: np.ndarray
    solves: list


def steepest(problem: Problem, z, slope, *, step=0.025, min_step=0.00625, stop=1.5, iters=800,
             solves=(), progress=None, checkpoint=None) -> Frontier:
    """Walk the slope up from ``slope`` (rad), where plan ``z`` solves: try ``slope + step``
    warm-started from the last solution tilted by ``step`` (:func:`tilt`), halve ``step`` where a solve fails, stop when ``step``
    falls below ``min_step`` or the next slope is past ``stop``. ``solves`` continues an earlier
    walk's log; ``progress(slope, solve, ok)`` and ``checkpoint(frontier, step)`` are called after
    each solve (the latter to resume from: :func:`bound` passes ``step`` back in)."""
    solves = list(solves)
    best_slope, best = float(slope), np.asarray(z)
    while step >= min_step - 1e-12 and best_slope + step <= stop + 1e-12:
        trial = round(best_slope + step, 6)
        s = levenberg_marquardt(problem, tilt(problem, best, trial - best_slope), trial, iters=iters)
        ok = s.worst < FEASIBLE
        solves.append((trial, s.worst, s.iterations, s.seconds))
        if ok:
            best_slope, best = trial, s.z
        else:
            step /= 2.0
        if progress is not None:
            progress(trial, s, ok)
        if checkpoint is not None:
            checkpoint(Frontier(best_slope, best, solves), step)
    return Frontier(best_slope, best, solves)


class Refined(NamedTuple):
    """A plan solved again at ``refine`` times the steps: the largest residual of the original plan
    there, after the re-solve, its iterations and how far its torque knots moved (N m)."""

    refine: int
    residual_before: float
    residual_after: float
    iterations: int
    torque_change: float


def verify(problem: Problem, z, slope, refine=4, iters=800) -> Refined:
    """Integrate plan ``z`` at ``slope`` with ``refine`` times the steps and solve it again from
    there: a solution that is not an artefact of the step size solves again in a few iterations
    with its torques nearly unchanged."""
    finer = dataclasses.replace(problem, steps=problem.steps * refine)
    z = jnp.asarray(z)
    before = float(jnp.max(jnp.abs(_residual(z, jnp.asarray(slope, z.dtype), finer))))
    s = levenberg_marquardt(finer, z, slope, iters=iters)
    change = float(jnp.max(jnp.abs(unpack(problem, jnp.asarray(s.z)).u - unpack(problem, z).u)))
    return Refined(refine, before, s.worst, s.iterations, change)


def problem_of(sc: jb.Scenario, *, knots=40, segments=4, steps=300) -> Problem:
    """The bound's problem for a scenario's robot, start, motors, member and time budget."""
    if getattr(sc.world, "kind", None) != "member":
        raise jb.InputError(f"the bound reads a sloped member's frame; this file's world is a {sc.world.kind}")
    if steps % segments or knots < 2 or segments < 1:
        raise jb.InputError(f"--steps={steps} must be a multiple of --segments={segments}, --knots={knots} >= 2")
    robot = jb.cast(sc.robot, jnp.float64)
    limits = [sc.u_max] + ([] if robot.tail is None else [sc.tail_u_max])
    if not np.all(np.isfinite(limits)):
        raise jb.InputError(f"the bound needs finite motor limits; this file has {limits} N m")
    return Problem(robot=robot, q0=jnp.asarray(sc.q0, jnp.float64), u_max=jnp.asarray(limits, jnp.float64),
                   capture_tol=float(sc.world.capture_tol), min_stride=float(sc.world.min_stride),
                   duration=float(sc.config.duration), strides=int(sc.config.target_strides), knots=knots,
                   segments=segments, steps=steps)


def describe(problem: Problem, z, slope) -> dict:
    """What a plan does: per stride its duration (s), stride length along the member (m), peak
    torque per motor (N m), the share of knots at the motor limit, and the least clearance of
    the elbow and other strikers below the member (m)."""
    body, n, m = body_and_size(problem)
    z = jnp.asarray(z)
    plan = unpack(problem, z)
    rows = []
    for k in range(problem.strides):
        c, duration, path, _ = stride_path(problem, k, z[stride_columns(problem, k)])
        r = rules(problem, body, c, path, jnp.asarray(slope), k)
        u = np.abs(np.asarray(plan.u[k]))
        rows.append({"duration": round(float(duration), 4), "stride": round(float(r.along[-1]), 4),
                     "peak_torque": [round(float(v), 3) for v in u.max(axis=0)],
                     "at_limit": [round(float(v), 3) for v in np.mean(u >= 0.99 * np.asarray(problem.u_max), axis=0)],
                     "clearance": round(float(-np.max(np.asarray(r.striker_heights))), 4)})
    return {"per_stride": rows}


def bound(path: str, *, step=0.025, min_step=0.00625, stop=1.5, iters=800, knots=40, segments=4, steps=300,
          refine=4, out=os.path.join("out", "bound"), progress=True) -> dict:
    """The law-free bound from a parameter file whose rollout climbs (see the module's text).

    Replays the file at 1 ms in float64 with every step traced, fits the free torques to that
    climb, solves at the file's slope, then walks the slope up (:func:`steepest`). Writes
    ``out/bound.json`` (the report, also returned) and ``out/plan.npz`` (the steepest plan: torque
    knots ``u`` (N m), ``durations`` (s), segment starts ``x``, ``slope``; also the checkpoint a
    rerun of the same command resumes from). Needs float64 (``jax_enable_x64``)."""
    if not jax.config.jax_enable_x64:
        raise jb.InputError("the bound needs float64: jax.config.update('jax_enable_x64', True) first")
    for name, value, low in (("step", step, 0.0), ("min_step", min_step, 0.0), ("iters", iters, 0), ("refine", refine, 0)):
        if not value > low:
            raise jb.InputError(f"{name}={value} must be > {low}")
    sc = jb.load_params(path)
    problem = problem_of(sc, knots=knots, segments=segments, steps=steps)
    slope = float(sc.world.slope)
    settings = dict(step=step, min_step=min_step, stop=stop, iters=iters, knots=knots, segments=segments, steps=steps,
                    refine=refine)
    with open(path, "rb") as fh:
        fingerprint = json.dumps({"file": hashlib.sha256(fh.read()).hexdigest(), **settings}, sort_keys=True)
    os.makedirs(out, exist_ok=True)
    plan_path = os.path.join(out, "plan.npz")
    say = (lambda text: print(text, file=sys.stderr, flush=True)) if progress else (lambda text: None)

    def save(frontier: Frontier, next_step: float, start_worst: float):
        plan = unpack(problem, jnp.asarray(frontier.z))
        _checkpoint.save(plan_path, fingerprint, dict(
            z=frontier.z, slope=frontier.slope, step=next_step, start_worst=start_worst,
            solves=np.asarray(frontier.solves, float).reshape(-1, 4), u=plan.u, durations=durations(plan), x=plan.x))

    if os.path.exists(plan_path):
        saved, _ = _checkpoint.load(plan_path, fingerprint)
        frontier = Frontier(float(saved["slope"]), saved["z"], [tuple(row) for row in saved["solves"]])
        next_step, start_worst = float(saved["step"]), float(saved["start_worst"])
        say(f"bound: resuming at {frontier.slope:g} rad (step {next_step:g})")
    else:
        config = dataclasses.replace(sc.config, output="trace", decimate=1, dt=1e-3)
        params = jb.cast(sc.params(), jnp.float64)
        summary, trace = jb.simulate(config, params, jnp.asarray(sc.q0, jnp.float64))
        if int(summary.strides) < problem.strides:
            raise jb.InputError(f"{path}: its rollout makes {int(summary.strides)} of {problem.strides} strides at "
                                "1 ms; the bound starts from a climb")
        first = levenberg_marquardt(problem, from_trace(problem, trace), slope, iters=iters)
        say(f"bound: {slope:g} rad (the file's climb): largest residual {first.worst:.2e}, {first.iterations} "
            f"iterations, {first.seconds:.0f} s")
        if first.worst >= FEASIBLE:
            raise jb.InputError(f"{path}: no plan fitted to its climb solves at {slope:g} rad (largest residual "
                                f"{first.worst:.3g}); try more --iters or --knots")
        frontier, next_step, start_worst = Frontier(slope, first.z, [(slope, first.worst, first.iterations,
                                                                      first.seconds)]), step, first.worst
        save(frontier, next_step, start_worst)

    def report_solve(at, s, ok):
        say(f"bound: {at:g} rad: {'solved' if ok else 'no plan'} (largest residual {s.worst:.2e}, "
            f"{s.iterations} iterations, {s.seconds:.0f} s)")

    frontier = steepest(problem, frontier.z, frontier.slope, step=next_step, min_step=min_step, stop=stop,
                        iters=iters, solves=frontier.solves, progress=report_solve,
                        checkpoint=lambda f, s: save(f, s, start_worst))
    report = {
        "params": path,
        "robot": "two-link" if problem.robot.tail is None else "tail",
        "tail": None if sc.robot.tail is None else {f.name: float(getattr(sc.robot.tail, f.name))
                                                    for f in dataclasses.fields(sc.robot.tail)},
        "friction": bool(float(sc.robot.elbow_viscous) > 0 or float(sc.robot.elbow_coulomb) > 0),
        "u_max": [float(v) for v in problem.u_max],
        "strides": problem.strides,
        "start_slope": slope,
        "steepest": frontier.slope,
        "refined": verify(problem, frontier.z, frontier.slope, refine=refine, iters=iters)._asdict(),
        "solves": [dict(slope=a, largest_residual=b, iterations=int(c), seconds=round(d, 1))
                   for a, b, c, d in frontier.solves],
        "settings": settings,
        **describe(problem, frontier.z, frontier.slope),
    }
    _atomic_text(os.path.join(out, "bound.json"), json.dumps(report, indent=1) + "\n")
    return report


def table(report: dict) -> str:
    """The report as Markdown: the steepest slope, and the plan's strides there."""
    lines = [f"steepest slope with {report['strides']} single-swing strides from rest, any torque history within "
             f"{report['u_max']} N m: **{report['steepest']:g} rad** (from {report['start_slope']:g} rad)",
             "at {refine}x the steps: largest residual {residual_before:.1e}, solved again to {residual_after:.1e} in "
             "{iterations} iterations, torques moved by {torque_change:.2g} N m".format(**report["refined"]), "",
             "| stride | duration (s) | length (m) | peak torque (N m) | knots at the limit | clearance (m) |",
             "|---|---|---|---|---|---|"]
    for k, row in enumerate(report["per_stride"]):
        lines.append(f"| {k + 1} | {row['duration']:.3f} | {row['stride']:.3f} | {row['peak_torque']} | "
                     f"{row['at_limit']} | {row['clearance']:.4f} |")
    return "\n".join(lines)
