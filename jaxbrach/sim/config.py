"""What a rollout is given and what it returns: its static settings (:class:`SimConfig`), its
traced parameters (:class:`SimParams`), the per-step :class:`State`, the final :class:`Summary`
and the :class:`Trace`; :func:`validate` checks them all eagerly, before anything compiles.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..control.controllers import Controller, drives_all_motors, validate_controller
from ..control.feedback import StrideFeedback, validate_feedback
from ..control.oscillator import Oscillator, Stride, validate_oscillator
from ..control.tail_laws import EnergyPumpingTail, PhaseLockedTail, validate_tail_law
from ..core.errors import InputError, check_choice, check_finite, check_positive, is_concrete
from ..physics.acrobot import Acrobot, validate_acrobot
from ..physics.body import body_of
from ..physics.robot import Robot, validate_robot
from ..physics.world import World, validate_world
from .disturbance import Disturbance, validate_disturbance

RUNNING, SUCCESS, FAILED = 0, 1, 2
FAILURES = ("none", "gripper_strike", "elbow_strike", "non_finite", "timeout", "multi_swing", "tail_strike")
NO_FAILURE, GRIPPER_STRIKE, ELBOW_STRIKE, NON_FINITE, TIMEOUT, MULTI_SWING, TAIL_STRIKE = range(7)
IMPACTS = ("plastic", "arrest", "settle")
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
        impact: ``"plastic"`` (floating-base plastic impact), ``"arrest"`` (all velocity lost) or
            ``"settle"`` (all velocity lost and the grasping hand closes on the world's ``seat``,
            the member's nearest point or the rung, the robot taking the two-hand configuration
            there: both hands hold at rest before the next release; the two-link robot only).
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

    def validate(self) -> SimConfig:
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
        check_choice("impact", self.impact, IMPACTS)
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
    shape ``()`` for one motor and ``(m,)`` for several (see :mod:`jaxbrach.physics.body`).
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
    mode: jax.Array  # int, a switching controller's latched mode (0 at the start; see Controller.switch)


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


def validate(config: SimConfig, params: SimParams, q0=None, dq0=None) -> None:
    """Check every user input eagerly (before compiling); raise :class:`InputError`."""
    config.validate()
    check_robot = validate_acrobot if isinstance(params.robot, Acrobot) else validate_robot
    check_robot(params.robot, "robot")
    if params.model is not None:
        check_robot(params.model, "model")
    body = body_of(params.robot)
    tailed = params.robot.tail is not None
    if params.model is not None and (params.model.tail is not None) != tailed:
        raise InputError("model: the controller's model must have a tail exactly when the robot has one")
    if params.tail_controller is not None:
        if not tailed:
            raise InputError(
                "tail_controller is set but robot.tail is None; give the robot a tail "
                "(jaxbrach.paper_robot(tail=jaxbrach.Link(...))) or drop the tail law"
            )
        validate_tail_law(params.tail_controller)
    if tailed and params.feedback is not None:
        raise InputError("feedback: stride feedback is not supported for a robot with a tail yet")
    if is_concrete(params.tail_u_max):
        check_positive("tail_u_max", params.tail_u_max, allow_inf=True)
    validate_controller(params.controller, body=body)
    if drives_all_motors(params.controller) and params.tail_controller is not None:
        raise InputError(
            f"tail_controller: controller kind {params.controller.kind!r} drives the tail motor itself; "
            "set tail_controller to None"
        )
    validate_world(params.world)
    if config.impact == "settle":
        if not hasattr(body, "reach"):
            raise InputError(
                "impact='settle' is supported for the two-link brachiator only "
                "(not for a robot with a tail or the fixed-base acrobot)"
            )
        if not hasattr(params.world, "seat"):
            raise InputError(
                f"impact='settle' needs a world a hand can close on (member, ladder); "
                f"world kind {params.world.kind!r} has no seat"
            )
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
