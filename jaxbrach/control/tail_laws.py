"""Tail laws: the tail motor's torque beside the elbow controller, per stride.

A law reads a :class:`~jaxbrach.TailObservation` (computed by the body from the terms the elbow
controller uses) and the stride's oscillator setting; its per-stride fields are schedules (entry
``min(k, S - 1)`` in stride ``k``), its gains scalars. New laws register with
:func:`register_tail_law`.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from ..core.errors import InputError, check_finite, check_positive, is_concrete
from ..core.numerics import sincos, wrap_angle
from ..core.registry import kind_of, register
from ..physics.body import TailObservation
from .oscillator import Stride

# the tail laws by short name, as parameter files spell them
TAIL_LAWS: dict[str, type] = {}


def register_tail_law(cls: type) -> type:
    """Make the tail-law class ``cls`` known under ``cls.kind``: a dataclass with
    ``torque(obs, stride, setting, clock)`` (``obs`` a :class:`TailObservation`) and
    ``validate(name)``; returns ``cls``."""
    return register(TAIL_LAWS, cls, "tail law", ("torque", "validate"))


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
