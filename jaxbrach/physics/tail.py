"""Equations of motion of the brachiator with a tail: a third rigid body pivoting at the elbow.

Coordinates (docs/design.md, "Tail"): ``q = (theta1, theta2, theta3)``; ``theta1, theta2`` as for
two links, ``theta3`` the tail motor's angle: the tail's absolute angle minus that of physical
link 0 taken from its gripper towards the elbow (the motor sits on link 0), so the role swap
leaves it unchanged. Torques ``tau = (elbow, tail)``; the wrists are passive.

Derivation. In absolute angles ``phi = S q + (0, 0, sigma pi)`` (``phi1`` the holding link,
``phi2`` the swinging link, ``phi3`` the tail; ``S = [[1, 0, 0], [1, 1, 0], [1, sigma, 1]]``,
``sigma = 1`` when physical link 0 swings) the kinetic energy of the tree is
``T = 1/2 phi'^T A(phi) phi'`` with ``A = [[a1, b12 c12, b13 c13], [b12 c12, a2, 0], [b13 c13, 0, a3]]``,
``cij = cos(phi_i - phi_j)``, ``a1 = I1 + m1 lc1^2 + (m2 + mt) l1^2``, ``a2 = I2 + m2 lc2^2``,
``a3 = It + mt lct^2``, ``b12 = m2 l1 lc2``, ``b13 = mt l1 lct``. Its Euler-Lagrange terms are
``h = (b12 s12 phi2'^2 + b13 s13 phi3'^2, -b12 s12 phi1'^2, -b13 s13 phi1'^2)`` (``sij = sin(phi_i -
phi_j)``) and gravity ``G = g (k1 sin phi1, m2 lc2 sin phi2, mt lct sin phi3)``,
``k1 = m1 lc1 + (m2 + mt) l1``. In ``q``: ``M = S^T A S``, ``N = S^T (h + G) + friction``, and
``M qdd + N = (0, tau_elbow, tau_tail)``. The 3 x 3 system is solved by its adjugate (closed form,
no ``jnp.linalg``), so it vectorises as the two-link model does. The tests check all of it
against a Lagrangian built from the bodies' positions with ``jax.hessian``/``jax.grad``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..core.numerics import sincos
from . import dynamics as dyn
from .robot import Robot, chain


class TailChain(NamedTuple):
    """The tailed robot ordered from the handhold: the two-link chain plus the tail.

    ``sigma`` is 1 where physical link 0 (which carries the tail motor) swings, else 0;
    ``lct`` (m) the tail's centre of mass from its pivot at the elbow, ``lt`` its length.
    """

    m1: jax.Array
    m2: jax.Array
    mt: jax.Array
    i1: jax.Array
    i2: jax.Array
    it: jax.Array
    l1: jax.Array
    l2: jax.Array
    lt: jax.Array
    lc1: jax.Array
    lc2: jax.Array
    lct: jax.Array
    sigma: jax.Array
    b1: jax.Array
    c1: jax.Array
    b2: jax.Array
    c2: jax.Array
    b3: jax.Array
    c3: jax.Array
    v_scale: jax.Array
    gravity: jax.Array


def tail_chain(robot: Robot, support) -> TailChain:
    """The chain with physical link ``support`` (0 or 1, may be traced) holding; needs ``robot.tail``."""
    c = chain(robot, support)
    tail = robot.tail
    return TailChain(
        m1=c.m1,
        m2=c.m2,
        mt=jnp.asarray(tail.mass),
        i1=c.i1,
        i2=c.i2,
        it=jnp.asarray(tail.inertia),
        l1=c.l1,
        l2=c.l2,
        lt=jnp.asarray(tail.length),
        lc1=c.lc1,
        lc2=c.lc2,
        lct=jnp.asarray(tail.com),
        sigma=(jnp.asarray(support) == 1).astype(jnp.result_type(c.m1)),
        b1=c.b1,
        c1=c.c1,
        b2=c.b2,
        c2=c.c2,
        b3=jnp.asarray(robot.tail_viscous),
        c3=jnp.asarray(robot.tail_coulomb),
        v_scale=c.v_scale,
        gravity=c.gravity,
    )


def absolute_angles(c: TailChain, q):
    """``(phi1, phi2, phi3)`` (rad, from the downward vertical): holding link, swinging link, tail."""
    return q[0], q[0] + q[1], q[0] + c.sigma * (q[1] + jnp.pi) + q[2]


def absolute_rates(c: TailChain, dq):
    """``(phi1', phi2', phi3')`` (rad/s)."""
    return dq[0], dq[0] + dq[1], dq[0] + c.sigma * dq[1] + dq[2]


def _to_q(c: TailChain, v):
    """``S^T v`` for ``v`` in absolute-angle space."""
    return jnp.stack([v[0] + v[1] + v[2], v[1] + c.sigma * v[2], v[2]])


class TailTerms(NamedTuple):
    """``M(q)`` (symmetric, upper entries) and ``N(q, dq)`` of ``M qdd + N = (0, tau_e, tau_t)``."""

    m11: jax.Array
    m12: jax.Array
    m13: jax.Array
    m22: jax.Array
    m23: jax.Array
    m33: jax.Array
    n: jax.Array  # (3,)

    @property
    def bias(self):
        """``N``, shape (3,)."""
        return self.n

    def theta_channel(self, tau_tail=None):
        """``(gain, drift, offset)`` with ``theta'' = gain (tau_elbow - offset) - drift`` given the
        tail's torque ``tau_tail`` (N m; ``None``: 0), ``theta = theta1 + theta2/2``: with
        ``w = M^-1 (1, 1/2, 0)``, ``gain = w2``, ``offset = N2``, ``drift = w1 N1 + w3 (N3 - tau_tail)``.
        """
        w = solve(self, jnp.stack([jnp.ones_like(self.m11), 0.5 * jnp.ones_like(self.m11), jnp.zeros_like(self.m11)]))
        tail = self.n[2] if tau_tail is None else self.n[2] - tau_tail
        return w[1], w[0] * self.n[0] + w[2] * tail, self.n[1]


def tail_terms(c: TailChain, q, dq) -> TailTerms:
    """Mass matrix and bias at one state; ``q, dq`` shape (3,)."""
    phi = absolute_angles(c, q)
    w1, w2, w3 = absolute_rates(c, dq)
    (s12, s13, sin1, sin2, sin3), (c12, c13, _, _, _) = sincos(phi[0] - phi[1], phi[0] - phi[2], *phi)
    a1 = c.i1 + c.m1 * c.lc1**2 + (c.m2 + c.mt) * c.l1**2
    a2 = c.i2 + c.m2 * c.lc2**2
    a3 = c.it + c.mt * c.lct**2
    b12 = c.m2 * c.l1 * c.lc2 * c12
    b13 = c.mt * c.l1 * c.lct * c13
    # M = S^T A S written out: A's columns through S, then S^T
    s = c.sigma
    m33 = a3
    m23 = s * a3
    m22 = a2 + s * s * a3
    m13 = b13 + a3
    m12 = a2 + b12 + s * (b13 + a3)
    m11 = a1 + a2 + a3 + 2.0 * (b12 + b13)
    h = (
        c.m2 * c.l1 * c.lc2 * s12 * w2**2 + c.mt * c.l1 * c.lct * s13 * w3**2,
        -c.m2 * c.l1 * c.lc2 * s12 * w1**2,
        -c.mt * c.l1 * c.lct * s13 * w1**2,
    )
    g = (
        c.gravity * (c.m1 * c.lc1 + (c.m2 + c.mt) * c.l1) * sin1,
        c.gravity * c.m2 * c.lc2 * sin2,
        c.gravity * c.mt * c.lct * sin3,
    )
    friction = jnp.stack(
        [
            c.b1 * dq[0] + dyn.smooth_coulomb(c.c1, dq[0], c.v_scale),
            c.b2 * dq[1] + dyn.smooth_coulomb(c.c2, dq[1], c.v_scale),
            c.b3 * dq[2] + dyn.smooth_coulomb(c.c3, dq[2], c.v_scale),
        ]
    )
    n = _to_q(c, [h[k] + g[k] for k in range(3)]) + friction
    return TailTerms(m11, m12, m13, m22, m23, m33, n)


def solve(t: TailTerms, r):
    """``M^-1 r`` for ``r`` shape (3,), by the adjugate of the symmetric ``M``."""
    a11 = t.m22 * t.m33 - t.m23 * t.m23
    a12 = t.m13 * t.m23 - t.m12 * t.m33
    a13 = t.m12 * t.m23 - t.m13 * t.m22
    a22 = t.m11 * t.m33 - t.m13 * t.m13
    a23 = t.m12 * t.m13 - t.m11 * t.m23
    a33 = t.m11 * t.m22 - t.m12 * t.m12
    det = t.m11 * a11 + t.m12 * a12 + t.m13 * a13
    return (
        jnp.stack(
            [
                a11 * r[0] + a12 * r[1] + a13 * r[2],
                a12 * r[0] + a22 * r[1] + a23 * r[2],
                a13 * r[0] + a23 * r[1] + a33 * r[2],
            ]
        )
        / det
    )


def acceleration(t: TailTerms, tau):
    """``qdd = M^-1 ((0, tau_elbow, tau_tail) - N)``, shape (3,)."""
    return solve(t, jnp.stack([-t.n[0], tau[0] - t.n[1], tau[1] - t.n[2]]))


def mass_matrix(c: TailChain, q):
    t = tail_terms(c, q, jnp.zeros(3, jnp.result_type(q)))
    return jnp.array([[t.m11, t.m12, t.m13], [t.m12, t.m22, t.m23], [t.m13, t.m23, t.m33]])


class TailPoints(NamedTuple):
    """Positions (m) relative to the handhold, each shape (2,)."""

    elbow: jax.Array
    gripper: jax.Array
    tail_tip: jax.Array
    com1: jax.Array
    com2: jax.Array
    com_tail: jax.Array


def tail_points(c: TailChain, q) -> TailPoints:
    """Elbow, free gripper, tail tip and the three centres of mass relative to the handhold."""
    (s1, s2, s3), (k1, k2, k3) = sincos(*absolute_angles(c, q))
    u1, u2, u3 = jnp.stack([s1, -k1]), jnp.stack([s2, -k2]), jnp.stack([s3, -k3])
    elbow = c.l1 * u1
    return TailPoints(
        elbow=elbow,
        gripper=elbow + c.l2 * u2,
        tail_tip=elbow + c.lt * u3,
        com1=c.lc1 * u1,
        com2=elbow + c.lc2 * u2,
        com_tail=elbow + c.lct * u3,
    )


def energy(c: TailChain, q, dq):
    """Mechanical energy ``T + V`` (J), potential zero at the handhold height."""
    return energy_from_terms(c, tail_terms(c, q, jnp.zeros_like(dq)), q, dq)


def energy_from_terms(c: TailChain, t: TailTerms, q, dq):
    """:func:`energy` from the terms ``t`` already evaluated at ``q`` (``M`` does not depend on ``dq``)."""
    m_dq = jnp.stack(
        [
            t.m11 * dq[0] + t.m12 * dq[1] + t.m13 * dq[2],
            t.m12 * dq[0] + t.m22 * dq[1] + t.m23 * dq[2],
            t.m13 * dq[0] + t.m23 * dq[1] + t.m33 * dq[2],
        ]
    )
    p = tail_points(c, q)
    potential = c.gravity * (c.m1 * p.com1[1] + c.m2 * p.com2[1] + c.mt * p.com_tail[1])
    return 0.5 * jnp.dot(dq, m_dq) + potential


def swap_coordinates(q, dq):
    """Relabel a tailed state for the other gripper holding: ``theta1, theta2`` as for two links;
    ``theta3`` is measured from physical link 0, so it and its rate are unchanged."""
    q2, dq2 = dyn.swap_coordinates(q[:2], dq[:2])
    return jnp.concatenate([q2, q[2:]]), jnp.concatenate([dq2, dq[2:]])


def plastic_impact(c_old: TailChain, c_new: TailChain, q, dq):
    """Grasp at the free gripper, the old handhold released at the same instant (the two-link
    :func:`jaxbrach.plastic_impact` with the tail as a third body).

    With the floating base at the new handhold the momenta conjugate to the three joint angles
    are conserved: ``M'(q') dq'+ = M'(q') dq'- + S^T (d(sum m_i c_i)/dphi)^T v_g``, ``v_g`` the
    gripper's pre-impact velocity, ``dq'-`` the relabelled pre-impact rate. Conserves the
    angular momentum about the new handhold. Returns ``(q', dq'+)`` in the new labelling.
    """
    v_g = dyn.gripper_velocity(c_old, q[:2], dq[:2])  # the tail does not move the gripper
    q_new, dq_minus = swap_coordinates(q, dq)
    t = tail_terms(c_new, q_new, jnp.zeros_like(dq))
    (s1, s2, s3), (k1, k2, k3) = sincos(*absolute_angles(c_new, q_new))
    # d(sum m_i c_i)/dphi_k . v_g, with d u(phi)/dphi = (cos phi, sin phi)
    levers = (c_new.m1 * c_new.lc1 + (c_new.m2 + c_new.mt) * c_new.l1, c_new.m2 * c_new.lc2, c_new.mt * c_new.lct)
    push = [lever * (k * v_g[0] + s_ * v_g[1]) for lever, k, s_ in zip(levers, (k1, k2, k3), (s1, s2, s3))]
    return q_new, dq_minus + solve(t, _to_q(c_new, push))
