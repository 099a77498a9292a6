"""Physical description of the two-link brachiator.

Units: kg, m, kg m^2, s, rad, N m. A :class:`Robot` holds two *physical* links; which one holds
the bar changes at every grasp, so the dynamics work on a :class:`Chain`, the robot ordered
from the handhold outwards (support link first, swinging link second).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..core.errors import InputError, check_nonnegative, check_positive, is_concrete

GRAVITY = 9.81  # m/s^2


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Link:
    """One rigid link with a gripper at one end and the elbow at the other.

    Attributes:
        mass: kg.
        inertia: kg m^2, about the link's own centre of mass.
        length: m, gripper to elbow.
        com: m, distance of the centre of mass from this link's *gripper*.
    """

    mass: jax.Array | float
    inertia: jax.Array | float
    length: jax.Array | float
    com: jax.Array | float


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Robot:
    """The brachiator: two physical links, joint friction and gravity.

    ``links[0]`` holds the bar at the start (support 0); ``links[1]`` swings. ``tail`` (optional)
    is a third rigid body pivoting at the elbow, driven by its own motor mounted on ``links[0]``;
    its ``com`` is measured from its pivot, ``length`` is pivot to tip, and its joint has its own
    friction (``tail_viscous``, ``tail_coulomb``; by default the elbow motor's). The dynamics
    with a tail are in :mod:`jaxbrach.physics.tail` (``forward_dynamics``, ``energy`` and friends take
    them; rollouts do not yet). Friction is
    viscous (N m s/rad) plus Coulomb (N m) smoothed as ``c * tanh(v / coulomb_scale)`` with
    ``coulomb_scale`` in rad/s, so RK4 and gradients see a smooth vector field. Both wrists share
    one set of coefficients; the free wrist carries no load, so only the holding wrist's friction
    acts.
    """

    links: tuple[Link, Link]
    wrist_viscous: jax.Array | float = 0.02
    wrist_coulomb: jax.Array | float = 0.02
    elbow_viscous: jax.Array | float = 0.14
    elbow_coulomb: jax.Array | float = 0.45
    coulomb_scale: jax.Array | float = 0.01
    gravity: jax.Array | float = GRAVITY
    tail: Link | None = None
    tail_viscous: jax.Array | float = 0.14
    tail_coulomb: jax.Array | float = 0.45
    rotor: Rotor | None = None


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Rotor:
    """The elbow motor's rotor, its stator fixed to physical link 0 (``Robot(..., rotor=Rotor(...))``).

    ``inertia`` (kg m^2) about the rotor's axis, on the motor side of a gearbox of ``gear_ratio``
    (rotor turns per elbow turn). The rotor spins at the stator link's absolute rate plus
    ``gear_ratio`` times the elbow rate, so it adds ``inertia * (dtheta1 + a dtheta2)^2 / 2`` to the
    kinetic energy, ``a = gear_ratio`` while link 0 holds and ``1 - gear_ratio`` while link 1
    holds (the stator then swings); the reflected ``gear_ratio^2 inertia`` is its elbow term.
    ``None`` (the default) leaves the model exactly as without a rotor.
    """

    inertia: jax.Array | float
    gear_ratio: jax.Array | float = 1.0


def paper_robot(*, friction: bool = True, tail: Link | None = None) -> Robot:
    """The seed's robot (its ref. [15]): heavy link holding, light link swinging.

    Heavy: 3.499 kg, 0.090 kg m^2, 0.5 m, COM 0.414 m from its gripper. Light: 1.232 kg,
    0.033 kg m^2, 0.5 m, COM 0.333 m from the elbow (0.167 m from its gripper).
    ``tail``: a tail pivoting at the elbow (``com`` from its pivot), its motor on the heavy link.
    ``friction=False`` zeroes all joint friction (for conservation checks).
    """
    heavy = Link(mass=3.499, inertia=0.090, length=0.5, com=0.414)
    light = Link(mass=1.232, inertia=0.033, length=0.5, com=0.5 - 0.333)
    robot = Robot(links=(heavy, light), tail=tail)
    return robot if friction else without_friction(robot)


def without_friction(robot: Robot) -> Robot:
    """``robot`` with every joint's friction (wrists, elbow, tail) zero."""
    return dataclasses.replace(
        robot,
        wrist_viscous=0.0,
        wrist_coulomb=0.0,
        elbow_viscous=0.0,
        elbow_coulomb=0.0,
        tail_viscous=0.0,
        tail_coulomb=0.0,
    )


class Chain(NamedTuple):
    """The robot ordered from the handhold: link 1 holds, link 2 swings.

    ``lc1`` is measured from the handhold (link 1's gripper), ``lc2`` from the elbow, as in the
    usual acrobot equations. Friction ``b1, c1`` acts on ``dtheta1`` (holding wrist), ``b2, c2``
    on ``dtheta2`` (elbow).
    """

    m1: jax.Array
    m2: jax.Array
    i1: jax.Array
    i2: jax.Array
    l1: jax.Array
    l2: jax.Array
    lc1: jax.Array
    lc2: jax.Array
    b1: jax.Array
    c1: jax.Array
    b2: jax.Array
    c2: jax.Array
    v_scale: jax.Array
    gravity: jax.Array
    rotor_inertia: jax.Array | None = None
    rotor_rate: jax.Array | None = None  # the rotor's rate is dtheta1 + rotor_rate * dtheta2


def chain(robot: Robot, support) -> Chain:
    """The chain with physical link ``support`` (0 or 1, may be traced) holding the bar."""
    a, b = robot.links
    s = jnp.asarray(support) == 1

    def pick(x0, x1):
        return jnp.where(s, x1, x0)

    hold_m, swing_m = pick(a.mass, b.mass), pick(b.mass, a.mass)
    hold_i, swing_i = pick(a.inertia, b.inertia), pick(b.inertia, a.inertia)
    hold_l, swing_l = pick(a.length, b.length), pick(b.length, a.length)
    hold_com, swing_com = pick(a.com, b.com), pick(b.com, a.com)
    return Chain(
        m1=hold_m,
        m2=swing_m,
        i1=hold_i,
        i2=swing_i,
        l1=hold_l,
        l2=swing_l,
        lc1=hold_com,
        lc2=swing_l - swing_com,
        b1=jnp.asarray(robot.wrist_viscous),
        c1=jnp.asarray(robot.wrist_coulomb),
        b2=jnp.asarray(robot.elbow_viscous),
        c2=jnp.asarray(robot.elbow_coulomb),
        v_scale=jnp.asarray(robot.coulomb_scale),
        gravity=jnp.asarray(robot.gravity),
        rotor_inertia=None if robot.rotor is None else jnp.asarray(robot.rotor.inertia),
        rotor_rate=None if robot.rotor is None else jnp.where(s, 1.0 - robot.rotor.gear_ratio, robot.rotor.gear_ratio),
    )


def control_gain_numerator(c: Chain):
    """``m1 lc1^2 + m2 (l1^2 - lc2^2) + I1 - I2`` (with a rotor ``+ Ir (1 - 2 a)``, from ``2 (M11/2 - M12)``):
    the sign of ``mbar12 + mbar22/2`` (eq. 9)."""
    base = c.m1 * c.lc1**2 + c.m2 * (c.l1**2 - c.lc2**2) + c.i1 - c.i2
    return base if c.rotor_inertia is None else base + c.rotor_inertia * (1.0 - 2.0 * c.rotor_rate)


def validate_robot(robot: Robot, name: str = "robot") -> Robot:
    """Check a concrete robot eagerly; raise :class:`InputError` naming the bad value.

    Checks positive masses, inertias and lengths, each COM on its link, non-negative friction,
    positive Coulomb scale and gravity, and ``mbar12 + mbar22/2 > 0`` with either link holding
    (the controllers divide by it). Leaves may be batched arrays; every entry is checked.
    Traced robots (inside jit) are passed through unchecked.
    """
    if not all(is_concrete(x) for x in jax.tree_util.tree_leaves(robot)):
        return robot
    if not isinstance(robot, Robot) or len(robot.links) != 2:
        raise InputError(f"{name} must be a jaxbrach.Robot with two links")
    for k, link in enumerate(robot.links):
        where = f"{name}.links[{k}]"
        check_positive(f"{where}.mass", link.mass)
        check_positive(f"{where}.inertia", link.inertia)
        length = check_positive(f"{where}.length", link.length)
        com = np.asarray(link.com, dtype=float)
        bad = ~np.isfinite(com) | (com < 0) | (com > length)
        if np.any(bad):
            first = float(np.broadcast_to(com, bad.shape)[bad].ravel()[0])
            raise InputError(f"{where}.com={first:g} must lie on the link, in [0, length={float(np.max(length)):g}] m")
    for field in ("wrist_viscous", "wrist_coulomb", "elbow_viscous", "elbow_coulomb", "tail_viscous", "tail_coulomb"):
        check_nonnegative(f"{name}.{field}", getattr(robot, field))
    if robot.tail is not None:  # a massless tail with inertia (a free rotor) acts as the two-link robot
        check_nonnegative(f"{name}.tail.mass", robot.tail.mass)
        check_nonnegative(f"{name}.tail.inertia", robot.tail.inertia)
        length = check_positive(f"{name}.tail.length", robot.tail.length)
        com = np.asarray(robot.tail.com, dtype=float)
        bad = ~np.isfinite(com) | (com < 0) | (com > length)
        if np.any(bad):
            first = float(np.broadcast_to(com, bad.shape)[bad].ravel()[0])
            raise InputError(
                f"{name}.tail.com={first:g} must lie on the tail, in [0, length={float(np.max(length)):g}] m"
            )
        pivot_inertia = np.asarray(robot.tail.inertia + robot.tail.mass * robot.tail.com**2, dtype=float)
        if np.any(~(pivot_inertia > 0)):
            raise InputError(
                f"{name}.tail: inertia + mass * com^2 = {float(np.min(pivot_inertia)):g} kg m^2 (about "
                "its pivot) must be > 0, else the mass matrix is singular; give it some inertia"
            )
    if robot.rotor is not None:
        if robot.tail is not None:
            raise InputError(f"{name}.rotor: a rotor is modelled on the two-link robot only, not with a tail")
        check_nonnegative(f"{name}.rotor.inertia", robot.rotor.inertia)
        check_positive(f"{name}.rotor.gear_ratio", robot.rotor.gear_ratio)
    check_positive(f"{name}.coulomb_scale", robot.coulomb_scale)
    check_positive(f"{name}.gravity", robot.gravity)
    for support in (0, 1):
        num = np.asarray(control_gain_numerator(chain(robot, support)))
        if np.any(~(num > 0)):
            raise InputError(
                f"{name} with link {support} holding has m1*lc1^2 + m2*(l1^2 - lc2^2) + I1 - I2 = "
                f"{float(np.min(num)):g}; it must be > 0 so that mbar12 + mbar22/2 > 0 (seed eq. 9)"
            )
    return robot
