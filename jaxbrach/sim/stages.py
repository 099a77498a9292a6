"""One step of a hybrid rollout as named stages over a :class:`~jaxbrach.State`:
*integrate* (control and dynamics inside RK4), *detect* (guard, grasp and strike events), *reset*
(impact, role swap, oscillator restart), *account* (failures, stride bookkeeping) and *record*.

Time keeping: the scan runs on the grid ``t_n = n dt``. A grasp found at ``t*`` inside step
``n`` resets the state at ``t*``; the next step then runs from ``t*`` to ``t_{n+2}`` (size
``dt + lag``), so the grid never shifts and ``t*`` stays differentiable.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..control.controllers import drives_all_motors, limit_torque
from ..control.feedback import stride_start_setting
from ..control.oscillator import Stride, evaluate
from ..core.masked import where_any
from ..core.numerics import materialise
from ..physics.body import body_of
from ..physics.integrate import dense_state, hermite_peak, locate_crossing, rk4_stages
from ..physics.robot import Robot
from .config import (
    ELBOW_STRIKE,
    FAILED,
    GRIPPER_STRIKE,
    MULTI_SWING,
    NO_FAILURE,
    NON_FINITE,
    RUNNING,
    SUCCESS,
    SWING_RATE,
    TAIL_STRIKE,
    TIMEOUT,
    SimConfig,
    SimParams,
    State,
    Summary,
    as_state_array,
)
from .disturbance import actuate, impulse, measure, pulse_torque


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
            _guard(
                params.world,
                body,
                _chain(params.robot, 0, config),
                params.world.first_handhold().astype(q0.dtype),
                izero,
                q0,
                dq0,
            )[:2]
        ),
        starts=(
            jnp.full((k + 1, 2 * body.coordinates), jnp.nan, q0.dtype).at[0].set(jnp.concatenate([q0, dq0]))
            if config.record_starts
            else None
        ),
        mode=izero,
    )


def _reset(config: SimConfig, ops: dict):
    """A grasp inside the step: where it happens, and the state after the impact and role swap."""
    dt = config.dt
    h, y0, ks = ops["h"], ops["y0"], ops["ks"]
    if config.event == "locate":
        # stored: the dense output, the reset times and the lag all read it
        (frac,) = materialise(locate_crossing(*ops["g"], ops["grasp"], peak=ops["peak"]))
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
    if config.impact == "settle":  # the hand closes on the world's seat, both hands hold at rest
        grip_hit = ops["world"].seat(ops["handhold"] + grip_hit, ops["stride"]) - ops["handhold"]
        q_post = body.reach(c_new, q_post, -grip_hit)
    setting_post = ops["controller"].stride_start(
        stride_start_setting(ops["oscillator"], ops["feedback"], ops["stride"] + 1, q_post, dq_post), q_post, dq_post
    )
    # the next step starts from the new handhold: its guard there (the old handhold, now free)
    guard_post = _guard(ops["world"], body, c_new, ops["handhold"] + grip_hit, ops["stride"] + 1, q_post, dq_post)[:2]
    return frac, t_hit, grip_hit, q_post, dq_post, setting_post, jnp.stack(guard_post), _polar_rate(dq_hit)


class Integrated(NamedTuple):
    """What the *integrate* stage hands on: the step's size ``h`` (s), start ``y0 = (q, dq)``, RK4
    stage derivatives ``ks`` and torques ``taus`` (one per stage), the state ``q1, dq1`` at the
    step's end, the sensing-delay ``history`` and the controller's latched ``mode``."""

    h: jax.Array
    y0: tuple
    ks: tuple
    taus: tuple
    q1: jax.Array
    dq1: jax.Array
    history: jax.Array
    mode: jax.Array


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

    def limited(tau):
        """Every motor's torque within its limit: the elbow's (a scalar with one motor), or
        (elbow, tail) within the elbow's and the tail's."""
        if body.motors == 1:
            return limit_torque(tau, params.u_max, config.smooth_limit)
        return jnp.stack(
            [
                limit_torque(tau[0], params.u_max, config.smooth_limit),
                limit_torque(tau[1], params.tail_u_max, config.smooth_limit),
            ]
        )

    def motors(terms, q, dq, clock, mode=None):
        """The limited motor torques: the elbow's, or (elbow, tail) with the tail law first, so the
        elbow's feedback linearization compensates the tail torque the plant receives; or every
        motor's from a controller that drives them all (:class:`~jaxbrach.PlanTracking`; one
        that switches, ``Controller.switch``, is told its ``mode``)."""
        if whole_body:
            extra = {} if mode is None else {"mode": mode}
            tau = params.controller.motor_torques(q, dq, s.stride, clock, **extra)
            return limited(tau[0] if body.motors == 1 else tau)
        if body.motors == 1:
            return limited(control(terms, q, dq, clock))
        law = params.tail_controller
        tau_tail = (
            jnp.zeros_like(q[0])
            if law is None
            else limit_torque(
                law.torque(
                    body.tail_observation(c if c_model is None else c_model, terms, q, dq), s.stride, s.setting, clock
                ),
                params.tail_u_max,
                config.smooth_limit,
            )
        )
        tau = limit_torque(control(terms, q, dq, clock, tau_tail), params.u_max, config.smooth_limit)
        return jnp.stack([tau, tau_tail])

    history = s.history
    switch = getattr(params.controller, "switch", None)
    if params.disturbance is None:
        mode = s.mode if switch is None else switch(s.mode, s.q, s.dq)

        def field(y, frac):
            q, dq = y
            terms = body.terms(c, q, dq)
            model_terms = terms if c_model is None else body.terms(c_model, q, dq)
            tau = motors(model_terms, q, dq, clock0 + frac * h, None if switch is None else mode)
            return (dq, body.acceleration(terms, tau)), tau

    else:  # sampled-data controller: one delayed, noisy measurement per step, torque held
        d = params.disturbance
        n = body.coordinates
        if config.max_delay_steps > 0:  # the delay acts on the true state, the noise after it
            size = config.delay_buffer
            history = history.at[s.step % size].set(jnp.concatenate([s.q, s.dq]))
            delayed = history[(s.step - jnp.minimum(d.delay_steps, s.step)) % size]
            q_m, dq_m, tau_noise = measure(d, s.step, delayed[:n], delayed[n:], body.motors)
        else:
            q_m, dq_m, tau_noise = measure(d, s.step, s.q, s.dq, body.motors)
        mode = s.mode if switch is None else switch(s.mode, q_m, dq_m)
        held = body.terms(c if c_model is None else c_model, q_m, dq_m)
        # the limited command through the actuator, then the motor's noise, then the limit
        # (the order of double_pendulum's Simulator.get_real_applied_u), each motor its own
        commanded = motors(held, q_m, dq_m, clock0, None if switch is None else mode)
        tau_held = limited(actuate(d, s.tau, commanded) + tau_noise)
        # external pulses act on the elbow beside the motor: not limited, not in the recorded torque
        if d.pulses is None:
            tau_plant = tau_held
        else:
            pulse = pulse_torque(d.pulses, s.step.astype(h.dtype) * dt)
            tau_plant = tau_held + pulse if body.motors == 1 else tau_held.at[0].add(pulse)

        def field(y, frac):
            q, dq = y
            return (dq, body.acceleration(body.terms(c, q, dq), tau_plant)), tau_held

    y0 = (s.q, s.dq)
    ks, taus = rk4_stages(field, y0, h)
    q1, dq1 = dense_state(y0, ks, h, 1.0)
    if params.disturbance is not None:
        dq1 = impulse(params.disturbance, s.step, dt, dq1)
    return Integrated(h, y0, ks, taus, q1, dq1, history, mode)


def detect(config: SimConfig, params: SimParams, s: State, c, it: Integrated) -> Detected:
    """Stage 2: the world's guard at the step's end, its Hermite peak inside the step, strikes,
    non-finite states, and whether this step grasps."""
    h = it.h
    g0, dg0 = s.guard[0], s.guard[1]  # evaluated when this state was reached
    g1, dg1, valid, strikes, margin1 = _guard(
        params.world, body_of(params.robot), c, s.handhold, s.stride, it.q1, it.dq1
    )
    running = (s.status == RUNNING) & (s.step < config.n_steps)
    finite = jnp.all(jnp.isfinite(it.q1)) & jnp.all(jnp.isfinite(it.dq1))
    # a guard negative at both step ends can still have been crossed twice inside the step
    # (a gripper grazing into the capture band): its Hermite interpolant's peak tells
    peak_frac, guard_peak = materialise(*hermite_peak(g0, g1, h * dg0, h * dg1))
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
    return Reset(
        *where_any(
            det.grasp,
            functools.partial(_reset, config),
            dict(
                g=(det.g0, det.g1, h * det.dg0, h * det.dg1),
                peak=(det.graze, det.peak_frac, det.guard_peak),
                grasp=det.grasp,
                y0=it.y0,
                ks=it.ks,
                h=h,
                step=s.step,
                stride=s.stride,
                chain=c,
                support=s.support,
                robot=params.robot,
                controller=params.controller,
                oscillator=params.oscillator,
                feedback=params.feedback,
                world=params.world,
                handhold=s.handhold,
            ),
        )
    )


def account(config: SimConfig, s: State, it: Integrated, det: Detected, rs: Reset) -> Accounted:
    """Stage 4: the peak torque, the most severe failure, forward swings and the single-swing
    rule, whether the rollout fails or advances, and the step's best grasp margin."""
    # a chain of maxima: a float jnp.max would be a YNNPACK kernel call every step
    peak = functools.reduce(jnp.maximum, [jnp.abs(t) for t in it.taus], s.peak_torque)
    strike_elbow, strike_gripper, strike_others = det.strikes
    # the most severe failure (the codes are ordered so)
    failure = jnp.max(
        jnp.stack(
            [
                jnp.where(~det.finite, NON_FINITE, NO_FAILURE),
                jnp.where(strike_elbow, ELBOW_STRIKE, NO_FAILURE),
                jnp.where(strike_gripper, GRIPPER_STRIKE, NO_FAILURE),
            ]
            + [jnp.where(struck, TAIL_STRIKE, NO_FAILURE) for struck in strike_others]
        )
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
    failure, failed, advance = materialise(failure, failed.astype(failure.dtype), advance.astype(failure.dtype))
    failed, advance = failed != 0, advance != 0
    # the margin's best inside the step: the guard's peak, where valid (the guard is the margin then)
    (step_margin,) = materialise(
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
        starts=None
        if s.starts is None
        else jnp.where(
            (grasp & (jnp.arange(config.slots + 1) == new_stride))[:, None],
            jnp.concatenate([rs.q_post, rs.dq_post]),
            s.starts,
        ),
        mode=jnp.where(running, it.mode, s.mode),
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
    return jnp.all(
        jnp.stack(
            [
                before.status == RUNNING,
                after.status == RUNNING,
                before.lag == 0,
                after.lag == 0,
                before.stride == after.stride,
                jnp.all(before.q == after.q),
                jnp.all(before.dq == after.dq),
                after.setting.alpha0 == 0,
                after.setting.nu0 == 0,
            ]
        )
    )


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
