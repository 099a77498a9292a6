"""A plan's variables and rules: free piecewise-linear torques per stride, shot over segments
by RK4 of the body's own equations, the rollout's rules as residuals, and their Jacobian taken
stride by stride."""

from __future__ import annotations

import dataclasses
import functools
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import jaxbrach as jb

MARGIN = 1e-3  # m, the gripper's clearance from the member and from an early grasp
# the plan's margins by default (Margins)
CLEARANCE = MARGIN  # m, the strikers' (elbow, tail tip) least clearance below the member
ALONG_MARGIN = 0.02  # m, beyond min_stride at the grasp
RISE = 0.05  # m/s, the guard's least rate at the grasp
RATE_MARGIN = 0.01  # rad/s, theta's rate beyond the swing hysteresis
HEADROOM = 0.0  # N m, below each motor's limit
GUARD_WINDOW = 0.03  # s before the grasp without the early-grasp margin
SWING_RATE = 0.05  # rad/s, the rollout's swing hysteresis (the rollout's SWING_RATE)
FEASIBLE = 1e-7  # the largest residual of a solution
MIN_DURATION = 0.3  # s, a stride's shortest duration (T = MIN_DURATION + softplus(raw))
HANG_SHARE = 1 / 32  # of a tail's mass (and inertia and friction) when it is first hung from a two-link plan


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Margins:
    """How far inside the rollout's rules a plan stays, room for a robot that is not the
    nominal one: the elbow and the other strikers ``clearance`` (m) below the member; at the
    grasp the gripper ``along`` (m) beyond ``min_stride`` and rising at ``rise`` (m/s) or more;
    theta's rate ``rate`` (rad/s) inside the swing hysteresis (no second forward swing, and a
    forward swing at the grasp); the planned torques ``headroom`` (N m) inside each motor's limit,
    left to the feedback that flies the plan."""

    clearance: float = CLEARANCE
    along: float = ALONG_MARGIN
    rise: float = RISE
    rate: float = RATE_MARGIN
    headroom: float = HEADROOM

    # each margin's unit and the end of its range [0, end): more cannot be kept on a link's scale
    RANGES: ClassVar[dict] = {
        "clearance": ("m", 0.2),
        "along": ("m", 0.2),
        "rise": ("m/s", 2.0),
        "rate": ("rad/s", 2.0),
        "headroom": ("N m", None),  # the smallest motor limit
    }

    def validate(self, u_max=np.inf, spelled=lambda field: f"margins.{field}") -> Margins:
        """``self``, or an :class:`~jaxbrach.InputError` naming the first margin out of its range
        as ``spelled(field)`` spells it; ``u_max`` (N m): the motors' limits."""
        for field, (unit, end) in self.RANGES.items():
            value = getattr(self, field)
            end = float(np.min(u_max)) if end is None else end
            if not 0.0 <= value < end:  # NaN fails too
                raise jb.InputError(f"{spelled(field)}={value} {unit} must be in [0, {end:g})")
        return self


DEFAULT_MARGINS = Margins()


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
    margins: Margins = DEFAULT_MARGINS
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


def plan_size(problem: Problem) -> int:
    """The length of a packed plan ``z`` (:func:`pack`): torque knots, durations, segment starts."""
    _, n, m = body_and_size(problem)
    s = problem.strides
    return s * problem.knots * m + s + (s * problem.segments - 1) * 2 * n


def unpack(problem: Problem, z) -> Plan:
    _, n, m = body_and_size(problem)
    s, k = problem.strides, problem.knots
    nu = s * k * m
    return Plan(z[:nu].reshape(s, k, m), z[nu : nu + s], z[nu + s :].reshape(s * problem.segments - 1, 2 * n))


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
        return StrideRules(
            height + problem.capture_tol,
            normal @ dp.gripper,
            along_dir @ p.gripper,
            height,
            strikers,
            dq[0] + 0.5 * dq[1],
        )

    r = jax.vmap(one)(path)
    return r._replace(striker_heights=r.striker_heights.T)


def stride_residuals(problem: Problem, r: StrideRules, duration):
    """The rules of one stride as residuals (zero when met)."""
    relu = jax.nn.relu
    steps = problem.steps
    t = duration * jnp.arange(steps + 1) / steps
    inner = jnp.arange(steps + 1) < steps  # all but the grasp sample
    margins = problem.margins
    grasp_zone = r.along >= problem.min_stride - margins.along
    early = relu(r.guard + MARGIN) * (grasp_zone & (t < duration - GUARD_WINDOW))
    ahead = relu(r.gripper_height + MARGIN) * ((r.along > 0.0) & inner)
    struck = relu(r.striker_heights + margins.clearance).ravel()
    swung = jax.lax.cummax(r.theta_rate) > SWING_RATE
    second = relu(-SWING_RATE + margins.rate - r.theta_rate) * swung
    end = jnp.stack(
        [
            r.guard[-1] / MARGIN,  # in mm: the grasp
            relu(margins.rise - r.guard_rate[-1]),
            relu(problem.min_stride + margins.along - r.along[-1]),
            relu(SWING_RATE + margins.rate - r.theta_rate[-1]),
        ]
    )
    return jnp.concatenate([end, early, ahead, struck, second])


def stride_columns(problem: Problem, k: int) -> np.ndarray:
    """The entries of ``z`` stride ``k`` reads: its torque knots and duration, its segments'
    starts and, but for the last stride, the next stride's first start (its impact's target)."""
    _, n, m = body_and_size(problem)
    s, g, km = problem.strides, problem.segments, problem.knots * m
    nu = s * km
    rows = [r - 1 for r in range(k * g, (k + 1) * g) if r > 0] + ([(k + 1) * g - 1] if k + 1 < s else [])
    return np.concatenate(
        [np.arange(k * km, (k + 1) * km), [nu + k]] + [nu + s + 2 * n * r + np.arange(2 * n) for r in rows]
    ).astype(int)


def stride_path(problem: Problem, k: int, v):
    """Stride ``k`` from its entries ``v = z[stride_columns(problem, k)]``: its chain, duration (s),
    path (steps + 1, 2 n) and shooting defects (each segment's end against the next segment's
    start; the last, after the plastic impact, against the next stride's first start)."""
    body, n, m = body_and_size(problem)
    g, km = problem.segments, problem.knots * m
    u_k = v[:km].reshape(problem.knots, m)
    duration = MIN_DURATION + jax.nn.softplus(v[km])
    rows = v[km + 1 :].reshape(-1, 2 * n)
    rest = jnp.concatenate([problem.q0, jnp.zeros_like(problem.q0)])[None]
    starts = jnp.concatenate([rest, rows]) if k == 0 else rows
    c, c_next = body.chain(problem.robot, k % 2), body.chain(problem.robot, (k + 1) % 2)
    per = problem.steps // g
    edges = jnp.arange(g + 1, dtype=v.dtype) / g
    # the segments side by side: one integration to compile per stride
    pieces = jax.vmap(lambda x0, a, b: segment_path(body, c, x0, u_k, duration, per, a, b))(
        starts[:g], edges[:-1], edges[1:]
    )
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
    """The motor limits, less the headroom, at the knots and the total time budget, as residuals."""
    _, _, m = body_and_size(problem)
    plan = unpack(problem, z)
    bound = jnp.broadcast_to(problem.u_max, (m,)) - problem.margins.headroom
    excess = 10.0 * jax.nn.relu(jnp.abs(plan.u) - bound).ravel()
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
