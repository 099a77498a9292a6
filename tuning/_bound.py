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

The same question with a tail, from the same start (``bound(..., tails=...)``): a tail is hung
from the two-link plan, held straight down by its motor (:func:`hang_tail`), at a small share of
its mass, inertia and joint friction (:func:`tail_scaled`: the share keeps the tail joint's
stiffness to RK4, ``coulomb / (coulomb_scale * inertia)``, the whole tail's), grown to the whole
tail at the start slope (:func:`grow_tail`) and walked up the slope as the two-link robot was.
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
from ._frontier import tail_of
from ._sweep import _atomic_figure, _atomic_text

MARGIN = 1e-3  # m, clearance from the member and from an early grasp
ALONG_MARGIN = 0.02  # m, beyond min_stride at the grasp
RISE = 0.05  # m/s, the guard's least rate at the grasp
GUARD_WINDOW = 0.03  # s before the grasp without the early-grasp margin
SWING_RATE = 0.05  # rad/s, the rollout's swing hysteresis (jaxbrach._rollout.SWING_RATE)
RATE_MARGIN = 0.01  # rad/s
FEASIBLE = 1e-7  # the largest residual of a solution
MIN_DURATION = 0.3  # s, a stride's shortest duration (T = MIN_DURATION + softplus(raw))
HANG_SHARE = 1 / 32  # of a tail's mass (and inertia and friction) when it is first hung from a two-link plan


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


def knot_field(body, c, u_k, frac, q, dq, extra=0.0):
    """``(q', q'')`` at fraction ``frac`` of a stride under the torque knots ``u_k`` plus ``extra``
    (N m, (motors,)), from the body's own terms."""
    tau = jb.knot_torque(u_k, frac) + extra
    return dq, body.acceleration(body.terms(c, q, dq), tau[0] if body.motors == 1 else tau)


def plan_step(body, c, u_k, y, f0, df, h, extra=0.0):
    """One RK4 step (the simulator's, :func:`jaxbrach.rk4_stages`) of ``h`` s from ``y`` (2 n,)
    at fraction ``f0`` of a stride whose fraction advances ``df`` per step, under the torque
    knots ``u_k`` plus ``extra`` (N m, (motors,), held over the step): the state after it."""
    n = body.coordinates

    def field(state, stage):  # stage: fraction 0...1 of the step
        return knot_field(body, c, u_k, f0 + stage * df, *state, extra), None

    y0 = (y[:n], y[n:])
    ks, _ = jb.rk4_stages(field, y0, h)
    return jnp.concatenate(jb.dense_state(y0, ks, h, 1.0))


def segment_path(body, c, x0, u_k, duration, steps, first, last):
    """RK4 over fractions ``first...last`` of one stride (``duration`` s, torque knots ``u_k``) in
    ``steps`` steps: the states (steps + 1, 2 n)."""
    h = duration * (last - first) / steps
    df = (last - first) / steps

    def step(y, i):
        y1 = plan_step(body, c, u_k, y, first + i * df, df, h)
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


def verify(problem: Problem, z, slope, refine=4, iters=800, save: str | None = None, source: str = "") -> Refined:
    """Integrate plan ``z`` at ``slope`` with ``refine`` times the steps and solve it again from
    there: a solution that is not an artefact of the step size solves again in a few iterations
    with its torques nearly unchanged. ``save``: write the re-solved plan there
    (:func:`save_plan`, ``source`` the sha256 of the parameter file it came from)."""
    finer = dataclasses.replace(problem, steps=problem.steps * refine)
    z = jnp.asarray(z)
    before = float(jnp.max(jnp.abs(_residual(z, jnp.asarray(slope, z.dtype), finer))))
    s = levenberg_marquardt(finer, z, slope, iters=iters)
    change = float(jnp.max(jnp.abs(unpack(problem, jnp.asarray(s.z)).u - unpack(problem, z).u)))
    if save:
        save_plan(save, finer, s.z, slope, s.worst, source)
    return Refined(refine, before, s.worst, s.iterations, change)


def save_plan(path: str, problem: Problem, z, slope, worst, source: str) -> None:
    """A solved plan as ``.npz`` (atomic; what ``python -m tuning track`` replays): ``z``, the
    slope (rad), its largest residual, the problem's knots, segments and steps, its tail
    (mass, inertia, length, com; empty without) and motor limits, and ``source``, the sha256 of
    the parameter file whose robot, start and rules the problem took."""
    tail = problem.robot.tail
    _checkpoint.save(path, source, dict(
        z=z, slope=slope, largest_residual=worst, knots=problem.knots, segments=problem.segments, steps=problem.steps,
        tail=[] if tail is None else [float(getattr(tail, f.name)) for f in dataclasses.fields(tail)],
        u_max=problem.u_max))


def with_tail(problem: Problem, tail: jb.Link, u_max: float) -> Problem:
    """The two-link ``problem`` with ``tail`` at the elbow, its motor limited to ``u_max`` (N m),
    resting hanging straight down (``theta3 = 0``); the tail joint's friction is the robot's."""
    robot = jb.cast(dataclasses.replace(problem.robot, tail=tail), problem.q0.dtype)
    return dataclasses.replace(problem, robot=robot, q0=jnp.append(problem.q0, 0.0),
                               u_max=jnp.append(problem.u_max, u_max))


def tail_scaled(problem: Problem, share: float) -> Problem:
    """``problem`` with its tail's mass, inertia and joint friction scaled by ``share``: the tail
    joint's stiffness ``coulomb / (coulomb_scale * inertia)`` (1/s, what limits RK4's step near
    zero tail rate) stays the full tail's while the tail is grown."""
    robot = problem.robot
    tail = robot.tail
    lighter = dataclasses.replace(tail, mass=tail.mass * share, inertia=tail.inertia * share)
    return dataclasses.replace(problem, robot=dataclasses.replace(
        robot, tail=lighter, tail_viscous=robot.tail_viscous * share, tail_coulomb=robot.tail_coulomb * share))


def hang_tail(two: Problem, z, tailed: Problem) -> np.ndarray:
    """Two-link plan ``z`` as a warm start for ``tailed`` (the same problem with a tail): the
    tail held hanging straight down (absolute angle zero, so it never nears the member) along
    the planned swing, the elbow and tail torques the tailed body's inverse dynamics there
    (clipped to the limits), each segment start on the branch of the tail angle its segment
    arrives at. Close to a solution when the tail is light."""
    b2, bt = jb.body_of(two.robot), jb.body_of(tailed.robot)
    plan = unpack(two, jnp.asarray(z))
    frac = np.linspace(0.0, 1.0, two.knots)
    sigma = [float(bt.chain(tailed.robot, k % 2).sigma) for k in range(two.strides)]

    def hanging(v, k, angle):  # the tail's coordinate (or its rate) that keeps it vertical
        return jnp.append(v, -v[0] - sigma[k] * (v[1] + (jnp.pi if angle else 0.0)))

    u = []
    for k in range(two.strides):
        c2, _, path, _ = stride_path(two, k, jnp.asarray(z)[stride_columns(two, k)])
        ct = bt.chain(tailed.robot, k % 2)
        knots = []
        for f, y in zip(frac, path[np.round(frac * two.steps).astype(int)]):
            q, dq = y[:2], y[2:]
            ddq = b2.acceleration(b2.terms(c2, q, dq), jb.knot_torque(plan.u[k], f)[0])
            q3, dq3 = hanging(q, k, True), hanging(dq, k, False)
            knots.append(np.asarray(bt.mass_matrix(ct, q3) @ hanging(ddq, k, False) + bt.terms(ct, q3, dq3).bias)[1:])
        u.append(np.clip(knots, -np.asarray(tailed.u_max), np.asarray(tailed.u_max)))
    x = np.asarray(plan.x)
    # a segment start's stride: segment r + 1 of the plan (the first, stride 0's, is rest)
    s = np.array([sigma[(r + 1) // two.segments] for r in range(len(x))])
    x3 = np.stack([x[:, 0], x[:, 1], -x[:, 0] - s * (x[:, 1] + np.pi), x[:, 2], x[:, 3], -x[:, 2] - s * x[:, 3]], 1)
    x3[:, 2] = np.mod(x3[:, 2] + np.pi, 2 * np.pi) - np.pi
    u = jnp.asarray(np.asarray(u))
    for _ in range(len(x3)):
        z3 = pack(Plan(u, plan.t_raw, jnp.asarray(x3)))
        defects = np.concatenate([np.asarray(stride_path(tailed, k, z3[stride_columns(tailed, k)])[3]).reshape(-1, 6)
                                  for k in range(tailed.strides)])
        off = np.flatnonzero(np.abs(defects[:, 2]) > np.pi)
        if not off.size:
            break
        x3[off[0]:, 2] -= 2 * np.pi * np.round(defects[off[0], 2] / (2 * np.pi))
    return np.asarray(z3)


class Grown(NamedTuple):
    """A tail carried up in mass at a fixed slope: the largest share of its mass (and inertia and
    friction, :func:`tail_scaled`) solved, its plan, every solve as ``(share, largest residual,
    iterations, seconds)``, and the growth factor next."""

    share: float
    z: np.ndarray
    solves: list
    factor: float


def grow_tail(tailed: Problem, z, slope, share, *, factor=2.0, min_factor=1.02, iters=800, solves=(),
              progress=None, checkpoint=None) -> Grown:
    """Carry plan ``z``, solved at ``slope`` (rad) for ``tailed``'s tail scaled by ``share``, up to
    the whole tail: each trial share ``min(1, share * factor)`` warm-started from the last
    solution, the factor's excess over 1 halved on a miss (and grown by half on a success, up to
    2), stopping at the whole tail or when the factor falls below ``min_factor``.
    ``progress(share, solve, ok)`` and ``checkpoint(grown)`` are called after each solve."""
    solves = list(solves)
    while share < 1.0 and factor >= min_factor:
        trial = min(1.0, share * factor)
        s = levenberg_marquardt(tail_scaled(tailed, trial), z, slope, iters=iters)
        ok = s.worst < FEASIBLE
        solves.append((trial, s.worst, s.iterations, s.seconds))
        if ok:
            share, z, factor = trial, s.z, min(2.0, 1.0 + 1.5 * (factor - 1.0))
        else:
            factor = 1.0 + 0.5 * (factor - 1.0)
        if progress is not None:
            progress(trial, s, ok)
        if checkpoint is not None:
            checkpoint(Grown(share, z, solves, factor))
    return Grown(share, np.asarray(z), solves, factor)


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
          refine=4, tails=(), tail_u_max=None, out=os.path.join("out", "bound"), progress=True) -> dict:
    """The law-free bound from a parameter file whose rollout climbs (see the module's text).

    Replays the file at 1 ms in float64 with every step traced, fits the free torques to that
    climb, solves at the file's slope, then walks the slope up (:func:`steepest`). Writes
    ``out/bound.json`` (the report, also returned) and ``out/plan.npz`` (the steepest plan: torque
    knots ``u`` (N m), ``durations`` (s), segment starts ``x``, ``slope``; also the checkpoint a
    rerun of the same command resumes from) and ``out/refined.npz`` (the steepest plan re-solved
    at ``refine`` times the steps, :func:`save_plan`: what ``python -m tuning track`` replays).
    Needs float64 (``jax_enable_x64``).

    ``tails``: ``[(mass, length)]`` (kg, m, tip-mass tails as the frontier's), for a two-link
    file: the steepest two-link plan is turned back to the file's slope and solved there, each
    tail is hung from it (:func:`hang_tail`, at
    ``HANG_SHARE`` of its mass), grown to its mass there (:func:`grow_tail`) and walked up the slope as the
    two-link robot was, its motor limited to ``tail_u_max`` (N m, default the elbow's): the bound
    against tail mass from one start. Each writes ``out/tail-MxL/plan.npz`` (its checkpoint) and
    ``out/tail-MxL/refined.npz``."""
    if not jax.config.jax_enable_x64:
        raise jb.InputError("the bound needs float64: jax.config.update('jax_enable_x64', True) first")
    for name, value, low in (("step", step, 0.0), ("min_step", min_step, 0.0), ("iters", iters, 0), ("refine", refine, 0)):
        if not value > low:
            raise jb.InputError(f"{name}={value} must be > {low}")
    sc = jb.load_params(path)
    problem = problem_of(sc, knots=knots, segments=segments, steps=steps)
    tail_u_max = float(sc.u_max if tail_u_max is None else tail_u_max)
    if tails and sc.robot.tail is not None:
        raise jb.InputError(f"--tails are hung from a two-link plan; {path} has a tail already")
    if tails and not (np.isfinite(tail_u_max) and tail_u_max > 0):
        raise jb.InputError(f"tail_u_max={tail_u_max} N m must be finite and > 0")
    slope = float(sc.world.slope)
    settings = dict(step=step, min_step=min_step, stop=stop, iters=iters, knots=knots, segments=segments, steps=steps,
                    refine=refine)
    with open(path, "rb") as fh:
        source = hashlib.sha256(fh.read()).hexdigest()
    fingerprint = json.dumps({"file": source, **settings}, sort_keys=True)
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
        "refined": verify(problem, frontier.z, frontier.slope, refine=refine, iters=iters,
                          save=os.path.join(out, "refined.npz"), source=source)._asdict(),
        "solves": [dict(slope=a, largest_residual=b, iterations=int(c), seconds=round(d, 1))
                   for a, b, c, d in frontier.solves],
        "settings": settings,
        **describe(problem, frontier.z, frontier.slope),
    }
    if tails:
        report["tails"] = [_tail_bound(problem, frontier, slope, tail_of(*tail), tail_u_max, fingerprint, source, out, say,
                                       step=step, min_step=min_step, stop=stop, iters=iters, refine=refine)
                           for tail in tails]
    _atomic_text(os.path.join(out, "bound.json"), json.dumps(report, indent=1) + "\n")
    if tails:
        tail_figure(report, os.path.join(out, "tails.png"))
    return report


def _tail_bound(two: Problem, walked: Frontier, slope, tail, u_max, fingerprint, source, out, say, *, step, min_step, stop,
                iters, refine) -> dict:
    """One tail of :func:`bound`'s ``tails`` (``(mass, inertia, length, com)``): hung from the
    two-link ``walked.z`` turned back to ``slope`` and solved there, grown to its mass, walked
    up; its report entry."""
    mass, inertia, length, com = tail
    tailed = with_tail(two, jb.Link(mass=mass, inertia=inertia, length=length, com=com), u_max)
    label = f"tail {mass:g} kg x {length:g} m"
    folder = os.path.join(out, f"tail-{mass:g}x{length:g}")
    os.makedirs(folder, exist_ok=True)
    plan_path = os.path.join(folder, "plan.npz")
    fingerprint = json.dumps({"two_link": fingerprint, "tail": list(tail), "u_max": u_max})

    def save(grown: Grown, walk: Frontier | None, next_step: float):
        walked = walk or Frontier(float("nan"), grown.z, [])
        _checkpoint.save(plan_path, fingerprint, dict(
            share=grown.share, grown_z=grown.z, growth=np.asarray(grown.solves, float).reshape(-1, 4), factor=grown.factor,
            walked=walk is not None, slope=walked.slope, z=walked.z, solves=np.asarray(walked.solves, float).reshape(-1, 4),
            step=next_step))

    if os.path.exists(plan_path):
        saved, _ = _checkpoint.load(plan_path, fingerprint)
        grown = Grown(float(saved["share"]), saved["grown_z"], [tuple(r) for r in saved["growth"]], float(saved["factor"]))
        walk = Frontier(float(saved["slope"]), saved["z"], [tuple(r) for r in saved["solves"]]) if saved["walked"] else None
        next_step = float(saved["step"])
        say(f"bound: {label}: resuming ({'walking' if walk else 'growing'})")
    else:
        back = levenberg_marquardt(two, tilt(two, walked.z, slope - walked.slope), slope, iters=iters)
        say(f"bound: {label}: the two-link plan turned back to {slope:g} rad: largest residual {back.worst:.2e}")
        light = tail_scaled(tailed, HANG_SHARE)
        s = levenberg_marquardt(light, hang_tail(two, back.z, light), slope, iters=iters)
        hung = s.worst < FEASIBLE
        say(f"bound: {label}: hung at {HANG_SHARE * mass:.3g} kg, {slope:g} rad: {'solved' if hung else 'no plan'} "
            f"(largest residual {s.worst:.2e}, {s.iterations} iterations, {s.seconds:.0f} s)")
        grown = Grown(HANG_SHARE if hung else 0.0, s.z, [(HANG_SHARE, s.worst, s.iterations, s.seconds)],
                      2.0 if hung else 0.0)
        walk, next_step = None, step
        save(grown, walk, next_step)
    if walk is None and grown.share > 0:
        grown = grow_tail(tailed, grown.z, slope, grown.share, factor=grown.factor, iters=iters, solves=grown.solves,
                          progress=lambda m, s, ok: say(
                              f"bound: {label}: {m * mass:.3g} kg at {slope:g} rad: {'solved' if ok else 'no plan'} "
                              f"(largest residual {s.worst:.2e}, {s.iterations} iterations, {s.seconds:.0f} s)"),
                          checkpoint=lambda g: save(g, None, step))
        if grown.share >= 1.0:
            walk = Frontier(slope, grown.z, [(slope, *grown.solves[-1][1:])])
            save(grown, walk, next_step)
    entry = {"tail": dict(mass=mass, inertia=inertia, length=length, com=com), "u_max": [float(v) for v in tailed.u_max],
             "mass_reached": grown.share * mass,
             "growth": [dict(mass=a * mass, largest_residual=b, iterations=int(c), seconds=round(d, 1)) for a, b, c, d in grown.solves]}
    if walk is None:
        say(f"bound: {label}: the tail could not be carried to {mass:g} kg at {slope:g} rad (reached {grown.share * mass:.3g} kg)")
        return {**entry, "steepest": None}
    walk = steepest(tailed, walk.z, walk.slope, step=next_step, min_step=min_step, stop=stop, iters=iters,
                    solves=walk.solves, progress=lambda a, s, ok: say(
                        f"bound: {label}: {a:g} rad: {'solved' if ok else 'no plan'} (largest residual {s.worst:.2e}, "
                        f"{s.iterations} iterations, {s.seconds:.0f} s)"),
                    checkpoint=lambda f, s: save(grown, f, s))
    return {**entry, "steepest": walk.slope, "refined": verify(tailed, walk.z, walk.slope, refine=refine, iters=iters,
                                                                  save=os.path.join(folder, "refined.npz"),
                                                                  source=source)._asdict(),
            "solves": [dict(slope=a, largest_residual=b, iterations=int(c), seconds=round(d, 1)) for a, b, c, d in walk.solves],
            **describe(tailed, walk.z, walk.slope)}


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
    if report.get("tails"):
        def refined(r):
            return f"{r['residual_before']:.1e} -> {r['residual_after']:.1e}"

        lines += ["", f"against tail mass, every tail hung from the two-link plan at {report['start_slope']:g} rad:", "",
                  "| robot | carried to (kg) | steepest (rad) | at the finer steps: residual -> re-solved |",
                  "|---|---|---|---|", f"| two-link | - | {report['steepest']:g} | {refined(report['refined'])} |"]
        for t in report["tails"]:
            walk = (f"{t['steepest']:g} | {refined(t['refined'])}" if t["steepest"] is not None
                    else "not carried to its mass | -")
            lines.append(f"| tail {t['tail']['mass']:g} kg x {t['tail']['length']:g} m | {t['mass_reached']:g} | {walk} |")
    return "\n".join(lines)


def tail_figure(report: dict, path: str) -> None:
    """The steepest slope solved against tail mass (the two-link robot at 0 kg), one line per
    tail length; a tail not carried to its mass is drawn hollow at the start slope."""
    import matplotlib  # noqa: PLC0415 (figures only)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for length in sorted({t["tail"]["length"] for t in report["tails"]}):
        rows = sorted((t for t in report["tails"] if t["tail"]["length"] == length), key=lambda t: t["tail"]["mass"])
        walked = [(0.0, report["steepest"])] + [(t["tail"]["mass"], t["steepest"]) for t in rows if t["steepest"] is not None]
        line, = ax.plot(*zip(*walked), "o-", label=f"tail {length:g} m")
        stuck = [t["tail"]["mass"] for t in rows if t["steepest"] is None]
        if stuck:
            ax.plot(stuck, [report["start_slope"]] * len(stuck), "o", mfc="none", color=line.get_color())
    ax.axhline(report["start_slope"], color="0.6", lw=0.8, ls=":", label="start slope")
    ax.set_xlabel("tail mass (kg)")
    ax.set_ylabel("steepest slope solved (rad)")
    ax.set_title(f"law-free bound, {report['strides']} single-swing strides, |tau| <= {report['u_max'][0]:g} N m",
                 fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _atomic_figure(fig, path, dpi=120)
