"""Hybrid rollouts: RK4 in ``lax.scan``, grasps located inside the step, masked resets.

One rollout is a pure function ``rollout(config, params, q0, dq0)``; ``jax.vmap`` it over any
leaves of ``params`` and the initial state and each rollout resets on its own. Nothing loops in
Python over time steps or rollouts.

Time keeping: the scan runs on the grid ``t_n = n dt``. A grasp found at ``t*`` inside step
``n`` resets the state at ``t*``; the next step then runs from ``t*`` to ``t_{n+2}`` (size
``dt + lag``), so the grid never shifts and ``t*`` stays differentiable.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _dynamics as dyn
from ._body import body_of
from ._controllers import (Controller, EnergyPumpingTail, PhaseLockedTail, drives_all_motors, limit_torque,
                           validate_controller, validate_tail_law)
from ._integrate import dense_state, hermite_peak, locate_crossing, rk4_stages
from ._masked import where_any
from ._errors import InputError, check_choice, check_finite, check_positive, is_concrete
from ._oscillator import Oscillator, Stride, evaluate, validate_oscillator
from ._disturbance import Disturbance, actuate, impulse, measure, pulse_torque, validate_disturbance
from ._feedback import StrideFeedback, feedback_reference, stride_start_setting, validate_feedback, validate_gain
from ._robot import Robot, validate_robot
from ._world import World, validate_world

RUNNING, SUCCESS, FAILED = 0, 1, 2
FAILURES = ("none", "gripper_strike", "elbow_strike", "non_finite", "timeout", "multi_swing", "tail_strike")
NO_FAILURE, GRIPPER_STRIKE, ELBOW_STRIKE, NON_FINITE, TIMEOUT, MULTI_SWING, TAIL_STRIKE = range(7)
# rad/s: hysteresis of the swing counter, so that a gripper at rest does not count swings
SWING_RATE = 0.05


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Static settings of a rollout (hashable; changing one recompiles).

    Attributes:
        dt: s, RK4 step (default 1 ms).
        duration: s, horizon; a rollout that has not made ``target_strides`` grasps by then
            fails with ``timeout``.
        target_strides: grasps that make a success; the rollout stops (freezes) there.
        max_strides: grasps recorded in the summary (default ``target_strides``).
        impact: ``"plastic"`` (floating-base plastic impact) or ``"arrest"`` (all velocity lost).
        swap: ``"physical"`` (the other physical link holds after a grasp) or ``"relabel"``
            (keep the start's link parameters on every swing, as if the robot were symmetric).
        output: ``"summary"`` (memory independent of the horizon) or ``"trace"``.
        decimate: steps per trace sample, and per checkpointed chunk.
        event: ``"locate"`` (reset at the located crossing time) or ``"step_end"`` (masked reset
            at the end of the step, whose gradients miss the event-time term; for comparison).
        smooth_limit: use ``u_max tanh(tau/u_max)`` instead of the hard clip.
        checkpoint: rematerialise each chunk of ``decimate`` steps in reverse mode, so memory
            grows with ``duration / (dt decimate)`` instead of ``duration / dt``.
        max_delay_steps: size of the sensing-delay buffer (with a :class:`Disturbance`).
        max_swings: forward swings allowed per stride (``None``: any number). A forward swing
            begins whenever the gripper's polar angle ``theta = theta1 + theta2/2`` starts to
            increase (``dtheta/dt`` rises above :data:`SWING_RATE` after being below
            ``-SWING_RATE``, or at the start of the stride); a stride that begins a forward swing
            more than ``max_swings`` times fails with ``multi_swing``. ``max_swings=1`` demands
            single-swing strides: at most one back-swing, then one forward swing to the grasp.
            The rate is read at the end of each step, except in the step of a grasp, where the
            stride ends at the located grasp time and the rate is the one at the grasp (before
            the impact): if a forward swing too many begins by then, the rollout fails with
            ``multi_swing`` at the grasp time instead of grasping; otherwise the grasp stands and
            ``Summary.swings`` records the count at the grasp. So a rollout never succeeds with
            a stride of more than ``max_swings`` forward swings.
        record_starts: record the state each stride starts from in ``Summary.stride_starts``
            (the references of a :class:`~jaxbrach.StrideFeedback`, see
            :func:`~jaxbrach.feedback_reference`); off, that field is ``None`` and the step
            carries nothing for it.
    """

    dt: float = 1e-3
    duration: float = 10.0
    target_strides: int = 1
    max_strides: int | None = None
    impact: str = "plastic"
    swap: str = "physical"
    output: str = "summary"
    decimate: int = 10
    event: str = "locate"
    smooth_limit: bool = False
    checkpoint: bool = False
    max_delay_steps: int = 0
    max_swings: int | None = None
    record_starts: bool = False

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.dt))

    @property
    def n_chunks(self) -> int:
        return -(-self.n_steps // self.decimate)

    @property
    def delay_buffer(self) -> int:
        """Samples kept for the sensing delay: the current one and ``max_delay_steps`` before it."""
        return self.max_delay_steps + 1 if self.max_delay_steps > 0 else 0

    @property
    def slots(self) -> int:
        return max(self.max_strides or self.target_strides, self.target_strides, 1)

    def validate(self) -> "SimConfig":
        check_positive("dt", self.dt)
        check_positive("duration", self.duration)
        if self.duration < self.dt:
            raise InputError(f"duration={self.duration:g} s must be at least dt={self.dt:g} s")
        if self.dt > 0.05:
            raise InputError(f"dt={self.dt:g} s is too coarse for RK4 here; use dt in (0, 0.05] s")
        if int(self.target_strides) != self.target_strides or self.target_strides < 1:
            raise InputError(f"target_strides={self.target_strides} must be an integer >= 1")
        if self.max_strides is not None and (int(self.max_strides) != self.max_strides or self.max_strides < 1):
            raise InputError(f"max_strides={self.max_strides} must be an integer >= 1")
        if int(self.max_delay_steps) != self.max_delay_steps or self.max_delay_steps < 0:
            raise InputError(f"max_delay_steps={self.max_delay_steps} must be an integer >= 0")
        if self.max_swings is not None and (int(self.max_swings) != self.max_swings or self.max_swings < 1):
            raise InputError(f"max_swings={self.max_swings} must be an integer >= 1 (or None: no limit)")
        if int(self.decimate) != self.decimate or self.decimate < 1:
            raise InputError(f"decimate={self.decimate} must be an integer >= 1")
        check_choice("impact", self.impact, ("plastic", "arrest"))
        check_choice("swap", self.swap, ("physical", "relabel"))
        check_choice("output", self.output, ("summary", "trace"))
        check_choice("event", self.event, ("locate", "step_end"))
        if not isinstance(self.record_starts, bool):
            raise InputError(f"record_starts={self.record_starts!r} must be True or False")
        return self


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SimParams:
    """Everything numeric about one rollout; every leaf may be batched under ``vmap``.

    Attributes:
        robot: the simulated plant.
        controller: :class:`FeedbackLinearization`, :class:`SlidingMode` or
            :class:`TargetDynamics`.
        world: a registered world (:class:`Member`, :class:`Ladder`, see :class:`World`).
        oscillator: per-stride schedule of ``alpha0, nu0, omega``.
        u_max: N m, elbow torque limit (``inf`` for none).
        model: the robot the controller believes in; ``None`` means the plant itself, and then
            one evaluation of the model per RK4 stage serves both.
        disturbance: sensing/torque noise, sensing delay and an impulse (``None``: none, and
            the controller runs in continuous time).
        feedback: stride-to-stride feedback on the oscillator setting (``None``: the open-loop
            schedule); see :class:`~jaxbrach.StrideFeedback`.
        tail_controller: the tail motor's law (:class:`~jaxbrach.PhaseLockedTail`,
            :class:`~jaxbrach.EnergyPumpingTail`, or a registered one) for a robot
            with a tail (``None``: a passive tail, no tail torque); must be ``None`` without one.
        tail_u_max: N m, tail torque limit (``inf`` for none).
    """

    robot: Robot
    controller: Controller
    world: World
    oscillator: Oscillator
    u_max: jax.Array | float = float("inf")
    model: Robot | None = None
    disturbance: Disturbance | None = None
    feedback: StrideFeedback | None = None
    tail_controller: PhaseLockedTail | EnergyPumpingTail | None = None
    tail_u_max: jax.Array | float = float("inf")


class State(NamedTuple):
    """Rollout state carried through the scan (one rollout; shapes without batch).

    ``n`` is the body's number of coordinates (2; 3 with a tail), ``m`` its motors: torques have
    shape ``()`` for one motor and ``(m,)`` for several (see :mod:`jaxbrach._body`).
    """

    q: jax.Array  # (n,) rad
    dq: jax.Array  # (n,) rad/s
    support: jax.Array  # int, physical link holding
    handhold: jax.Array  # (2,) m, global
    stride: jax.Array  # int, grasps made
    step: jax.Array  # int, grid index n: the state is at n dt - lag
    lag: jax.Array  # s, in [0, dt)
    reset_step: jax.Array  # int, grid index of the oscillator's clock origin
    reset_lag: jax.Array  # s, the origin is at reset_step dt - reset_lag
    setting: Stride  # the current stride's oscillator
    status: jax.Array  # int: RUNNING, SUCCESS, FAILED
    failure: jax.Array  # int: index into FAILURES
    end_time: jax.Array  # s, time of success or failure (nan while running)
    peak_torque: jax.Array  # N m, max |tau| over all RK4 stages so far, per motor
    tau: jax.Array  # N m, torque at the end of the last step, per motor
    grasp_times: jax.Array  # (K,) s
    grasp_points: jax.Array  # (K, 2) m
    best_margin: jax.Array  # m, best grasp margin of the current stride (see Summary)
    forward: jax.Array  # bool, the gripper's polar angle is increasing (with hysteresis)
    swings: jax.Array  # int, forward swings begun in the current stride
    stride_swings: jax.Array  # (K,) int, forward swings of each stride made
    history: jax.Array  # (D, 2n) past (q, dq) for the sensing delay; D = 0 without one
    guard: jax.Array  # (2,) guard value (m) and rate (m/s) at this state: the next step's start
    starts: jax.Array | None  # (K + 1, 2n) (q, dq) each stride started from (record_starts), nan beyond


class Summary(NamedTuple):
    """What a rollout achieved; memory independent of the horizon.

    ``grasp_times`` (s), ``grasp_points`` (m, global) and ``stride_lengths`` (m, distance from
    the previous handhold) have ``K = config.slots`` entries, ``nan`` beyond ``strides``.
    ``failure`` indexes :data:`FAILURES`; ``end_time`` is when the rollout succeeded or failed.
    ``climb`` (m) is the height of the last handhold above the first; ``max_abs_torque`` (N m;
    with a tail, shape (2,): elbow, tail).
    ``best_margin`` (m) is the largest grasp margin (world's ``margin``: negative, reaching 0
    where a grasp happens) reached during the stride in progress at the end, inside steps too
    (the guard's interpolated peak), ``-inf`` right after a grasp: a smooth measure of how close
    a failed stride came, for optimisation.
    ``stride_starts`` (with ``SimConfig(record_starts=True)``, else ``None``), shape
    ``(K + 1, 4)`` (``(K + 1, 6)`` with a tail): row ``j`` the state ``(q, q')`` (rad, rad/s)
    stride ``j`` started from (row 0 the start state, row ``j >= 1`` the post-impact,
    role-swapped state after grasp ``j``), ``nan`` beyond ``strides``.
    """

    strides: jax.Array
    grasp_times: jax.Array
    grasp_points: jax.Array
    stride_lengths: jax.Array
    success: jax.Array
    failure: jax.Array
    end_time: jax.Array
    climb: jax.Array
    max_abs_torque: jax.Array
    best_margin: jax.Array
    swings: jax.Array
    final_q: jax.Array
    final_dq: jax.Array
    stride_starts: jax.Array | None = None


class Trace(NamedTuple):
    """Samples every ``decimate`` steps, leading axis time (``config.n_chunks`` samples)."""

    t: jax.Array  # s
    q: jax.Array  # (T, n)
    dq: jax.Array  # (T, n)
    theta: jax.Array  # rad, theta1 + theta2/2
    alpha: jax.Array  # rad, oscillator
    tau: jax.Array  # N m, (T,) or (T, m) with several motors
    support: jax.Array
    handhold: jax.Array  # (T, 2)
    stride: jax.Array
    status: jax.Array


def _chain(robot: Robot, support, config: SimConfig):
    return body_of(robot).chain(robot, support if config.swap == "physical" else 0)


def _polar_rate(dq):
    """rad/s, ``dtheta/dt`` of the gripper's polar angle ``theta = theta1 + theta2/2``."""
    return dq[0] + 0.5 * dq[1]


def _guard(world, body, c, handhold, stride, q, dq):
    """Guard value ``g``, its rate ``dg/dt`` (1/s), grasp validity, the strike flags (elbow,
    gripper, and a tuple for the body's other strikers) and the grasp margin."""

    def guard_of(qq):
        p = body.points(c, qq)
        value, valid = world.guard(handhold + p.gripper, handhold, stride)
        return value, (valid, p)

    g, dg, (valid, p) = jax.jvp(guard_of, (q,), (dq,), has_aux=True)
    strike_elbow, strike_gripper = world.strike(handhold + p.elbow, handhold + p.gripper, handhold)
    # another striker rises through the member as the elbow would (the world's elbow test)
    others = tuple(world.strike(handhold + tip, handhold + p.gripper, handhold)[0] for tip in body.strikers(p))
    margin = world.margin(handhold + p.gripper, handhold, stride)
    return g, dg, valid, (strike_elbow, strike_gripper, others), margin


def elbow_peak(max_abs_torque):
    """The elbow motor's peak ``|tau|`` (N m) of one rollout's ``Summary.max_abs_torque`` (a
    scalar for one motor, ``(elbow, tail)`` with a tail)."""
    return max_abs_torque if max_abs_torque.ndim == 0 else max_abs_torque[0]


def as_state_array(x):
    """A float array; float32 stays float32, so the state's dtype follows ``q0``."""
    x = jnp.asarray(x)
    return x if jnp.issubdtype(x.dtype, jnp.floating) else x.astype(jnp.result_type(float))


def cast(tree, dtype):
    """Cast every floating leaf of a pytree (params, robots) to ``dtype``."""
    return jax.tree.map(
        lambda x: jnp.asarray(x, dtype) if jnp.issubdtype(jnp.result_type(x), jnp.floating) else x, tree
    )


def initial_state(config: SimConfig, params: SimParams, q0, dq0) -> State:
    """The state at t = 0: holding the first handhold with physical link 0."""
    q0 = as_state_array(q0)
    dq0 = jnp.asarray(dq0, dtype=q0.dtype)
    zero = jnp.zeros((), q0.dtype)
    body = body_of(params.robot)
    torque = jnp.zeros(() if body.motors == 1 else (body.motors,), q0.dtype)
    k = config.slots
    setting = params.controller.stride_start(
        stride_start_setting(params.oscillator, params.feedback, 0, q0, dq0), q0, dq0
    )
    izero = jnp.zeros((), jnp.int32)
    return State(
        q=q0,
        dq=dq0,
        support=izero,
        handhold=params.world.first_handhold().astype(q0.dtype),
        stride=izero,
        step=izero,
        lag=zero,
        reset_step=izero,
        reset_lag=zero,
        setting=setting,
        status=izero,
        failure=izero,
        end_time=jnp.full((), jnp.nan, q0.dtype),
        peak_torque=torque,
        tau=torque,
        grasp_times=jnp.full((k,), jnp.nan, q0.dtype),
        grasp_points=jnp.full((k, 2), jnp.nan, q0.dtype),
        best_margin=jnp.full((), -jnp.inf, q0.dtype),
        forward=jnp.zeros((), bool),
        swings=izero,
        stride_swings=jnp.zeros((k,), jnp.int32),
        history=jnp.broadcast_to(
            jnp.concatenate([q0, dq0]),
            (config.delay_buffer if params.disturbance is not None else 0, 2 * body.coordinates),
        ),
        guard=jnp.stack(
            _guard(params.world, body, _chain(params.robot, 0, config),
                   params.world.first_handhold().astype(q0.dtype), izero, q0, dq0)[:2]
        ),
        starts=(jnp.full((k + 1, 2 * body.coordinates), jnp.nan, q0.dtype).at[0].set(jnp.concatenate([q0, dq0]))
                if config.record_starts else None),
    )


def _reset(config: SimConfig, ops: dict):
    """A grasp inside the step: where it happens, and the state after the impact and role swap."""
    dt = config.dt
    h, y0, ks = ops["h"], ops["y0"], ops["ks"]
    if config.event == "locate":
        # stored: the dense output, the reset times and the lag all read it
        (frac,) = dyn.materialise(locate_crossing(*ops["g"], ops["grasp"], peak=ops["peak"]))
    else:
        frac = jnp.ones_like(h)
    q_hit, dq_hit = dense_state(y0, ks, h, frac)
    t_hit = (ops["step"] + 1).astype(h.dtype) * dt - (1.0 - frac) * h
    c = ops["chain"]
    body = body_of(ops["robot"])
    c_new = _chain(ops["robot"], 1 - ops["support"], config)
    grip_hit = body.points(c, q_hit).gripper
    if config.impact == "plastic":
        q_post, dq_post = body.impact(c, c_new, q_hit, dq_hit)
    else:
        q_post, _ = body.swap(q_hit, dq_hit)
        dq_post = jnp.zeros_like(dq_hit)
    setting_post = ops["controller"].stride_start(
        stride_start_setting(ops["oscillator"], ops["feedback"], ops["stride"] + 1, q_post, dq_post), q_post, dq_post
    )
    # the next step starts from the new handhold: its guard there (the old handhold, now free)
    guard_post = _guard(ops["world"], body, c_new, ops["handhold"] + grip_hit, ops["stride"] + 1, q_post, dq_post)[:2]
    return frac, t_hit, grip_hit, q_post, dq_post, setting_post, jnp.stack(guard_post), _polar_rate(dq_hit)


class Integrated(NamedTuple):
    """What the *integrate* stage hands on: the step's size ``h`` (s), start ``y0 = (q, dq)``, RK4
    stage derivatives ``ks`` and torques ``taus`` (one per stage), the state ``q1, dq1`` at the
    step's end and the sensing-delay ``history``."""

    h: jax.Array
    y0: tuple
    ks: tuple
    taus: tuple
    q1: jax.Array
    dq1: jax.Array
    history: jax.Array


class Detected(NamedTuple):
    """What the *detect* stage finds at the step's end: the guard ``g`` and rate ``dg`` at both
    ends, grasp validity, strikes (elbow, gripper, the body's other strikers), the grasp margin,
    whether the rollout was running and stays finite, the guard's Hermite peak inside the step
    (``graze``: crossed twice inside it) and whether the step grasps."""

    g0: jax.Array
    g1: jax.Array
    dg0: jax.Array
    dg1: jax.Array
    valid: jax.Array
    strikes: tuple
    margin: jax.Array
    running: jax.Array
    finite: jax.Array
    peak_frac: jax.Array
    guard_peak: jax.Array
    graze: jax.Array
    grasp: jax.Array


class Reset(NamedTuple):
    """The *reset* stage's result (meaningful where the step grasps): the grasp's fraction of the
    step and time (s), the gripper's position (m, from the handhold), the post-impact, role-swapped
    state, the next stride's oscillator setting, its guard and the polar rate at the grasp."""

    frac: jax.Array
    t_hit: jax.Array
    grip_hit: jax.Array
    q_post: jax.Array
    dq_post: jax.Array
    setting_post: Stride
    guard_post: jax.Array
    rate_hit: jax.Array


class Accounted(NamedTuple):
    """The *account* stage's verdicts: the grasp as it stands after the single-swing rule, the
    most severe failure and whether the rollout fails or advances, the swing counter, the
    grasp-step flag ``located``, the peak torque and the step's best grasp margin."""

    grasp: jax.Array
    failure: jax.Array
    failed: jax.Array
    advance: jax.Array
    forward: jax.Array
    swings: jax.Array
    located: jax.Array
    peak: jax.Array
    step_margin: jax.Array


def integrate(config: SimConfig, params: SimParams, s: State, c) -> Integrated:
    """Stage 1: the motors' torques and the plant's acceleration from one evaluation of the body's
    terms per RK4 stage (with a disturbance: one noisy, delayed measurement, torque held), the
    motor limits, RK4 and the dense state at the step's end. ``c``: the holding chain."""
    dt = config.dt
    body = body_of(params.robot)
    c_model = None if params.model is None else _chain(params.model, s.support, config)
    h = dt + s.lag
    clock0 = (s.step - s.reset_step).astype(h.dtype) * dt + s.reset_lag - s.lag
    whole_body = drives_all_motors(params.controller)

    def control(terms, q, dq, clock, tau_tail=None):
        alpha, dalpha, ddalpha = evaluate(s.setting, clock)
        return params.controller.torque(terms, q, dq, alpha, dalpha, ddalpha, tau_tail)

    def motors(terms, q, dq, clock):
        """The limited motor torques: the elbow's, or (elbow, tail) with the tail law first, so the
        elbow's feedback linearization compensates the tail torque the plant receives; or every
        motor's from a controller that drives them all (:class:`~jaxbrach.PlanTracking`)."""
        if whole_body:
            tau = params.controller.motor_torques(q, dq, s.stride, clock)
            if body.motors == 1:
                return limit_torque(tau[0], params.u_max, config.smooth_limit)
            return jnp.stack([limit_torque(tau[0], params.u_max, config.smooth_limit),
                              limit_torque(tau[1], params.tail_u_max, config.smooth_limit)])
        if body.motors == 1:
            return limit_torque(control(terms, q, dq, clock), params.u_max, config.smooth_limit)
        law = params.tail_controller
        tau_tail = (jnp.zeros_like(q[0]) if law is None else limit_torque(
            law.torque(body.tail_observation(c if c_model is None else c_model, terms, q, dq), s.stride, s.setting,
                       clock), params.tail_u_max, config.smooth_limit))
        tau = limit_torque(control(terms, q, dq, clock, tau_tail), params.u_max, config.smooth_limit)
        return jnp.stack([tau, tau_tail])

    history = s.history
    if params.disturbance is None:

        def field(y, frac):
            q, dq = y
            terms = body.terms(c, q, dq)
            model_terms = terms if c_model is None else body.terms(c_model, q, dq)
            tau = motors(model_terms, q, dq, clock0 + frac * h)
            return (dq, body.acceleration(terms, tau)), tau

    else:  # sampled-data controller: one noisy, delayed measurement per step, torque held
        d = params.disturbance
        q_m, dq_m, tau_noise = measure(d, s.step, s.q, s.dq)
        if config.max_delay_steps > 0:
            size = config.delay_buffer
            history = history.at[s.step % size].set(jnp.concatenate([q_m, dq_m]))
            delayed = history[(s.step - jnp.minimum(d.delay_steps, s.step)) % size]
            q_m, dq_m = delayed[:2], delayed[2:]
        held = body.terms(c if c_model is None else c_model, q_m, dq_m)
        commanded = actuate(d, s.tau, control(held, q_m, dq_m, clock0) + tau_noise)
        tau_held = limit_torque(commanded, params.u_max, config.smooth_limit)
        # external pulses act on the plant beside the motor: not limited, not in the recorded torque
        tau_plant = tau_held if d.pulses is None else tau_held + pulse_torque(d.pulses, s.step.astype(h.dtype) * dt)

        def field(y, frac):
            q, dq = y
            return (dq, body.acceleration(body.terms(c, q, dq), tau_plant)), tau_held

    y0 = (s.q, s.dq)
    ks, taus = rk4_stages(field, y0, h)
    q1, dq1 = dense_state(y0, ks, h, 1.0)
    if params.disturbance is not None:
        dq1 = impulse(params.disturbance, s.step, dt, dq1)
    return Integrated(h, y0, ks, taus, q1, dq1, history)


def detect(config: SimConfig, params: SimParams, s: State, c, it: Integrated) -> Detected:
    """Stage 2: the world's guard at the step's end, its Hermite peak inside the step, strikes,
    non-finite states, and whether this step grasps."""
    h = it.h
    g0, dg0 = s.guard[0], s.guard[1]  # evaluated when this state was reached
    g1, dg1, valid, strikes, margin1 = _guard(params.world, body_of(params.robot), c, s.handhold, s.stride,
                                              it.q1, it.dq1)
    running = (s.status == RUNNING) & (s.step < config.n_steps)
    finite = jnp.all(jnp.isfinite(it.q1)) & jnp.all(jnp.isfinite(it.dq1))
    # a guard negative at both step ends can still have been crossed twice inside the step
    # (a gripper grazing into the capture band): its Hermite interpolant's peak tells
    peak_frac, guard_peak = dyn.materialise(*hermite_peak(g0, g1, h * dg0, h * dg1))
    graze = (g1 < 0) & (guard_peak >= 0)
    # as reductions over stacked flags, each predicate is computed once per step: XLA's CPU
    # backend would otherwise re-evaluate the guard inside every masked update that reads it
    grasp = jnp.all(jnp.stack([running, finite, g0 < 0, (g1 >= 0) | graze, valid]))
    return Detected(g0, g1, dg0, dg1, valid, strikes, margin1, running, finite, peak_frac, guard_peak, graze, grasp)


def reset(config: SimConfig, params: SimParams, s: State, c, it: Integrated, det: Detected) -> Reset:
    """Stage 3, only where a rollout grasps (under ``vmap``, only in the steps where one does):
    the crossing's location, the dense state there, the impact, the role swap, the next stride's
    oscillator setting and the new guard (see :func:`_reset`)."""
    h = it.h
    return Reset(*where_any(
        det.grasp,
        functools.partial(_reset, config),
        dict(g=(det.g0, det.g1, h * det.dg0, h * det.dg1), peak=(det.graze, det.peak_frac, det.guard_peak),
             grasp=det.grasp, y0=it.y0, ks=it.ks, h=h, step=s.step, stride=s.stride, chain=c, support=s.support,
             robot=params.robot, controller=params.controller, oscillator=params.oscillator,
             feedback=params.feedback, world=params.world, handhold=s.handhold),
    ))


def account(config: SimConfig, s: State, it: Integrated, det: Detected, rs: Reset) -> Accounted:
    """Stage 4: the peak torque, the most severe failure, forward swings and the single-swing
    rule, whether the rollout fails or advances, and the step's best grasp margin."""
    # a chain of maxima: a float jnp.max would be a YNNPACK kernel call every step
    peak = functools.reduce(jnp.maximum, [jnp.abs(t) for t in it.taus], s.peak_torque)
    strike_elbow, strike_gripper, strike_others = det.strikes
    # the most severe failure (the codes are ordered so)
    failure = jnp.max(
        jnp.stack([jnp.where(~det.finite, NON_FINITE, NO_FAILURE), jnp.where(strike_elbow, ELBOW_STRIKE, NO_FAILURE),
                   jnp.where(strike_gripper, GRIPPER_STRIKE, NO_FAILURE)]
                  + [jnp.where(struck, TAIL_STRIKE, NO_FAILURE) for struck in strike_others])
    ).astype(s.failure.dtype)
    # swings: a forward swing begins when theta's rate turns positive (hysteresis SWING_RATE),
    # read where the stride's step ends: at the grasp in a grasp step, else at the step's end
    located = grasp = det.grasp
    rate = jnp.where(located, rs.rate_hit, _polar_rate(it.dq1))
    forward = jnp.where(rate > SWING_RATE, True, jnp.where(rate < -SWING_RATE, False, s.forward))
    swings = s.swings + (forward & ~s.forward).astype(s.swings.dtype)
    if config.max_swings is not None:
        # a forward swing too many begun before the grasp fails the stride instead of the grasp
        too_many = swings > config.max_swings
        failure = jnp.where(too_many & (located | (failure == NO_FAILURE)), MULTI_SWING, failure)
        grasp = located & ~too_many
    running = det.running
    failed = running & ~grasp & (failure != NO_FAILURE)
    advance = running & ~grasp & ~failed
    # stored, like every value that several of the masked updates below read
    failure, failed, advance = dyn.materialise(failure, failed.astype(failure.dtype), advance.astype(failure.dtype))
    failed, advance = failed != 0, advance != 0
    # the margin's best inside the step: the guard's peak, where valid (the guard is the margin then)
    (step_margin,) = dyn.materialise(
        jnp.maximum(det.margin, jnp.where(det.valid & (det.g0 < 0), jnp.minimum(det.guard_peak, 0.0), -jnp.inf))
    )
    return Accounted(grasp, failure, failed, advance, forward, swings, located, peak, step_margin)


def record(config: SimConfig, s: State, it: Integrated, det: Detected, rs: Reset, acc: Accounted) -> State:
    """Stage 5: the new state, each field picked between the grasp, the ordinary advance and the
    frozen state of an ended rollout (a failure freezes at the last good state)."""
    dt = config.dt
    h = it.h
    grasp, advance, failed, located = acc.grasp, acc.advance, acc.failed, acc.located
    running, finite = det.running, det.finite
    new_support = 1 - s.support
    new_stride = s.stride + 1
    slot = jnp.arange(config.slots) == s.stride
    done = new_stride >= config.target_strides
    t1 = (s.step + 1).astype(h.dtype) * dt

    def pick(on_grasp, on_advance, old):
        return jnp.where(grasp, on_grasp, jnp.where(advance, on_advance, old))

    return State(
        q=pick(rs.q_post, it.q1, s.q),
        dq=pick(rs.dq_post, it.dq1, s.dq),
        support=jnp.where(grasp, new_support, s.support),
        handhold=jnp.where(grasp, s.handhold + rs.grip_hit, s.handhold),
        stride=jnp.where(grasp, new_stride, s.stride),
        step=jnp.where(grasp | advance, s.step + 1, s.step),  # a failure freezes at the last good state
        lag=pick((1.0 - rs.frac) * h, jnp.zeros_like(h), s.lag),
        reset_step=jnp.where(grasp, s.step + 1, s.reset_step),
        reset_lag=jnp.where(grasp, (1.0 - rs.frac) * h, s.reset_lag),
        setting=jax.tree.map(lambda a, b: jnp.where(grasp, a, b), rs.setting_post, s.setting),
        status=jnp.where(grasp & done, SUCCESS, jnp.where(failed, FAILED, s.status)),
        failure=jnp.where(failed, acc.failure, s.failure),
        end_time=jnp.where(grasp & done, rs.t_hit, jnp.where(failed, jnp.where(located, rs.t_hit, t1), s.end_time)),
        peak_torque=jnp.where(running & finite, acc.peak, s.peak_torque),
        tau=jnp.where(running & finite, it.taus[3], s.tau),
        grasp_times=jnp.where(grasp & slot, rs.t_hit, s.grasp_times),
        grasp_points=jnp.where((grasp & slot)[:, None], s.handhold + rs.grip_hit, s.grasp_points),
        best_margin=jnp.where(
            grasp, -jnp.inf, jnp.where(advance, jnp.maximum(s.best_margin, acc.step_margin), s.best_margin)
        ),
        forward=jnp.where(grasp, False, jnp.where(advance, acc.forward, s.forward)),
        swings=jnp.where(grasp, 0, jnp.where(advance, acc.swings, s.swings)),
        stride_swings=jnp.where(grasp & slot, acc.swings, s.stride_swings),
        history=jnp.where(running, it.history, s.history),
        guard=pick(rs.guard_post, jnp.stack([det.g1, det.dg1]), s.guard),
        starts=None if s.starts is None else jnp.where(
            (grasp & (jnp.arange(config.slots + 1) == new_stride))[:, None],
            jnp.concatenate([rs.q_post, rs.dq_post]), s.starts,
        ),
    )


def step(config: SimConfig, params: SimParams, s: State) -> State:
    """Advance one grid step (or from a located grasp to the next grid point): the pipeline
    :func:`integrate`, :func:`detect`, :func:`reset`, :func:`account`, :func:`record` over one
    :class:`State` (docs/design.md, "The step")."""
    c = _chain(params.robot, s.support, config)
    it = integrate(config, params, s, c)
    det = detect(config, params, s, c, it)
    rs = reset(config, params, s, c, it, det)
    acc = account(config, s, it, det, rs)
    return record(config, s, it, det, rs, acc)


def at_fixed_point(before: State, after: State) -> jax.Array:
    """Whether ``after = step(before)`` is an exact fixed point of an autonomous step.

    True when both states are running on the grid (no lag), ``q`` and ``dq`` repeat bit for bit
    and the stride's oscillator is identically zero (``alpha0 = nu0 = 0``, so the step does not
    depend on the clock). Without a disturbance (whose noise and pulses depend on the step) the
    step map then returns the same ``q, dq`` at every later step: no grasp, strike or failure
    can follow, torque, guard and margin repeat, and the rollout times out at the horizon with
    the summary it has now. (The target-dynamics baseline started from rest is such a case.)
    """
    return jnp.all(jnp.stack([
        before.status == RUNNING, after.status == RUNNING, before.lag == 0, after.lag == 0,
        before.stride == after.stride, jnp.all(before.q == after.q), jnp.all(before.dq == after.dq),
        after.setting.alpha0 == 0, after.setting.nu0 == 0,
    ]))


def summarize(config: SimConfig, params: SimParams, s: State) -> Summary:
    """Summary of a final state (a rollout still running at the horizon has timed out)."""
    timed_out = s.status == RUNNING
    start = params.world.first_handhold().astype(s.handhold.dtype)
    previous = jnp.concatenate([start[None], s.grasp_points[:-1]], axis=0)
    made = jnp.arange(config.slots) < s.stride
    # double where: the nan of a slot not made must not reach reverse-mode gradients of the
    # previous slot's grasp point through sqrt's derivative
    gap = jnp.where(made[:, None], s.grasp_points - previous, 1.0)
    lengths = jnp.where(made, jnp.sqrt(jnp.sum(gap * gap, axis=-1)), jnp.nan)  # nan beyond the strides made
    horizon = jnp.asarray(config.n_steps * config.dt, s.lag.dtype)
    return Summary(
        strides=s.stride,
        grasp_times=s.grasp_times,
        grasp_points=s.grasp_points,
        stride_lengths=lengths,
        success=s.status == SUCCESS,
        failure=jnp.where(timed_out, TIMEOUT, s.failure),
        end_time=jnp.where(timed_out, horizon, s.end_time),
        climb=s.handhold[1] - start[1],
        max_abs_torque=s.peak_torque,
        best_margin=s.best_margin,
        swings=s.stride_swings,
        final_q=s.q,
        final_dq=s.dq,
        stride_starts=s.starts,
    )


def rollout(config: SimConfig, params: SimParams, q0, dq0=None):
    """Simulate one rollout from ``q0`` (rad, shape (n,): (2,), or (3,) with a tail) and ``dq0``
    (rad/s, default rest).

    Pure and traceable: ``jax.jit``, ``jax.vmap`` and ``jax.grad`` apply. Inputs are *not*
    validated here (use :func:`simulate`, or :func:`validate` first).

    Returns:
        A :class:`Summary`, or ``(Summary, Trace)`` when ``config.output == "trace"``.
    """
    q0 = as_state_array(q0)
    dq0 = jnp.zeros_like(q0) if dq0 is None else jnp.asarray(dq0, dtype=q0.dtype)
    state = initial_state(config, params, q0, dq0)
    trace = config.output == "trace"

    def inner(s, _):
        return step(config, params, s), None

    def chunk(s, _):
        s, _ = jax.lax.scan(inner, s, None, length=config.decimate)
        return s, (_trace_sample(config, s) if trace else None)

    if config.checkpoint:
        chunk = jax.checkpoint(chunk)
    final, samples = jax.lax.scan(chunk, state, None, length=config.n_chunks)
    summary = summarize(config, params, final)
    return (summary, samples) if trace else summary


def _trace_sample(config: SimConfig, s: State) -> Trace:
    dt = config.dt
    clock = (s.step - s.reset_step).astype(s.lag.dtype) * dt + s.reset_lag - s.lag
    alpha, _, _ = evaluate(s.setting, clock)
    return Trace(
        t=s.step.astype(s.lag.dtype) * dt - s.lag,
        q=s.q,
        dq=s.dq,
        theta=s.q[0] + 0.5 * s.q[1],
        alpha=alpha,
        tau=s.tau,
        support=s.support,
        handhold=s.handhold,
        stride=s.stride,
        status=s.status,
    )


def validate(config: SimConfig, params: SimParams, q0=None, dq0=None) -> None:
    """Check every user input eagerly (before compiling); raise :class:`InputError`."""
    config.validate()
    validate_robot(params.robot, "robot")
    if params.model is not None:
        validate_robot(params.model, "model")
    body = body_of(params.robot)
    tailed = params.robot.tail is not None
    if params.model is not None and (params.model.tail is not None) != tailed:
        raise InputError("model: the controller's model must have a tail exactly when the robot has one")
    if params.tail_controller is not None:
        if not tailed:
            raise InputError("tail_controller is set but robot.tail is None; give the robot a tail "
                             "(jaxbrach.paper_robot(tail=jaxbrach.Link(...))) or drop the tail law")
        validate_tail_law(params.tail_controller)
    if tailed and params.disturbance is not None:
        raise InputError("disturbance: sensing noise, delay and pulses are not supported for a robot with a tail yet")
    if tailed and params.feedback is not None:
        raise InputError("feedback: stride feedback is not supported for a robot with a tail yet")
    if is_concrete(params.tail_u_max):
        check_positive("tail_u_max", params.tail_u_max, allow_inf=True)
    validate_controller(params.controller, body=body)
    if drives_all_motors(params.controller) and params.tail_controller is not None:
        raise InputError(f"tail_controller: controller kind {params.controller.kind!r} drives the tail motor itself; "
                         "set tail_controller to None")
    if drives_all_motors(params.controller) and params.disturbance is not None:
        raise InputError(f"disturbance: controller kind {params.controller.kind!r} is not supported with a disturbance yet")
    validate_world(params.world)
    validate_oscillator(params.oscillator)
    validate_feedback(params.feedback, np.shape(params.oscillator.alpha0)[-1])
    validate_disturbance(params.disturbance, config.max_delay_steps)
    if is_concrete(params.u_max):
        check_positive("u_max", params.u_max, allow_inf=True)
    for name, value in (("q0", q0), ("dq0", dq0)):
        if value is None or not is_concrete(value):
            continue
        arr = np.asarray(value, dtype=float)
        if arr.shape[-1:] != (body.coordinates,):
            names = "theta1, theta2" + (", theta3" if tailed else "")
            raise InputError(f"{name} has shape {arr.shape}; it must end in {body.coordinates} ({names})")
        check_finite(name, arr)


# rollouts vmapped at once by rollout_batch: every fused computation of a step then works on
# arrays that stay in cache (at 2048 lanes per device climb-fl ran 1.7x faster than at 32768)
BLOCK = 2048


def rollout_batch(config: SimConfig, params: SimParams, q0, dq0=None, *, params_batched: bool = False,
                  block: int = BLOCK):
    """``B`` rollouts from ``q0`` (rad, shape (B, n)) and ``dq0`` (rad/s, default rest).

    ``vmap`` of :func:`rollout` over blocks of at most ``block`` rollouts, the blocks one after
    another (``lax.map``), so that each step's arrays stay in cache; the result is that of
    ``jax.vmap(rollout)``, leaves with a leading axis B. Trace output is one ``vmap`` (its
    samples dominate the memory, which blocks would copy once more). ``params`` are shared unless
    ``params_batched`` (every leaf then has a leading axis B). Pure and traceable, like
    :func:`rollout`; inputs are not validated here (see :func:`simulate`).
    """
    if int(block) != block or block < 1:
        raise InputError(f"block={block} must be an integer >= 1")
    q0 = as_state_array(q0)
    dq0 = jnp.zeros_like(q0) if dq0 is None else jnp.broadcast_to(jnp.asarray(dq0, q0.dtype), q0.shape)
    batch = q0.shape[0]
    p_axis = 0 if params_batched else None
    one_block = jax.vmap(lambda p, q, dq: rollout(config, p, q, dq), in_axes=(p_axis, 0, 0))
    if batch <= block or config.output == "trace":
        return one_block(params, q0, dq0)
    n = -(-batch // block)

    def blocks(x):  # (B, ...) -> (n, block, ...), the last block padded with the last rollout
        x = jnp.concatenate([x, jnp.repeat(x[-1:], n * block - batch, axis=0)])
        return x.reshape((n, block) + x.shape[1:])

    batched = (jax.tree.map(blocks, params) if params_batched else None, blocks(q0), blocks(dq0))
    out = jax.lax.map(lambda a: one_block(params if a[0] is None else a[0], a[1], a[2]), batched)
    return jax.tree.map(lambda x: x.reshape((n * block,) + x.shape[2:])[:batch], out)


def simulate(config: SimConfig, params: SimParams, q0, dq0=None, *, params_batched: bool = False):
    """Validate, then run one rollout or a batch, compiled once per config and shape.

    ``q0`` (and ``dq0``) of shape (n,) run one rollout (``n`` = 2, or 3 with a tail); shape (B, n) run B rollouts with
    ``vmap``, sharing ``params`` unless ``params_batched`` (every leaf of ``params`` then has a
    leading axis B). For other mixes, ``jax.vmap`` :func:`rollout` with your own ``in_axes``.
    """
    validate(config, params, q0, dq0)
    q0 = as_state_array(q0)
    dq0 = jnp.zeros_like(q0) if dq0 is None else jnp.asarray(dq0, dtype=q0.dtype)
    if q0.ndim == 1:
        return _compiled(config, False, False)(params, q0, dq0)
    if q0.ndim != 2:
        raise InputError(f"q0 has shape {q0.shape}; it must be (n,) or (B, n)")
    return _compiled(config, True, params_batched)(params, q0, jnp.broadcast_to(dq0, q0.shape))


def nominal_feedback(config: SimConfig, params: SimParams, q0, gain, dq0=None) -> StrideFeedback:
    """``StrideFeedback(gain, reference)`` with the references of ``params``'s nominal rollout.

    Runs one rollout of ``params`` with the feedback off from ``q0`` (rad, (2,)) and ``dq0``
    (rad/s, default rest) under ``config`` (with ``record_starts``) and takes
    ``reference = feedback_reference(summary, S)``: row ``j`` the state stride ``j`` starts from
    (rows beyond the strides that rollout makes repeat its last start state). ``gain``: shape
    ``(S, 3, 4)``, ``S`` the oscillator schedule's length. Validated eagerly; not traceable.
    """
    params = dataclasses.replace(params, feedback=None)
    validate(config, params, q0, dq0)
    stages = np.shape(params.oscillator.alpha0)[-1]
    validate_gain(gain, stages)
    if np.ndim(q0) != 1:
        raise InputError(f"q0 has shape {np.shape(q0)}; nominal_feedback runs one rollout, from q0 of shape (2,)")
    summary = simulate(dataclasses.replace(config, record_starts=True, output="summary"), params, q0, dq0)
    reference = feedback_reference(summary, stages)
    return StrideFeedback(jnp.asarray(gain, reference.dtype), reference)


_CACHE: dict = {}


def _compiled(config: SimConfig, batched: bool, params_batched: bool):
    key = (config, batched, params_batched)
    if key not in _CACHE:
        if batched:
            fn = functools.partial(rollout_batch, config, params_batched=params_batched)
        else:
            fn = functools.partial(rollout, config)
        _CACHE[key] = jax.jit(fn)
    return _CACHE[key]
