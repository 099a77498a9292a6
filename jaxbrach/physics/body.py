"""The bodies a rollout simulates, behind one interface: a new body is one class here.

A body says how many coordinates and motors the robot has and how its model is evaluated, all as
pure functions of a chain (the robot ordered from the handhold) and the state:

* ``chain(robot, support)``: the chain with physical link ``support`` holding;
* ``terms(c, q, dq)``: the model's terms at one state, evaluated once per RK4 stage and shared by
  the plant (``acceleration``) and the controllers (``terms.theta_channel``);
* ``acceleration(terms, tau)``: ``qdd`` for the motor torques ``tau`` (N m);
* ``points(c, q)``: positions relative to the handhold (at least ``elbow`` and ``gripper``);
* ``strikers(p)``: the points besides the elbow that must not rise through the member;
* ``tail_observation(c, terms, q, dq)`` (bodies with a tail): what the tail law sees
  (:class:`~jaxbrach.TailObservation`: the tail's absolute angle and rate, the swing's rate, the energy);
* ``impact(c_old, c_new, q, dq)``, ``swap(q, dq)``: the grasp's plastic impact and role swap;
* ``reach(c, q, target)`` (the two-link robot only): the configuration, on ``q``'s elbow branch,
  whose free gripper is at ``target`` (the settling grasp, ``SimConfig(impact="settle")``);
* ``energy(c, q, dq)``, ``mass_matrix(c, q)``.

:func:`body_of` picks the body from the robot's structure (static under ``jit``), so the
two-link robot keeps its closed forms and a tailed one its own, with no branch in the hot loop.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import dynamics as dyn
from . import tail as _tail
from .acrobot import Acrobot, AcrobotBody
from .robot import Robot, chain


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


class TwoLink:
    """The seed's robot: ``q = (theta1, theta2)``, one motor (the elbow), torque a scalar."""

    coordinates = 2
    motors = 1
    chain = staticmethod(chain)
    terms = staticmethod(dyn.model_terms)
    acceleration = staticmethod(dyn.acceleration)
    points = staticmethod(dyn.points)
    impact = staticmethod(dyn.plastic_impact)
    swap = staticmethod(dyn.swap_coordinates)
    reach = staticmethod(dyn.reach)

    @staticmethod
    def strikers(p):
        return ()

    @staticmethod
    def energy(c, q, dq):
        t = dyn.model_terms(c, q, dq)
        kinetic = 0.5 * (t.m11 * dq[0] ** 2 + 2.0 * t.m12 * dq[0] * dq[1] + t.m22 * dq[1] ** 2)
        p = dyn.points_from_trig(c, t.sin1, t.cos1, t.sin12, t.cos12)
        return kinetic + c.gravity * (c.m1 * p.com1[1] + c.m2 * p.com2[1])

    @staticmethod
    def mass_matrix(c, q):
        t = dyn.model_terms(c, q, jnp.zeros(2, jnp.result_type(q)))
        return jnp.array([[t.m11, t.m12], [t.m12, t.m22]])


class Tailed:
    """With a tail at the elbow (:mod:`jaxbrach.physics.tail`): ``q = (theta1, theta2, theta3)``, two
    motors, torque ``(elbow, tail)``; the tail's tip is a striker."""

    coordinates = 3
    motors = 2
    chain = staticmethod(_tail.tail_chain)
    terms = staticmethod(_tail.tail_terms)
    acceleration = staticmethod(_tail.acceleration)
    points = staticmethod(_tail.tail_points)
    impact = staticmethod(_tail.plastic_impact)
    swap = staticmethod(_tail.swap_coordinates)
    energy = staticmethod(_tail.energy)
    mass_matrix = staticmethod(_tail.mass_matrix)

    @staticmethod
    def strikers(p):
        return (p.tail_tip,)

    @staticmethod
    def tail_observation(c, terms, q, dq) -> TailObservation:
        """What the tail law sees (:class:`~jaxbrach.TailObservation`), from ``terms`` at ``q, dq``."""
        return TailObservation(
            angle=_tail.absolute_angles(c, q)[2],
            rate=_tail.absolute_rates(c, dq)[2],
            theta_rate=dq[0] + 0.5 * dq[1],
            energy=_tail.energy_from_terms(c, terms, q, dq),
        )


def body_of(robot: Robot):
    """The body class of ``robot``: :class:`~jaxbrach.physics.acrobot.AcrobotBody` for an
    :class:`~jaxbrach.Acrobot`, :class:`Tailed` with a tail, else :class:`TwoLink`."""
    if isinstance(robot, Acrobot):
        return AcrobotBody
    return TwoLink if robot.tail is None else Tailed


def forward_dynamics(robot: Robot, q, dq, tau, support=0):
    """Joint accelerations ``qdd`` (rad/s^2, shape (2,)) for elbow torque ``tau`` (N m).

    ``support`` 0: the robot's ``links[0]`` holds (the paper's case, heavy link); 1: after one
    role swap, ``links[1]`` holds. With a tail (``robot.tail``): ``q, dq`` and ``qdd`` have
    shape (3,) and ``tau = (elbow, tail)`` (N m); see :mod:`jaxbrach.physics.tail`.
    """
    body = body_of(robot)
    q, dq = jnp.asarray(q), jnp.asarray(dq)
    return body.acceleration(body.terms(body.chain(robot, support), q, dq), jnp.asarray(tau))


def mass_matrix(robot: Robot, q, support=0):
    """``M(q)``, shape (2, 2) ((3, 3) with a tail), kg m^2."""
    body = body_of(robot)
    return body.mass_matrix(body.chain(robot, support), jnp.asarray(q))


def bias(robot: Robot, q, dq, support=0):
    """``N(q, dq)`` (N m, shape (2,), (3,) with a tail): Coriolis, gravity and friction."""
    body = body_of(robot)
    return body.terms(body.chain(robot, support), jnp.asarray(q), jnp.asarray(dq)).bias


def energy(robot: Robot, q, dq, support=0):
    """Mechanical energy ``T + V`` (J), potential zero at the handhold height (with a tail: its too)."""
    body = body_of(robot)
    return body.energy(body.chain(robot, support), jnp.asarray(q), jnp.asarray(dq))
