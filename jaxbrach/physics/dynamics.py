"""Equations of motion of the two-link brachiator hanging from one handhold.

Coordinates (docs/design.md): ``q = (theta1, theta2)``, theta1 the holding link's angle from the
downward vertical at the handhold, theta2 the relative elbow angle, counter-clockwise positive,
x forward, y up. A direction at angle ``phi`` from the downward vertical is
``u(phi) = (sin phi, -cos phi)``.

Everything is closed-form scalar algebra on the two angles (no ``jnp.linalg``), so it vectorises
under ``vmap`` and runs in the integrator's hot loop. :func:`model_terms` evaluates the model once
per state; the controllers and :func:`acceleration` share that evaluation.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..core.numerics import materialise, sincos, wrap_angle
from .robot import Chain


class ModelTerms(NamedTuple):
    """``M(q)``, its inverse and ``N(q, dq)`` of ``M qdd + N = (0, tau)`` (seed eq. 1).

    ``N`` holds Coriolis/centrifugal, gravity and joint friction. The trigonometric values are
    kept so kinematics at the same state need no further ``sin``/``cos``.
    """

    m11: jax.Array
    m12: jax.Array
    m22: jax.Array
    inv11: jax.Array
    inv12: jax.Array
    inv22: jax.Array
    n1: jax.Array
    n2: jax.Array
    sin1: jax.Array
    cos1: jax.Array
    sin12: jax.Array
    cos12: jax.Array

    @property
    def bias(self):
        """``N``, shape (2,)."""
        return jnp.stack([self.n1, self.n2])

    def theta_channel(self, tau_tail=None):
        """``(gain, drift, offset)`` with ``theta'' = gain (tau - offset) - drift`` (N m, 1/(kg m^2)):
        how the elbow torque ``tau`` drives ``theta = theta1 + theta2/2`` (seed eq. 8); the
        feedback linearization inverts it. ``gain = mbar12 + mbar22/2`` (> 0, validated);
        ``tau_tail`` is for bodies with a tail and must be ``None`` here."""
        return self.inv12 + 0.5 * self.inv22, (self.inv11 + 0.5 * self.inv12) * self.n1, self.n2


def smooth_coulomb(coefficient, velocity, scale):
    """Coulomb friction ``c * sign(v)`` smoothed to ``c * tanh(v / scale)`` (N m)."""
    return coefficient * jnp.tanh(velocity / scale)


def model_terms(c: Chain, q, dq) -> ModelTerms:
    """Mass matrix, its inverse and the bias ``N`` at one state. ``q, dq``: shape (2,)."""
    dth1, dth2 = dq[0], dq[1]
    (sin1, sin2), (cos1, cos2) = sincos(q[0], q[1])
    sin12 = sin1 * cos2 + cos1 * sin2
    cos12 = cos1 * cos2 - sin1 * sin2

    coupling = c.m2 * c.l1 * c.lc2  # m2 l1 lc2
    m22 = c.i2 + c.m2 * c.lc2**2
    m12 = m22 + coupling * cos2
    m11 = c.i1 + c.m1 * c.lc1**2 + c.m2 * c.l1**2 + m22 + 2.0 * coupling * cos2
    if c.rotor_inertia is not None:  # the rotor's kinetic energy, Ir (dth1 + a dth2)^2 / 2
        m11, m12, m22 = (
            m11 + c.rotor_inertia,
            m12 + c.rotor_rate * c.rotor_inertia,
            m22 + c.rotor_rate**2 * c.rotor_inertia,
        )
    h = coupling * sin2
    grav2 = c.m2 * c.gravity * c.lc2 * sin12
    grav1 = (c.m1 * c.lc1 + c.m2 * c.l1) * c.gravity * sin1 + grav2
    fric1 = c.b1 * dth1 + smooth_coulomb(c.c1, dth1, c.v_scale)
    fric2 = c.b2 * dth2 + smooth_coulomb(c.c2, dth2, c.v_scale)
    return assemble_terms((m11, m12, m22), h, (grav1, grav2), (fric1, fric2), dq, (sin1, cos1, sin12, cos12))


def assemble_terms(mass, h, gravity, friction, dq, trig) -> ModelTerms:
    """:class:`ModelTerms` of a double pendulum from its mass matrix ``(m11, m12, m22)``, its
    Coriolis coefficient ``h`` (``m2 l1 lc2 sin theta2``), the ``gravity`` and ``friction`` torque
    of each joint and the trigonometry ``(sin1, cos1, sin12, cos12)``: the inverse and ``N``
    (summed in that order, so results stay bit for bit those of earlier versions)."""
    m11, m12, m22 = mass
    inv_det = 1.0 / (m11 * m22 - m12 * m12)
    sin1, cos1, sin12, cos12 = trig
    return ModelTerms(
        m11=m11,
        m12=m12,
        m22=m22,
        inv11=m22 * inv_det,
        inv12=-m12 * inv_det,
        inv22=m11 * inv_det,
        n1=-h * (2.0 * dq[0] * dq[1] + dq[1] * dq[1]) + gravity[0] + friction[0],
        n2=h * dq[0] * dq[0] + gravity[1] + friction[1],
        sin1=sin1,
        cos1=cos1,
        sin12=sin12,
        cos12=cos12,
    )


def acceleration(terms: ModelTerms, tau):
    """``qdd = M^-1 ((0, tau) - N)``, shape (2,)."""
    r1 = -terms.n1
    r2 = tau - terms.n2
    # stored once: the RK4 stages, the step's end state and the dense output at the event all
    # read it, and then compile to the same arithmetic whatever else the program computes
    return jnp.stack(materialise(terms.inv11 * r1 + terms.inv12 * r2, terms.inv12 * r1 + terms.inv22 * r2))


def direction(angle):
    """Unit vector at ``angle`` from the downward vertical, shape (..., 2)."""
    return jnp.stack([jnp.sin(angle), -jnp.cos(angle)], axis=-1)


class Points(NamedTuple):
    """Positions (m) relative to the handhold, each shape (2,)."""

    elbow: jax.Array
    gripper: jax.Array
    com1: jax.Array
    com2: jax.Array


def points_from_trig(c: Chain, sin1, cos1, sin12, cos12) -> Points:
    u1 = jnp.stack([sin1, -cos1])
    u12 = jnp.stack([sin12, -cos12])
    elbow = c.l1 * u1
    return Points(elbow=elbow, gripper=elbow + c.l2 * u12, com1=c.lc1 * u1, com2=elbow + c.lc2 * u12)


def points(c: Chain, q) -> Points:
    """Elbow, free gripper and both centres of mass relative to the handhold."""
    (sin1, sin12), (cos1, cos12) = sincos(q[0], q[0] + q[1])
    return points_from_trig(c, sin1, cos1, sin12, cos12)


def gripper_velocity(c: Chain, q, dq):
    """Velocity (m/s, shape (2,)) of the free gripper."""
    (sin1, sin12), (cos1, cos12) = sincos(q[0], q[0] + q[1])
    v1 = c.l1 * dq[0] * jnp.stack([cos1, sin1])
    return v1 + c.l2 * (dq[0] + dq[1]) * jnp.stack([cos12, sin12])


def reach(c: Chain, q, target):
    """The configuration (rad) whose free gripper is at ``target`` (m from the handhold), on the
    elbow branch of ``q`` (the sign of its ``theta2``); a target out of reach (or at the handhold)
    gives the arm stretched (or folded) towards it. The closed-form two-link inverse kinematics:
    the gripper's polar angle is ``theta1 + atan2(l2 sin theta2, l1 + l2 cos theta2)``."""
    distance2 = target[0] * target[0] + target[1] * target[1]
    cos2 = jnp.clip((distance2 - c.l1**2 - c.l2**2) / (2.0 * c.l1 * c.l2), -1.0, 1.0)
    theta2 = jnp.where(q[1] < 0, -1.0, 1.0) * jnp.arccos(cos2)
    polar = jnp.arctan2(target[0], -target[1])  # from the downward vertical, as direction()
    theta1 = polar - jnp.arctan2(c.l2 * jnp.sin(theta2), c.l1 + c.l2 * jnp.cos(theta2))
    return jnp.stack([wrap_angle(theta1), theta2]).astype(q.dtype)


def swap_coordinates(q, dq):
    """Relabel the state for the other gripper holding (docs/design.md); an involution up to 2 pi."""
    q_new = jnp.stack([wrap_angle(q[0] + q[1] - jnp.pi), -q[1]])
    dq_new = jnp.stack([dq[0] + dq[1], -dq[1]])
    return q_new, dq_new


def plastic_impact(c_old: Chain, c_new: Chain, q, dq):
    """Grasp at the free gripper, old handhold released at the same instant.

    Floating-base plastic impact ``M_e (v+ - v-) = J_g^T Lambda``, ``J_g v+ = 0``. Taking the
    floating base at the *new* handhold, ``J_g`` selects the base translation, so the momenta
    conjugate to the two joint angles are conserved: ``M'(q') dq'+ = M'(q') dq'- + B'(q') v_g``,
    where ``dq'-`` is the relabelled pre-impact rate, ``v_g`` the gripper's pre-impact velocity
    and ``B' = d(sum m_i c_i)/dq'`` couples base translation into those momenta. Conserves the
    angular momentum about the new handhold.

    Args:
        c_old: chain before the grasp (old handhold holding). c_new: chain after the swap.
        q, dq: pre-impact state in the old labelling.

    Returns:
        ``(q', dq'+)`` in the new labelling.
    """
    v_g = gripper_velocity(c_old, q, dq)
    q_new, dq_minus = swap_coordinates(q, dq)
    t = model_terms(c_new, q_new, jnp.zeros_like(dq))
    # columns of B'^T: d(sum m_i c_i)/dtheta_j, with d u(phi)/dphi = (cos phi, sin phi)
    lever1 = c_new.m1 * c_new.lc1 + c_new.m2 * c_new.l1
    lever2 = c_new.m2 * c_new.lc2
    d_theta2 = lever2 * jnp.stack([t.cos12, t.sin12])
    d_theta1 = lever1 * jnp.stack([t.cos1, t.sin1]) + d_theta2
    p1 = d_theta1[0] * v_g[0] + d_theta1[1] * v_g[1]  # written out: fuses under vmap
    p2 = d_theta2[0] * v_g[0] + d_theta2[1] * v_g[1]
    dq_plus = dq_minus + jnp.stack([t.inv11 * p1 + t.inv12 * p2, t.inv12 * p1 + t.inv22 * p2])
    return q_new, dq_plus
