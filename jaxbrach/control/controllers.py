"""Elbow controllers that synchronise ``theta = theta1 + theta2/2`` with the oscillator.

All controllers read the shared model terms of the current state (the body's ``terms``, see
:mod:`jaxbrach.physics.body`), so the model is evaluated once per RK4 stage for both the plant and
the controller (unless the controller is given a model of its own, as in model-error studies).
Gains are pytree leaves, so they batch under ``vmap`` and differentiate. A robot with a tail adds
a tail law (:mod:`jaxbrach.control.tail_laws`) beside the elbow controller; a planned climb is
flown by :class:`~jaxbrach.PlanTracking` (:mod:`jaxbrach.control.plan`).
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar, Protocol

import jax
import jax.numpy as jnp

from ..core.errors import check_positive, is_concrete
from ..core.registry import kind_of, register
from ..physics.dynamics import ModelTerms
from .oscillator import Stride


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
    ``body`` (a :mod:`jaxbrach.physics.body` class) that it fits the robot's motors and coordinates."""
    kind_of(CONTROLLER_TYPES, ctrl, name)
    if not all(is_concrete(x) for x in jax.tree_util.tree_leaves(ctrl)):
        return ctrl
    if hasattr(ctrl, "validate"):
        return ctrl.validate(name, body)
    for field in dataclasses.fields(ctrl):
        check_positive(f"{name}.{field.name}", getattr(ctrl, field.name))
    return ctrl
