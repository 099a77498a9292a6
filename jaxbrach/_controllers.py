"""Elbow controllers that synchronise ``theta = theta1 + theta2/2`` with the oscillator.

All controllers read the shared model terms of the current state (the body's ``terms``, see
:mod:`jaxbrach._body`), so the model is evaluated once per RK4 stage for both the plant and the
controller (unless the controller is given a model of its own, as in model-error studies). Gains
are pytree leaves, so they batch under ``vmap`` and differentiate. A robot with a tail adds a
tail law (:class:`PhaseLockedTail`, :class:`EnergyPumpingTail`) beside the elbow controller.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar, NamedTuple, Protocol

import jax
import jax.numpy as jnp

import numpy as np

from ._dynamics import ModelTerms, sincos, wrap_angle
from ._errors import InputError, check_finite, check_positive, is_concrete
from ._oscillator import Stride
from ._registry import kind_of, register


def sync_error(q, dq, alpha, dalpha, lam1):
    """``theta - alpha``, ``theta' - alpha'`` and the auxiliary ``x`` of seed eq. (4)."""
    e = q[0] + 0.5 * q[1] - alpha
    de = dq[0] + 0.5 * dq[1] - dalpha
    return e, de, de + lam1 * e


class Controller(Protocol):
    """What the rollout asks of an elbow controller (a frozen dataclass of gains, a pytree).

    ``kind`` is its short name in parameter files and studies; every dataclass field is a
    positive gain (a scalar leaf, validated and saved by name) unless the class names its array
    fields (``array_fields``, as the tail laws do) and checks itself (``validate(name, body)``);
    ``uses_model`` says whether it reads the model terms (an exact-model study compares only
    those).

    An elbow controller has ``torque``: the elbow's torque from the model terms and the
    oscillator. A controller that sets ``drives_all_motors = True`` (:class:`PlanTracking`)
    has ``motor_torques(q, dq, stride, clock)`` instead: every motor's torque, shape
    ``(motors,)``, from the state, the stride index and the stride's clock (s since its grasp);
    a tail law is then not used.
    """

    kind: ClassVar[str]
    uses_model: ClassVar[bool]

    def torque(self, terms: ModelTerms, q, dq, alpha, dalpha, ddalpha, tau_tail=None): ...

    def stride_start(self, setting: Stride, q, dq) -> Stride: ...


# the controller types by short name, as parameter files and Monte-Carlo studies spell them
CONTROLLER_TYPES: dict[str, type] = {}


def register_controller(cls: type) -> type:
    """Make the controller class ``cls`` (see :class:`Controller`) known to parameter files,
    validation and studies under ``cls.kind``; returns ``cls`` (use it as a decorator)."""
    law = "motor_torques" if drives_all_motors(cls) else "torque"
    return register(CONTROLLER_TYPES, cls, "controller", (law, "stride_start", "uses_model"))


def drives_all_motors(ctrl) -> bool:
    """Whether the controller (or its class) gives every motor's torque (see :class:`Controller`)."""
    return bool(getattr(ctrl, "drives_all_motors", False))


@register_controller
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FeedbackLinearization:
    """Seed eq. (6): ``x' = -lam2 x``. Gains in 1/s."""

    kind: ClassVar[str] = "fl"
    lam1: jax.Array | float = 5.0
    lam2: jax.Array | float = 5.0

    def torque(self, terms: ModelTerms, q, dq, alpha, dalpha, ddalpha, tau_tail=None):
        """Elbow torque (N m); with a tail, ``tau_tail`` (N m) is the tail motor's, compensated."""
        _, de, x = sync_error(q, dq, alpha, dalpha, self.lam1)
        gain, drift, offset = terms.theta_channel(tau_tail)
        return offset + (drift + ddalpha - self.lam1 * de - self.lam2 * x) / gain

    def stride_start(self, setting: Stride, q, dq) -> Stride:
        return setting

    uses_model = True


@register_controller
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SlidingMode:
    """Seed eq. (13)-(14): ``tau = -(k0 + c2 |dq|^2) sat(x / eps)``, model-free.

    ``k0 = eps0 + c1`` (N m), ``c2`` (N m s^2), ``eps`` boundary layer (rad/s), ``lam1`` (1/s).
    """

    kind: ClassVar[str] = "smc"
    lam1: jax.Array | float = 5.0
    k0: jax.Array | float = 7.0
    c2: jax.Array | float = 0.1
    eps: jax.Array | float = 0.01

    def torque(self, terms: ModelTerms, q, dq, alpha, dalpha, ddalpha, tau_tail=None):
        """Elbow torque (N m); model-free, so a tail's torque is not compensated."""
        _, _, x = sync_error(q, dq, alpha, dalpha, self.lam1)
        gain = self.k0 + self.c2 * (dq[0] ** 2 + dq[1] ** 2)
        return -gain * jnp.clip(x / self.eps, -1.0, 1.0)

    def stride_start(self, setting: Stride, q, dq) -> Stride:
        return setting

    uses_model = False


@register_controller
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class TargetDynamics(FeedbackLinearization):
    """Baseline of the seed's ref. [15]: feedback linearization onto ``theta'' = -omega^2 theta``.

    The oscillator is started from the robot's own ``theta, theta'`` at the start of every swing,
    so the target motion is reverse-time symmetric: from rest it never leaves rest, and a gripper
    starting below the member swings to the mirror point, below the member on the other side.
    """

    kind: ClassVar[str] = "td"

    def stride_start(self, setting: Stride, q, dq) -> Stride:
        return Stride(q[0] + 0.5 * q[1], dq[0] + 0.5 * dq[1], setting.omega)


def controller_kind(ctrl) -> str:
    """``"fl"``, ``"smc"``, ``"td"`` (or a registered kind): the short name of ``ctrl``'s exact type."""
    return kind_of(CONTROLLER_TYPES, ctrl, "controller")


# the tail laws by short name, as parameter files spell them
TAIL_LAWS: dict[str, type] = {}


def register_tail_law(cls: type) -> type:
    """Make the tail-law class ``cls`` known under ``cls.kind``: a dataclass with
    ``torque(obs, stride, setting, clock)`` (``obs`` a :class:`TailObservation`) and
    ``validate(name)``; returns ``cls``."""
    return register(TAIL_LAWS, cls, "tail law", ("torque", "validate"))


class TailObservation(NamedTuple):
    """What a tail law sees at one state (scalars; the body computes it from the terms the elbow
    controller uses, so a controller given a model of its own sees that model's energy).

    ``angle``, ``rate``: the tail's absolute angle (rad from the downward vertical,
    counter-clockwise) and rate (rad/s); ``theta_rate``: the swing's phase rate
    ``theta1' + theta2'/2`` (rad/s, the oscillator's variable); ``energy``: the robot's mechanical
    energy ``T + V`` (J, potential zero at the handhold's height, as :func:`jaxbrach.energy`).
    """

    angle: jax.Array
    rate: jax.Array
    theta_rate: jax.Array
    energy: jax.Array


def _stride_entries(law, stride, fields):
    """Entry ``min(stride, S - 1)`` of each per-stride field of ``law``."""
    k = jnp.minimum(stride, jnp.shape(getattr(law, fields[0]))[-1] - 1)
    return tuple(jnp.asarray(getattr(law, f))[k] for f in fields)


def _validate_schedule(law, name: str):
    """A tail law's per-stride fields (``array_fields``): finite arrays of one length S >= 1; its
    other fields: positive gains."""
    fields = tuple(law.array_fields)
    gains = [f.name for f in dataclasses.fields(law) if f.name not in law.array_fields]
    shapes = {np.shape(getattr(law, f))[-1:] for f in fields}
    if len(shapes) != 1 or shapes == {()}:
        raise InputError(f"{name}: {', '.join(fields)} must be arrays of one length S >= 1")
    for field in fields:
        check_finite(f"{name}.{field}", getattr(law, field))
    for gain in gains:
        check_positive(f"{name}.{gain}", getattr(law, gain))
    return law


@register_tail_law
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PhaseLockedTail:
    """Tail motor tracking an absolute tail angle phase-locked to the stride's oscillator (PD).

    ``beta(t) = offset_k + amplitude_k sin(omega_k t + phase_k)`` is the reference for the tail's
    *absolute* angle ``phi3`` (rad from the downward vertical, counter-clockwise; 0: hanging
    straight down), ``t`` the oscillator's clock (reset at every grasp) and ``omega_k`` the
    oscillator's frequency in stride ``k``, so the tail swings at the arm's rhythm with a
    tunable lead ``phase_k``; the torque is ``kp wrap(beta - phi3) + kd (beta' - phi3')``
    (``wrap`` to (-pi, pi]: the tail never winds a turn to catch up). Stride ``k`` uses entry
    ``min(k, S - 1)`` of the ``(S,)`` arrays ``amplitude`` (rad), ``phase`` (rad), ``offset``
    (rad); ``kp`` (N m/rad), ``kd`` (N m s/rad) are scalars.

    Why this law: a tail is a reaction mass at the elbow. Swinging it against the arm at the
    oscillator's frequency shifts the centre of mass along the swing and returns reaction torque
    to the arm when it helps, which is how it can pump energy; an absolute reference (not one
    relative to the link carrying the motor) keeps the tail hanging below the member whichever
    link holds, and the phase and amplitude per stride are what the tuner chooses.
    """

    kind: ClassVar[str] = "phase-locked"
    array_fields: ClassVar[dict] = {"amplitude": 1, "phase": 1, "offset": 1}  # per stride
    amplitude: jax.Array
    phase: jax.Array
    offset: jax.Array
    kp: jax.Array | float = 20.0
    kd: jax.Array | float = 2.0

    def torque(self, obs: TailObservation, stride, setting: Stride, clock):
        """Tail torque (N m) at ``clock`` s into stride ``stride`` (int) with oscillator ``setting``."""
        amplitude, phase, offset = _stride_entries(self, stride, ("amplitude", "phase", "offset"))
        (sin_p,), (cos_p,) = sincos(setting.omega * clock + phase)
        beta = offset + amplitude * sin_p
        dbeta = amplitude * setting.omega * cos_p
        return self.kp * wrap_angle(beta - obs.angle) + self.kd * (dbeta - obs.rate)

    def validate(self, name: str):
        return _validate_schedule(self, name)


@register_tail_law
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class EnergyPumpingTail:
    """Tail motor pumping the swing's energy towards a per-stride target (energy feedback).

    ``tau = pump_k tanh((target_k - E) / band) theta' + kp wrap(offset_k - phi3) - kd phi3'``:
    ``E`` the robot's mechanical energy (J, potential zero at the handhold), ``theta'`` the
    swing's phase rate ``theta1' + theta2'/2`` (rad/s), ``phi3, phi3'`` the tail's absolute angle
    and rate (see :class:`TailObservation`). Stride ``k`` uses entry ``min(k, S - 1)`` of the
    ``(S,)`` arrays ``pump`` (N m s/rad, signed), ``target`` (J) and ``offset`` (rad);
    ``band`` (J), ``kp`` (N m/rad), ``kd`` (N m s/rad) are positive scalars.

    Why this law: the tail's motor pushes link 0 back with the opposite torque, so a torque in
    phase with the swing's rate (``pump`` of the right sign) adds to the arm's swing what it takes
    from the tail, the Åström–Furuta energy-pumping law with the tail as the reaction mass; the
    energy error makes it stop pumping once the swing has the energy its stride needs (a target
    per stride: each starts from another state) and brake when it has too much, and
    the PD term keeps the tail near ``offset`` instead of winding up. Unlike
    :class:`PhaseLockedTail` it follows the swing's state, not the clock: it is the energy
    feedback a phase-locked reference lacks.
    """

    kind: ClassVar[str] = "energy-pumping"
    array_fields: ClassVar[dict] = {"pump": 1, "target": 1, "offset": 1}  # per stride
    pump: jax.Array
    target: jax.Array
    offset: jax.Array
    band: jax.Array | float = 1.0
    kp: jax.Array | float = 20.0
    kd: jax.Array | float = 2.0

    def torque(self, obs: TailObservation, stride, setting: Stride, clock):
        """Tail torque (N m) for the observation ``obs`` in stride ``stride`` (int)."""
        pump, target, offset = _stride_entries(self, stride, ("pump", "target", "offset"))
        shortfall = jnp.tanh((target - obs.energy) / self.band)
        return pump * shortfall * obs.theta_rate + self.kp * wrap_angle(offset - obs.angle) - self.kd * obs.rate

    def validate(self, name: str):
        return _validate_schedule(self, name)


def _schedules(*values):
    """Scalars or per-stride sequences as float arrays broadcast to one length S."""
    arrays = [jnp.atleast_1d(jnp.asarray(x, dtype=float)) for x in values]
    length = max(x.shape[-1] for x in arrays)
    return [jnp.broadcast_to(x, x.shape[:-1] + (length,)) for x in arrays]


def tail_law(amplitude, phase=0.0, offset=0.0, kp=20.0, kd=2.0) -> PhaseLockedTail:
    """A :class:`PhaseLockedTail` from scalars or per-stride sequences (broadcast to one length)."""
    return PhaseLockedTail(*_schedules(amplitude, phase, offset), kp, kd)


def energy_tail_law(pump, target, offset=0.0, band=1.0, kp=20.0, kd=2.0) -> EnergyPumpingTail:
    """An :class:`EnergyPumpingTail` from scalars or per-stride sequences (broadcast to one length)."""
    return EnergyPumpingTail(*_schedules(pump, target, offset), band, kp, kd)


def validate_tail_law(law, name: str = "tail_controller"):
    kind_of(TAIL_LAWS, law, name)
    if not all(is_concrete(x) for x in jax.tree_util.tree_leaves(law)):
        return law
    return law.validate(name)


def limit_torque(tau, u_max, smooth: bool = False):
    """Motor limit ``|tau| <= u_max`` (N m): hard clip, or ``u_max tanh(tau/u_max)`` if smooth.

    The hard clip has zero gradient while saturated; the smooth form keeps a gradient for
    optimisation. ``u_max = inf`` means no limit.
    """
    if smooth:
        finite = jnp.isfinite(u_max)
        safe = jnp.where(finite, u_max, 1.0)
        return jnp.where(finite, safe * jnp.tanh(tau / safe), tau)
    return jnp.clip(tau, -u_max, u_max)


def validate_controller(ctrl, name: str = "controller", body=None):
    """Check ``ctrl``'s values (concrete ones only; under ``jit`` nothing is checked), and with
    ``body`` (a :mod:`jaxbrach._body` class) that it fits the robot's motors and coordinates."""
    kind_of(CONTROLLER_TYPES, ctrl, name)
    if not all(is_concrete(x) for x in jax.tree_util.tree_leaves(ctrl)):
        return ctrl
    if hasattr(ctrl, "validate"):
        return ctrl.validate(name, body)
    for field in dataclasses.fields(ctrl):
        check_positive(f"{name}.{field.name}", getattr(ctrl, field.name))
    return ctrl


def knot_torque(knots, frac):
    """The piecewise linear torque, shape ``(motors,)`` (N m), at ``frac`` (0...1) of a stride
    through ``knots`` (N m, shape ``(K, motors)``, evenly spaced from 0 to 1)."""
    grid = jnp.linspace(0.0, 1.0, knots.shape[0], dtype=knots.dtype)
    return jax.vmap(lambda col: jnp.interp(frac, grid, col), in_axes=1)(knots)


def _row_at(rows, frac):
    """``rows`` (R, ...) sampled evenly over 0...1, linearly interpolated at ``frac`` (clipped)."""
    position = jnp.clip(frac, 0.0, 1.0) * (rows.shape[0] - 1)
    i = jnp.clip(jnp.floor(position).astype(jnp.int32), 0, rows.shape[0] - 2)
    w = position - i
    return (1.0 - w) * rows[i] + w * rows[i + 1]


@register_controller
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PlanTracking:
    """A planned climb replayed with time-varying state feedback (TVLQR): every motor's torque
    ``tau = u_k(t) - K_k(t) (x - x_k(t))`` in stride ``k``, ``t`` the stride's clock (s since
    its grasp, 0 at the start), ``x = (q, q')`` (angle errors wrapped to (-pi, pi]).

    Stride ``k`` uses entry ``min(k, S - 1)`` of: ``duration`` (s, shape (S,)), the planned
    stride's length in time; ``torque`` (N m, (S, K, motors)), feed-forward knots, piecewise
    linear and evenly spaced over ``[0, duration_k]``; ``reference`` (rad, rad/s, (S, R, 2n)),
    the planned states at ``R`` even samples of the same span; ``gain`` (N m/rad, N m s/rad,
    (S, R, motors, 2n)), the feedback gains at those samples (linearly interpolated between
    them). Past ``duration_k`` (a grasp later than planned) the last sample holds. ``n`` is
    the robot's coordinates (2, or 3 with a tail), ``motors`` its motors (1 or 2).

    Why this law: the climbs steeper than any oscillator law reaches are found as torque
    histories (``python -m tuning bound``), and a torque history alone diverges, since a swing
    from the member is unstable. Tracking the planned states with gains from the Riccati
    recursion of the plan's own linearisation (``python -m tuning track``) is how such plans
    are flown on hardware (AcroMonk, RicMonk: trajectory optimisation plus TVLQR). It reads
    the state, not the model terms; the oscillator is not used.
    """

    kind: ClassVar[str] = "plan"
    array_fields: ClassVar[dict] = {"duration": 1, "torque": 3, "reference": 3, "gain": 4}
    uses_model: ClassVar[bool] = False
    drives_all_motors: ClassVar[bool] = True
    duration: jax.Array
    torque: jax.Array
    reference: jax.Array
    gain: jax.Array

    def motor_torques(self, q, dq, stride, clock):
        """Every motor's torque (N m, shape (motors,)) at ``clock`` s into stride ``stride``."""
        k = jnp.minimum(stride, jnp.shape(self.duration)[-1] - 1)
        frac = jnp.clip(clock / self.duration[k], 0.0, 1.0)
        planned = _row_at(self.reference[k], frac)
        n = q.shape[-1]
        error = jnp.concatenate([wrap_angle(q - planned[:n]), dq - planned[n:]])
        return knot_torque(self.torque[k], frac) - _row_at(self.gain[k], frac) @ error

    def stride_start(self, setting: Stride, q, dq) -> Stride:
        return setting

    def validate(self, name: str, body=None):
        shapes = [np.shape(getattr(self, f)) for f in self.array_fields]
        dims = [len(s) for s in shapes]
        if dims != [1, 3, 3, 4] or len({s[0] for s in shapes}) != 1:
            raise InputError(f"{name}: duration (S,), torque (S, K, motors), reference (S, R, 2n) and gain "
                             f"(S, R, motors, 2n) must share S; got shapes {', '.join(map(str, shapes))}")
        (_,), (_, knots, motors), (_, samples, width), gain = shapes
        if knots < 2 or samples < 2 or gain[1:] != (samples, motors, width):
            raise InputError(f"{name}: expected K >= 2 torque knots, R >= 2 reference samples and gain of shape "
                             f"(S, {samples}, {motors}, {width}); got torque {shapes[1]}, gain {gain}")
        if body is not None and (motors, width) != (body.motors, 2 * body.coordinates):
            raise InputError(f"{name}: the plan has {motors} motor(s) and states of {width}; this robot has "
                             f"{body.motors} motor(s) and states of {2 * body.coordinates}")
        for field in self.array_fields:
            check_finite(f"{name}.{field}", getattr(self, field))
        check_positive(f"{name}.duration", self.duration)
        return self
