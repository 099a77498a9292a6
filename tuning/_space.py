"""Bounded parameter spaces: an unconstrained vector ``z`` mapped into boxes by sigmoids.

A :class:`Space` lists the tuned quantities (controller gains, and the oscillator's ``alpha0,
nu0, omega`` per schedule entry), each with bounds; everything else keeps a fixed value. Every
point of ``z``-space is a valid parameter set, so the optimiser needs no projection, and
``z = 0`` sits at the middle of every box. Log-scaled entries (gains, ``omega``) move by
factors rather than by increments.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

import jaxbrach as jb

# controller name -> (scenario replayed by `jaxbrach run`, gain names in the controller's order)
CONTROLLERS = {"fl": ("climb-fl", ("lam1", "lam2")), "smc": ("climb-smc", ("lam1", "k0", "c2", "eps"))}
SCHEDULE = ("alpha0", "nu0", "omega")


@dataclasses.dataclass(frozen=True)
class TailLawSpace:
    """How a tail law is tuned: its class and the search's centre; the class's ``array_fields``
    are the per-stride entries, its other fields the scalar gains."""

    law: type
    seed: dict

    @property
    def schedule(self) -> tuple[str, ...]:
        return tuple(self.law.array_fields)

    @property
    def gains(self) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(self.law) if f.name not in self.law.array_fields)

    def build(self, values: dict):
        """The law from ``values`` (schedules ``(S,)``, gains scalars)."""
        return self.law(**{k: values[k] for k in self.schedule + self.gains})


# tail-law kind (as parameter files spell it) -> how it is tuned
TAIL_LAW_SPACES = {
    "phase-locked": TailLawSpace(
        jb.PhaseLockedTail, {"amplitude": 0.5, "phase": 0.0, "offset": 0.0, "kp": 20.0, "kd": 2.0}
    ),
    "energy-pumping": TailLawSpace(
        jb.EnergyPumpingTail, {"pump": 0.0, "target": -15.0, "offset": 0.0, "band": 1.0, "kp": 20.0, "kd": 2.0}
    ),
}
GAIN = "gain"  # the stride feedback's gain, (S, 3, 4): FEEDBACK_ROWS x FEEDBACK_COLS per stride
FEEDBACK_SIZE = 12

# name -> (low, high, log scale); units: gains 1/s (lam), N m (k0), N m s^2 (c2), rad/s (eps),
# rad (alpha0), rad/s (nu0, omega)
BOUNDS = {
    "lam1": (0.5, 30.0, True),
    "lam2": (0.5, 30.0, True),
    "k0": (0.2, 10.0, True),
    "c2": (0.005, 2.0, True),
    "eps": (0.001, 1.0, True),
    "alpha0": (-math.pi, math.pi, False),
    "nu0": (-10.0, 10.0, False),
    "omega": (1.5, 8.0, True),
    "amplitude": (0.0, 1.5, False),  # rad
    "phase": (-math.pi, math.pi, False),  # rad
    "offset": (-1.5, 1.5, False),  # rad, the tail's absolute angle (0: hanging down; beyond +-pi/2 it points up)
    "pump": (-3.0, 3.0, False),  # N m s/rad, signed: the sign decides whether the tail pumps or brakes
    "target": (-35.0, 5.0, False),  # J, potential zero at the handhold (the paper robot hangs at -24 J)
    "band": (0.1, 10.0, True),  # J
    "kp": (2.0, 100.0, True),  # N m/rad
    "kd": (0.2, 10.0, True),  # N m s/rad
    GAIN: (-2.0, 2.0, False),  # rad or rad/s per rad or rad/s of deviation (see jaxbrach.StrideFeedback)
}


def seed_values(controller: str, stages: int, tail_law: str | None = None) -> dict[str, np.ndarray]:
    """The seed's hand-tuned climbing parameters (its experiments 6 and 7), schedule of ``stages``;
    with a ``tail_law`` (a kind of :data:`TAIL_LAW_SPACES`), that law's search centre too."""
    name, gains = CONTROLLERS[controller]
    sc = jb.scenario(name)
    values = {g: np.asarray(getattr(sc.controller, g), float) for g in gains}
    for key in SCHEDULE:
        values[key] = np.broadcast_to(np.asarray(getattr(sc.oscillator, key), float)[-1], (stages,)).copy()
    if tail_law is not None:
        law = TAIL_LAW_SPACES[tail_law]
        values.update({k: np.full((stages,), law.seed[k]) for k in law.schedule})
        values.update({k: np.asarray(law.seed[k], float) for k in law.gains})
    return values


def tail_robot(tail, equal_mass: bool = False, friction=None, joint_friction: bool = True) -> jb.Robot:
    """The paper's robot with a tail ``(mass, inertia, length, com)`` (kg, kg m^2, m, m from the
    pivot); ``equal_mass``: the links' masses and inertias scaled by ``(M - m_tail) / M`` (``M``
    the two links' mass), so the robot weighs what the two-link robot does; ``friction``: the
    tail joint's ``(viscous, coulomb)`` (N m s/rad, N m; default the paper robot's, the elbow's).
    ``None``: no tail. ``joint_friction=False``: no friction in any joint (wrists, elbow, tail;
    :func:`jaxbrach.without_friction`), a what-if for a robot with frictionless drives."""
    robot = jb.paper_robot()
    if tail is not None:
        robot = _with_tail(robot, tail, equal_mass, friction)
    return robot if joint_friction else jb.without_friction(robot)


def _with_tail(robot: jb.Robot, tail, equal_mass: bool, friction) -> jb.Robot:
    if friction is not None:
        robot = dataclasses.replace(robot, tail_viscous=float(friction[0]), tail_coulomb=float(friction[1]))
    mass, inertia, length, com = (float(x) for x in tail)
    if equal_mass:
        total = sum(float(link.mass) for link in robot.links)
        if not 0 <= mass < total:
            raise jb.InputError(f"tail mass={mass:g} kg must be below the links' {total:g} kg to be taken from them")
        f = (total - mass) / total
        robot = dataclasses.replace(
            robot,
            links=tuple(
                dataclasses.replace(link, mass=link.mass * f, inertia=link.inertia * f) for link in robot.links
            ),
        )
    return dataclasses.replace(robot, tail=jb.Link(mass=mass, inertia=inertia, length=length, com=com))


@dataclasses.dataclass(frozen=True)
class Space:
    """Which parameters are tuned, within which bounds; the rest are fixed.

    Attributes:
        controller: ``"fl"`` or ``"smc"``.
        stages: length ``S`` of the oscillator schedule (stride ``k`` uses entry ``min(k, S-1)``;
            ``S = 2`` separates the swing-up from the climbing strides).
        tuned: names tuned (gains and/or ``alpha0, nu0, omega``; a schedule name tunes all its
            ``S`` entries; ``"gain"`` tunes the stride feedback's ``S x 3 x 4`` gain, whose
            ``z = 0`` is gain 0).
        fixed: values of everything not tuned, as ``((name, value-tuple), ...)`` (hashable).
        tail: the robot's tail ``(mass, inertia, length, com)`` (see :func:`tail_robot`), or
            ``None`` for the two-link robot; with a tail the tail law's entries
            (:data:`TAIL_SCHEDULE`, per stride) and gains (:data:`TAIL_GAINS`) are parameters too.
        equal_mass: the tail's mass is taken from the links (:func:`tail_robot`).
        tail_friction: the tail joint's ``(viscous, coulomb)``, or ``None`` for the default.
        joint_friction: ``False``: no friction in any joint (see :func:`tail_robot`).
        tail_law: the tail law's kind (a key of :data:`TAIL_LAW_SPACES`), with a tail.
    """

    controller: str
    stages: int
    tuned: tuple[str, ...]
    fixed: tuple[tuple[str, tuple[float, ...]], ...]
    tail: tuple[float, float, float, float] | None = None
    equal_mass: bool = False
    tail_friction: tuple[float, float] | None = None
    joint_friction: bool = True
    tail_law: str = "phase-locked"

    def __repr__(self) -> str:
        # fields added later show only when not at their default, so checkpoints fingerprinted
        # before they existed stay valid
        later = {"tail_friction": None, "joint_friction": True, "tail_law": "phase-locked"}
        shown = [
            f.name for f in dataclasses.fields(self) if f.name not in later or getattr(self, f.name) != later[f.name]
        ]
        return f"{type(self).__qualname__}({', '.join(f'{n}={getattr(self, n)!r}' for n in shown)})"

    @property
    def gains(self) -> tuple[str, ...]:
        """Scalar parameters: the controller's gains (and the tail law's)."""
        return CONTROLLERS[self.controller][1] + (self.law.gains if self.tail is not None else ())

    @property
    def schedule(self) -> tuple[str, ...]:
        """Per-stride parameters (``S`` entries each): the oscillator's (and the tail law's)."""
        return SCHEDULE + (self.law.schedule if self.tail is not None else ())

    @property
    def law(self) -> TailLawSpace:
        """How the tail law is tuned (meaningful with a tail)."""
        return TAIL_LAW_SPACES[self.tail_law]

    def seed(self) -> dict[str, np.ndarray]:
        """:func:`seed_values` for this space: the seed's parameters (and the tail law's search centre)."""
        return seed_values(self.controller, self.stages, self.tail_law if self.tail is not None else None)

    def tail_controller(self, values: dict):
        """The tail law at ``values``, or ``None`` for the two-link robot."""
        return None if self.tail is None else self.law.build(values)

    def robot(self) -> jb.Robot:
        return tail_robot(self.tail, self.equal_mass, self.tail_friction, self.joint_friction)

    @property
    def feedback(self) -> bool:
        return GAIN in self.tuned

    @property
    def entries(self) -> tuple[tuple[str, int], ...]:
        """``(name, schedule index)`` of each coordinate of ``z`` (index 0 for controller gains;
        the feedback gain's ``FEEDBACK_SIZE`` coordinates per stride all carry that stride's index)."""
        out = []
        for name in self.tuned:
            if name == GAIN:
                out += [(name, i) for i in range(self.stages) for _ in range(FEEDBACK_SIZE)]
            else:
                out += [(name, i) for i in range(self.stages if name in self.schedule else 1)]
        return tuple(out)

    @property
    def dim(self) -> int:
        return len(self.entries)

    def _bounds(self):
        lo, hi, log = (np.array([BOUNDS[n][i] for n, _ in self.entries]) for i in range(3))
        log = log.astype(bool)
        return (
            np.where(log, np.log(np.abs(np.where(log, lo, 1.0))), lo),
            np.where(log, np.log(np.abs(np.where(log, hi, 1.0))), hi),
            log,
        )

    def values(self, z) -> dict[str, jax.Array]:
        """Parameter values (gains scalar, schedule entries shape ``(S,)``) at ``z`` (shape (dim,))."""
        lo, hi, log = self._bounds()
        lo, hi = jnp.asarray(lo, z.dtype), jnp.asarray(hi, z.dtype)
        u = lo + (hi - lo) * jax.nn.sigmoid(z)
        x = jnp.where(log, jnp.exp(u), u)
        out = {name: jnp.asarray(v, x.dtype) for name, v in self.fixed}
        out = {k: (v if k in self.schedule else v[0]) for k, v in out.items()}
        for name in self.tuned:
            idx = [j for j, (n, _) in enumerate(self.entries) if n == name]
            if name == GAIN:
                out[name] = x[jnp.array(idx)].reshape(self.stages, 3, 4)
            else:
                out[name] = x[idx[0]] if name not in self.schedule else x[jnp.array(idx)]
        return out

    def inverse(self, values: dict) -> np.ndarray:
        """The ``z`` that gives ``values`` (clipped just inside the bounds)."""
        lo, hi, log = self._bounds()
        gain = np.asarray(values.get(GAIN, np.zeros((self.stages, 3, 4))), float).reshape(-1)
        x = np.array(
            [
                np.broadcast_to(np.asarray(values[n], float), (self.stages,))[i]
                if n in self.schedule
                else float(values[n])
                for n, i in self.entries
                if n != GAIN
            ]
        )
        if self.feedback:  # the gain's coordinates are the last ones (it is tuned last)
            x = np.concatenate([x, gain])
        u = np.where(log, np.log(np.where(log, np.abs(x), 1.0)), x)
        frac = np.clip((u - lo) / (hi - lo), 1e-4, 1 - 1e-4)
        return np.log(frac / (1 - frac)).astype(np.float32)

    def params(self, values: dict, slope, u_max) -> jb.SimParams:
        """The rollout parameters for ``values`` on a member at ``slope`` rad, torque limit ``u_max``."""
        gains = {g: values[g] for g in CONTROLLERS[self.controller][1]}
        controller = jb.FeedbackLinearization(**gains) if self.controller == "fl" else jb.SlidingMode(**gains)
        tail = self.tail_controller(values)
        return jb.SimParams(
            robot=self.robot(),
            controller=controller,
            world=jb.Member(slope=slope),
            oscillator=jb.Oscillator(values["alpha0"], values["nu0"], values["omega"]),
            u_max=u_max,
            tail_controller=tail,
            tail_u_max=u_max if tail is not None else float("inf"),  # the same motor at the elbow and the tail
        )

    @property
    def coordinates(self) -> int:
        """Joint angles of the robot's state (2; 3 with a tail)."""
        return 2 if self.tail is None else 3


def space(
    controller: str,
    stages: int = 2,
    tuned=None,
    fixed: dict | None = None,
    feedback: bool = False,
    tail=None,
    equal_mass: bool = False,
    tail_friction=None,
    joint_friction: bool = True,
    tail_law: str = "phase-locked",
) -> Space:
    """A :class:`Space` for ``controller``; default: tune every gain and the whole schedule.

    ``fixed`` gives the values of what is not tuned (default: the seed's hand-tuned ones);
    ``feedback`` adds the stride feedback's gain (its coordinates come last). ``tail``
    ``(mass, inertia, length, com)``: the robot has a tail, and its law is tuned too (by default);
    ``equal_mass`` takes the tail's mass from the links; ``tail_friction`` ``(viscous, coulomb)``
    sets the tail joint's friction (default: the elbow's); ``joint_friction=False`` removes every
    joint's friction; ``tail_law`` picks the tail's law (``"phase-locked"``, ``"energy-pumping"``).
    """
    if controller not in CONTROLLERS:
        raise jb.InputError(f"controller={controller!r} is not one of: {', '.join(CONTROLLERS)}")
    if int(stages) != stages or stages < 1:
        raise jb.InputError(f"stages={stages} must be an integer >= 1")
    if tail_law not in TAIL_LAW_SPACES:
        raise jb.InputError(f"tail_law={tail_law!r} is not one of: {', '.join(TAIL_LAW_SPACES)}")
    if tail is not None:
        tail = tuple(float(x) for x in tail)
        if feedback:
            raise jb.InputError("stride feedback is not supported for a robot with a tail yet")
        if tail_friction is not None:
            tail_friction = tuple(float(x) for x in tail_friction)
        jb.validate_robot(tail_robot(tail, equal_mass, tail_friction), "tail robot")
    elif tail_friction is not None:
        raise jb.InputError("tail_friction needs a tail")
    elif tail_law != "phase-locked":
        raise jb.InputError(f"tail_law={tail_law!r} needs a tail")
    names = Space(controller, int(stages), (), (), tail, tail_law=tail_law)
    allowed = names.gains + names.schedule
    tuned = allowed if tuned is None else tuple(n for n in tuned if n != GAIN)
    for name in tuned:
        if name not in allowed:
            raise jb.InputError(f"cannot tune {name!r} for {controller}; choose from: {', '.join(allowed)}")
    base = names.seed()
    if fixed:
        base.update({k: np.broadcast_to(np.asarray(v, float), np.shape(base[k])) for k, v in fixed.items()})
    frozen = tuple((k, tuple(float(x) for x in np.atleast_1d(v))) for k, v in base.items() if k not in tuned)
    return Space(
        controller=controller,
        stages=int(stages),
        tuned=tuned + ((GAIN,) if feedback else ()),
        fixed=frozen,
        tail=tail,
        equal_mass=bool(equal_mass),
        tail_friction=tail_friction,
        joint_friction=bool(joint_friction),
        tail_law=tail_law,
    )


def open_loop(sp: Space) -> Space:
    """``sp`` without the stride feedback's gain (the same space if it has none)."""
    return dataclasses.replace(sp, tuned=tuple(n for n in sp.tuned if n != GAIN))


def with_feedback(sp: Space, z) -> np.ndarray:
    """Points ``z`` (..., D) of ``open_loop(sp)`` as points of ``sp``: the feedback gain's
    coordinates (the last ones) appended at ``z = 0``, gain 0 (unchanged without feedback)."""
    z = np.asarray(z, np.float32)
    extra = sp.dim - z.shape[-1]
    return np.concatenate([z, np.zeros(z.shape[:-1] + (extra,), np.float32)], axis=-1)
