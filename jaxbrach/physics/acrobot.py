"""RealAIGym's acrobot (DFKI ``double_pendulum``): a fixed-base double pendulum, passive shoulder,
actuated elbow, in that project's parameters and equations, and the world it swings in.

The plant is theirs term by term (``double_pendulum.model.plant.DoublePendulumPlant``):
inertias ``I1, I2`` about the *joints* (not the centres of mass), a motor rotor of inertia ``Ir``
behind a gear of ratio ``gr`` at each joint (``M += Ir [[gr^2 + 1, -gr], [-gr, gr^2]]``),
viscous damping ``b`` and Coulomb friction ``cf atan(100 v)`` of either sign (their model sweeps
both through zero), ``q1`` from the downward vertical, ``q2`` relative. In jaxbrach's form
``M qdd + N = (0, tau)`` it is one more body (:class:`AcrobotBody`, picked by
:func:`~jaxbrach.physics.body.body_of` for an :class:`Acrobot`), so rollouts, disturbances and
studies run it unchanged. :class:`FreeWorld` has no member: nothing to grasp or strike.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from ..core.errors import InputError, check_finite, check_nonnegative, check_positive, is_concrete
from . import dynamics as dyn
from .world import register_world

COULOMB_SHARPNESS = 100.0  # s/rad: their Coulomb friction is cf * atan(100 v)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Acrobot:
    """A double pendulum in ``double_pendulum``'s parameters (SI units; index 1 the shoulder link).

    ``I1, I2`` are about the joints (``I_com + m r^2``); ``r1, r2`` the COM distances from each
    link's joint; ``b`` N m s/rad, ``cf`` N m (either sign); ``Ir`` kg m^2 and ``gr`` the
    rotor and gear of their motor model.
    """

    m1: jax.Array | float
    m2: jax.Array | float
    l1: jax.Array | float
    l2: jax.Array | float
    r1: jax.Array | float
    r2: jax.Array | float
    I1: jax.Array | float
    I2: jax.Array | float
    b1: jax.Array | float = 0.0
    b2: jax.Array | float = 0.0
    cf1: jax.Array | float = 0.0
    cf2: jax.Array | float = 0.0
    Ir: jax.Array | float = 0.0
    gr: jax.Array | float = 6.0
    g: jax.Array | float = 9.81
    tail: ClassVar[None] = None  # no tail: the two-coordinate paths of the rollout apply


def acrobot_terms(a: Acrobot, q, dq) -> dyn.ModelTerms:
    """``M``, ``M^-1`` and ``N`` of ``M qdd + N = (0, tau)`` (their mass, Coriolis, gravity and
    friction terms, ``N = C dq - G + F``)."""
    (sin1, sin2), (cos1, cos2) = (jnp.sin(q[0]), jnp.sin(q[1])), (jnp.cos(q[0]), jnp.cos(q[1]))
    sin12 = sin1 * cos2 + cos1 * sin2
    cos12 = cos1 * cos2 - sin1 * sin2
    coupling = a.m2 * a.l1 * a.r2
    m22 = a.I2 + a.gr**2 * a.Ir
    m12 = a.I2 + coupling * cos2 - a.gr * a.Ir
    m11 = a.I1 + a.I2 + a.m2 * a.l1**2 + 2.0 * coupling * cos2 + (a.gr**2 + 1.0) * a.Ir
    h = coupling * sin2
    grav2 = a.m2 * a.g * a.r2 * sin12
    grav1 = (a.m1 * a.r1 + a.m2 * a.l1) * a.g * sin1 + grav2
    fric1 = a.b1 * dq[0] + a.cf1 * jnp.arctan(COULOMB_SHARPNESS * dq[0])
    fric2 = a.b2 * dq[1] + a.cf2 * jnp.arctan(COULOMB_SHARPNESS * dq[1])
    return dyn.assemble_terms((m11, m12, m22), h, (grav1, grav2), (fric1, fric2), dq, (sin1, cos1, sin12, cos12))


def _points(a: Acrobot, q) -> dyn.Points:
    u1, u12 = dyn.direction(q[0]), dyn.direction(q[0] + q[1])
    elbow = a.l1 * u1
    return dyn.Points(elbow=elbow, gripper=elbow + a.l2 * u12, com1=a.r1 * u1, com2=elbow + a.r2 * u12)


class AcrobotBody:
    """The acrobot as a body: ``q = (q1, q2)``, one motor (the elbow), a fixed base (no grasp:
    ``impact`` and ``swap`` are the identity and never change a rollout in a :class:`FreeWorld`)."""

    coordinates = 2
    motors = 1
    terms = staticmethod(acrobot_terms)
    acceleration = staticmethod(dyn.acceleration)
    points = staticmethod(_points)

    @staticmethod
    def chain(robot: Acrobot, support):
        return robot

    @staticmethod
    def strikers(p):
        return ()

    @staticmethod
    def impact(c_old, c_new, q, dq):
        return q, dq

    @staticmethod
    def swap(q, dq):
        return q, dq

    @staticmethod
    def energy(a: Acrobot, q, dq):
        t = acrobot_terms(a, q, dq)
        kinetic = 0.5 * (t.m11 * dq[0] ** 2 + 2.0 * t.m12 * dq[0] * dq[1] + t.m22 * dq[1] ** 2)
        return kinetic - a.g * ((a.m1 * a.r1 + a.m2 * a.l1) * t.cos1 + a.m2 * a.r2 * t.cos12)

    @staticmethod
    def mass_matrix(a: Acrobot, q):
        t = acrobot_terms(a, q, jnp.zeros(2, jnp.result_type(q)))
        return jnp.array([[t.m11, t.m12], [t.m12, t.m22]])


def validate_acrobot(a: Acrobot, name: str = "robot") -> Acrobot:
    """Positive masses and lengths, non-negative rotor, finite friction and ``M(q)`` positive
    definite for every ``q2`` (its determinant is concave in ``cos q2``: the ends decide)."""
    if not all(is_concrete(x) for x in jax.tree_util.tree_leaves(a)):
        return a
    for field in ("m1", "m2", "l1", "l2", "g"):
        check_positive(f"{name}.{field}", getattr(a, field))
    for field in ("r1", "r2", "I1", "I2", "b1", "b2", "cf1", "cf2", "gr"):
        check_finite(f"{name}.{field}", getattr(a, field))
    check_nonnegative(f"{name}.Ir", a.Ir)
    for cos2 in (-1.0, 1.0):
        t = acrobot_terms(a, jnp.array([0.0, np.arccos(cos2)]), jnp.zeros(2))
        if np.any(~(np.asarray(t.m22) > 0)) or np.any(~(np.asarray(t.m11 * t.m22 - t.m12**2) > 0)):
            raise InputError(f"{name}: the mass matrix is not positive definite (I1={a.I1}, I2={a.I2}, Ir={a.Ir})")
    return a


@register_world
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FreeWorld:
    """No member: nothing to grasp or strike, the base fixed at the origin (the acrobot's world)."""

    kind: ClassVar[str] = "free"

    def guard(self, gripper, handhold, stride):
        return -jnp.ones_like(gripper[0]), jnp.zeros((), bool)

    def margin(self, gripper, handhold, stride):
        return jnp.full_like(gripper[0], -jnp.inf)

    def strike(self, elbow, gripper, handhold):
        return jnp.zeros((), bool), jnp.zeros((), bool)

    def first_handhold(self):
        return jnp.zeros(2)

    def validate(self, name: str):
        return self

    def sketch(self) -> dict:
        return {"points": np.zeros((1, 2))}
