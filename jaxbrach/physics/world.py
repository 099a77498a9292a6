"""Where the robot can grasp: a straight sloped member, or a ladder of discrete rungs.

Positions are global (m), with the first handhold at the origin. A guard is a scalar function
of the free gripper's global position that crosses zero upwards when a grasp happens. A world is
a frozen dataclass with the methods of :class:`World`, registered by :func:`register_world`.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from ..core.errors import InputError, check_interval, check_positive, is_concrete
from ..core.numerics import materialise
from ..core.registry import kind_of, register


def _dot(u, p):
    """``u . p`` for 2-vectors, written out and stored once: under ``vmap`` a ``@`` becomes a
    matrix product that XLA's CPU backend runs as a separate slow kernel, written-out products
    alone are re-evaluated inside every later computation that reads them, and a float
    reduction (``jnp.sum``) is handed to a YNNPACK kernel call per dot product."""
    return materialise(u[..., 0] * p[..., 0] + u[..., 1] * p[..., 1])[0]


class World(Protocol):
    """What the rollout asks of a world (global positions in m, ``stride`` the traced stride count).

    ``guard`` is ``(value, valid)``: ``value`` crosses zero upwards at a grasp, which counts when
    ``valid``; ``margin`` how far (m, ``<= 0``) the gripper is from a grasp (the tuner's shaping);
    ``strike`` ``(elbow, gripper)`` booleans; ``first_handhold()`` the start handhold, shape
    ``(2,)``; ``validate(name)`` checks concrete values eagerly; ``sketch()`` what a plot draws.
    ``array_fields`` names the fields that are arrays (and their depth) for parameter files.
    A world may also have ``seat(gripper, stride)``: where a hand that grasps at ``gripper`` comes
    to hold (the settling grasp, ``SimConfig(impact="settle")``, needs it).
    """

    kind: ClassVar[str]

    def guard(self, gripper, handhold, stride): ...

    def margin(self, gripper, handhold, stride): ...

    def strike(self, elbow, gripper, handhold): ...

    def first_handhold(self): ...

    def validate(self, name: str): ...

    def sketch(self) -> dict: ...


# the worlds by short name, as parameter files spell them
WORLDS: dict[str, type] = {}


def register_world(cls: type) -> type:
    """Make the world class ``cls`` (see :class:`World`) known to parameter files and validation
    under ``cls.kind``; returns ``cls`` (use it as a decorator)."""
    return register(WORLDS, cls, "world", ("guard", "margin", "strike", "first_handhold", "validate", "sketch"))


@register_world
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Member:
    """A straight member through the origin at ``slope`` rad (> 0 climbs towards +x).

    The free gripper grasps when it comes within ``capture_tol`` (m) of the member from below,
    at least ``min_stride`` (m) ahead of the current handhold along the member. The elbow, or
    the gripper ahead of the handhold outside a valid grasp, rising through the member is a
    bar strike. The member
    begins ``start`` m along itself from the origin (``-inf``: it runs both ways; ``0``: the
    robot starts at its end, so a swing behind the first handhold meets free space).
    """

    kind: ClassVar[str] = "member"
    slope: jax.Array | float = 0.0
    capture_tol: jax.Array | float = 0.01
    min_stride: jax.Array | float = 0.1
    start: jax.Array | float = float("-inf")

    def frame(self):
        """Unit vectors along and normal (upwards) to the member."""
        c, s = jnp.cos(self.slope), jnp.sin(self.slope)
        return jnp.stack([c, s]), jnp.stack([-s, c])

    def height(self, p):
        """Signed distance (m) of point ``p`` above the member."""
        _, normal = self.frame()
        return _dot(normal, p)

    def guard(self, gripper, handhold, stride):
        """Zero-crossing upwards at a grasp; ``valid`` says the gripper is far enough ahead."""
        along, normal = self.frame()
        valid = _dot(along, gripper - handhold) >= self.min_stride
        return _dot(normal, gripper) + self.capture_tol, valid

    def margin(self, gripper, handhold, stride):
        """How close the gripper is to a grasp from below (m): ``< 0`` below the capture band,
        ``-inf`` inside it or above the member.

        A grasp happens where the margin reaches 0: the band's lower edge at least
        ``min_stride`` ahead. Inside the band the gripper cannot grasp without leaving it
        downwards first (it entered sideways, too close to the handhold), so it earns nothing.
        """
        along, normal = self.frame()
        depth = _dot(normal, gripper) + self.capture_tol  # the guard
        return jnp.where(depth < 0, jnp.minimum(depth, _dot(along, gripper - handhold) - self.min_stride), -jnp.inf)

    def seat(self, gripper, stride):
        """The point of the member nearest ``gripper``: a hand grasping inside the capture band
        closes on the member there."""
        _, normal = self.frame()
        return gripper - self.height(gripper) * normal

    def strike(self, elbow, gripper, handhold):
        along, normal = self.frame()

        def through(p):
            return (_dot(normal, p) > 0.0) & (_dot(along, p) >= self.start)

        # Behind the handhold the gripper is the trailing end that has just let go, starting on
        # the member; only ahead of the handhold does rising through the member hit the bar.
        ahead = _dot(along, gripper - handhold) > 0.0
        return through(elbow), through(gripper) & ahead

    def first_handhold(self):
        return jnp.zeros(jnp.shape(self.slope) + (2,))

    def validate(self, name: str):
        check_interval(f"{name}.slope", self.slope, -np.pi / 2, np.pi / 2, text="inside (-pi/2, pi/2) rad")
        check_positive(f"{name}.capture_tol", self.capture_tol)
        check_positive(f"{name}.min_stride", self.min_stride)
        if np.any(np.isnan(np.asarray(self.start, dtype=float))) or np.any(np.asarray(self.start) > 0):
            raise InputError(
                f"{name}.start={float(np.max(self.start)):g} must be <= 0 m (the member "
                "must include the first handhold)"
            )
        return self

    def sketch(self) -> dict:
        """A line through the origin at ``slope``, from ``start`` (m along it) on."""
        return {"line": {"slope": float(self.slope), "start": float(self.start)}}


@register_world
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Ladder:
    """Discrete rungs at ``rungs`` (shape (R, 2), m); the robot starts holding ``rungs[0]``.

    Stride ``k`` ends when the free gripper enters the ``capture_radius`` (m) of rung ``k+1``.
    Rungs are points, so there is no bar strike.
    """

    kind: ClassVar[str] = "ladder"
    array_fields: ClassVar[dict] = {"rungs": 2}
    rungs: jax.Array
    capture_radius: jax.Array | float = 0.03

    def guard(self, gripper, handhold, stride):
        target = self.rungs[jnp.minimum(stride + 1, self.rungs.shape[-2] - 1)]
        gap = gripper - target
        return self.capture_radius - jnp.sqrt(_dot(gap, gap)), stride + 1 < self.rungs.shape[-2]

    def margin(self, gripper, handhold, stride):
        value, valid = self.guard(gripper, handhold, stride)
        return jnp.where(valid, value, -jnp.inf)

    def seat(self, gripper, stride):
        """Rung ``stride + 1``, the one stride ``stride`` grasps: the hand closes on it."""
        return jnp.broadcast_to(self.rungs[jnp.minimum(stride + 1, self.rungs.shape[-2] - 1)], gripper.shape)

    def strike(self, elbow, gripper, handhold):
        return jnp.zeros((), bool), jnp.zeros((), bool)

    def first_handhold(self):
        return self.rungs[..., 0, :]

    def validate(self, name: str):
        rungs = np.asarray(self.rungs, dtype=float)
        if rungs.ndim < 2 or rungs.shape[-1] != 2 or rungs.shape[-2] < 2:
            raise InputError(f"{name}.rungs has shape {rungs.shape}; it must be (R, 2) with R >= 2")
        if not np.all(np.isfinite(rungs)):
            raise InputError(f"{name}.rungs must be finite")
        check_positive(f"{name}.capture_radius", self.capture_radius)
        return self

    def sketch(self) -> dict:
        """The rungs as points, shape (R, 2)."""
        return {"points": np.asarray(self.rungs)}


def ladder(spacing: float, rise: float = 0.0, rungs: int = 8, capture_radius: float = 0.03) -> Ladder:
    """Evenly spaced rungs: each ``spacing`` m ahead and ``rise`` m above the last."""
    k = np.arange(rungs, dtype=float)
    return Ladder(rungs=jnp.stack([k * spacing, k * rise], axis=-1), capture_radius=capture_radius)


def validate_world(world, name: str = "world"):
    kind_of(WORLDS, world, name)
    if not all(is_concrete(x) for x in jax.tree_util.tree_leaves(world)):
        return world
    return world.validate(name)
