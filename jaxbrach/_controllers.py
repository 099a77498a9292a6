"""Elbow controllers that synchronise ``theta = theta1 + theta2/2`` with the oscillator.

All controllers read the shared :class:`~jaxbrach._dynamics.ModelTerms` of the current state, so
the model is evaluated once per RK4 stage for both the plant and the controller (unless the
controller is given a model of its own, as in model-error studies). Gains are pytree leaves, so
they batch under ``vmap`` and differentiate.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from ._dynamics import ModelTerms
from ._errors import InputError, check_positive, is_concrete
from ._oscillator import Stride


def sync_error(q, dq, alpha, dalpha, lam1):
    """``theta - alpha``, ``theta' - alpha'`` and the auxiliary ``x`` of seed eq. (4)."""
    e = q[0] + 0.5 * q[1] - alpha
    de = dq[0] + 0.5 * dq[1] - dalpha
    return e, de, de + lam1 * e


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FeedbackLinearization:
    """Seed eq. (6): ``x' = -lam2 x``. Gains in 1/s."""

    lam1: jax.Array | float = 5.0
    lam2: jax.Array | float = 5.0

    def torque(self, terms: ModelTerms, q, dq, alpha, dalpha, ddalpha):
        _, de, x = sync_error(q, dq, alpha, dalpha, self.lam1)
        g = terms.inv12 + 0.5 * terms.inv22  # mbar12 + mbar22/2 > 0 (validated)
        drift = (terms.inv11 + 0.5 * terms.inv12) * terms.n1
        return terms.n2 + (drift + ddalpha - self.lam1 * de - self.lam2 * x) / g

    def stride_start(self, setting: Stride, q, dq) -> Stride:
        return setting

    uses_model = True


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SlidingMode:
    """Seed eq. (13)-(14): ``tau = -(k0 + c2 |dq|^2) sat(x / eps)``, model-free.

    ``k0 = eps0 + c1`` (N m), ``c2`` (N m s^2), ``eps`` boundary layer (rad/s), ``lam1`` (1/s).
    """

    lam1: jax.Array | float = 5.0
    k0: jax.Array | float = 7.0
    c2: jax.Array | float = 0.1
    eps: jax.Array | float = 0.01

    def torque(self, terms: ModelTerms, q, dq, alpha, dalpha, ddalpha):
        _, _, x = sync_error(q, dq, alpha, dalpha, self.lam1)
        gain = self.k0 + self.c2 * (dq[0] ** 2 + dq[1] ** 2)
        return -gain * jnp.clip(x / self.eps, -1.0, 1.0)

    def stride_start(self, setting: Stride, q, dq) -> Stride:
        return setting

    uses_model = False


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class TargetDynamics(FeedbackLinearization):
    """Baseline of the seed's ref. [15]: feedback linearization onto ``theta'' = -omega^2 theta``.

    The oscillator is started from the robot's own ``theta, theta'`` at the start of every swing,
    so the target motion is reverse-time symmetric: from rest it never leaves rest, and a gripper
    starting below the member swings to the mirror point, below the member on the other side.
    """

    def stride_start(self, setting: Stride, q, dq) -> Stride:
        return Stride(q[0] + 0.5 * q[1], dq[0] + 0.5 * dq[1], setting.omega)


Controller = FeedbackLinearization | SlidingMode | TargetDynamics
# the short names of the controller types, as parameter files and Monte-Carlo studies spell them
CONTROLLER_TYPES = {"fl": FeedbackLinearization, "smc": SlidingMode, "td": TargetDynamics}


def controller_kind(ctrl) -> str:
    """``"fl"``, ``"smc"`` or ``"td"``: the short name of ``ctrl``'s type (exact type, not subclass)."""
    for kind, cls in CONTROLLER_TYPES.items():
        if type(ctrl) is cls:
            return kind
    raise InputError(f"controller {type(ctrl).__name__} is not one of: {', '.join(c.__name__ for c in CONTROLLER_TYPES.values())}")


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


def validate_controller(ctrl, name: str = "controller"):
    if not all(is_concrete(x) for x in jax.tree_util.tree_leaves(ctrl)):
        return ctrl
    for field in dataclasses.fields(ctrl):
        check_positive(f"{name}.{field.name}", getattr(ctrl, field.name))
    return ctrl
