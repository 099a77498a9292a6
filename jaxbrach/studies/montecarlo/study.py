"""A Monte-Carlo study: its design, perturbation axes and controllers, validated eagerly."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ...control.controllers import TargetDynamics, controller_kind
from ...core.errors import InputError, check_integer
from ...io.params_file import canonical
from ...io.scenarios import SCENARIOS, Scenario, scenario, shipped
from ...physics.robot import Link, Robot, validate_robot
from ...physics.world import Ladder, Member
from ...sim.config import SimConfig

AXES = (
    "q0",
    "mass",
    "inertia",
    "com",
    "friction",
    "torque",
    "noise",
    "q_noise",
    "dq_noise",
    "torque_noise",
    "delay",
    "impulse",
    "slope",
    "capture",
    "mass0",
    "mass1",
    "inertia0",
    "inertia1",
    "com0",
    "com1",
    "wrist_viscous",
    "wrist_coulomb",
    "elbow_viscous",
    "elbow_coulomb",
    "response",
    "pulses",
    "rotor",
    "wrist_viscous_shift",
    "wrist_coulomb_shift",
    "elbow_viscous_shift",
    "elbow_coulomb_shift",
)  # fixed order: axis k draws from fold_in(rollout key, k) whatever else the study perturbs
DISTURBANCE_STREAM = AXES.index("rotor")  # the noise stream: the axes' count before rotor (unchanged draws)
# signed friction: an absolute amount added to the coefficient, as double_pendulum's b, cf levels
SHIFT_AXES = AXES[-4:]
ROTOR_GEAR_RATIO = 6.0  # the rotor axis' gearbox on a robot without a rotor: double_pendulum's gr
MEMBER_ONLY_AXES = ("q0", "slope")  # a ladder's rungs have no slope, and its starts need not lie below them
LINK_AXES = ("mass0", "mass1", "inertia0", "inertia1", "com0", "com1")
FRICTION_AXES = ("wrist_viscous", "wrist_coulomb", "elbow_viscous", "elbow_coulomb")  # Robot's field names
TAIL_STREAM = 1  # a tail's factors come from its axis' stream folded with this, so the links' stay unchanged
_SIGNED_AXES = LINK_AXES + FRICTION_AXES + ("response",) + SHIFT_AXES
_MODEL_AXES = ("mass", "inertia", "com", "friction") + LINK_AXES + FRICTION_AXES + ("rotor",) + SHIFT_AXES
_DISTURBANCE_AXES = ("noise", "q_noise", "dq_noise", "torque_noise", "delay", "impulse", "response", "pulses")
_MAGNITUDE_AXES = ("torque", "noise", "q_noise", "dq_noise", "torque_noise", "delay", "impulse", "capture")
_UNITS = {
    "q0": "of the range",
    "mass": "relative",
    "inertia": "relative",
    "com": "relative",
    "friction": "relative",
    "torque": "relative",
    "noise": "rad, rad/s",
    "q_noise": "rad",
    "dq_noise": "rad/s",
    "torque_noise": "N m",
    "delay": "s",
    "impulse": "rad/s",
    "slope": "rad",
    "capture": "relative",
    **{a: "relative, signed" for a in LINK_AXES + FRICTION_AXES},
    "response": "actuator gain - 1",
    "pulses": "N m",
    "rotor": "kg m^2, added to the rotor's inertia",
    **{a: ("N m s/rad" if "viscous" in a else "N m") + ", added, signed" for a in SHIFT_AXES},
}
PULSES = 3  # torque pulses per rollout on the pulses axis (the elbow's of double_pendulum's 3 per joint)
PULSE_WIDTH = (0.05, 0.1)  # s, range of each pulse's std
PULSE_GAP = 1.0  # s, least time between two pulse times (double_pendulum's min_t_dist)
Q0_CANDIDATES = 32
Q0_MARGIN = 0.02  # m, how far below the member the elbow and gripper must start
Q2_LIMIT = 0.9 * math.pi  # rad, largest |theta2| of a start
CONTROLLERS = ("fl", "smc", "td")  # the default comparison
KINDS = CONTROLLERS + ("fl_exact",)  # fl_exact: FL told the perturbed plant (an oracle)
_FAMILIES = {"climb": ("climb-fl", "climb-smc"), "swing-up": ("swing-up-fl", "swing-up-smc")}
Z95 = 1.959963984540054  # two-sided 95 % normal quantile


@dataclasses.dataclass(frozen=True, eq=False)
class Study:
    """A Monte-Carlo study (hashable by content; see the module docstring for designs and axes).

    Attributes:
        scenario: name in :data:`~jaxbrach.SCENARIOS`, or a :class:`~jaxbrach.Scenario` (e.g.
            from :func:`~jaxbrach.load_params`), whose own controller is then the only one.
        n: rollouts per grid point (grid design) or in all (random design), per controller.
        seed: integer in [0, 2**32).
        design: ``"grid"`` or ``"random"``.
        axes: ``((axis, (size, ...)), ...)``; one size per axis in the random design.
        controllers: subset of ``("fl", "smc", "td")``, compared on the same draws (default
            all three for a name; for a Scenario object its controller's kind, and ``fl_exact``
            is allowed beside ``fl``).
        duration: s, horizon (default: the scenario's).
        dt: s, integration and control step (default: the scenario's).
        target_strides: grasps that make a success (default: the scenario's).
        impulse_window: s, ``(t0, t1)`` of the impulse time (default ``(0, duration/2)``).
        pulse_window: s, the span the ``pulses`` axis' pulse times are spread over (default
            the horizon, as ``double_pendulum`` spreads them over ``t_final``).
        counts: grid design only: rollouts at each point of :attr:`points` (integers >= 0),
            replacing ``n`` (default ``n`` at every point).
    """

    scenario: str = "climb-fl"
    n: int = 1000
    seed: int = 0
    design: str = "grid"
    axes: tuple = ()
    controllers: tuple | None = None
    duration: float | None = None
    target_strides: int | None = None
    impulse_window: tuple | None = None
    pulse_window: float | None = None
    counts: tuple | None = None
    dt: float | None = None

    def __post_init__(self):
        if self.controllers is None:  # the default comparison: every kind the scenario offers
            sc = self.scenario
            if isinstance(sc, str) and sc not in SCENARIOS and sc in shipped():  # a shipped result: its own law
                sc = scenario(sc)
            own = isinstance(sc, Scenario)
            object.__setattr__(self, "controllers", (controller_kind(sc.controller),) if own else CONTROLLERS)

    def _key(self) -> tuple:
        """The fields, a Scenario object as its canonical JSON (arrays are neither hashable nor ``==``-comparable)."""
        values = (getattr(self, f.name) for f in dataclasses.fields(self))
        return tuple(canonical(v) if isinstance(v, Scenario) else v for v in values)

    def __eq__(self, other):
        return type(other) is type(self) and self._key() == other._key()

    def __hash__(self):
        return hash(self._key())

    @property
    def base(self) -> Scenario:
        """The study's scenario as an object: the named one, or ``scenario`` itself."""
        return self.scenario if isinstance(self.scenario, Scenario) else scenario(self.scenario)

    @property
    def config(self) -> SimConfig:
        base = self.base.config
        return dataclasses.replace(
            base,
            duration=base.duration if self.duration is None else float(self.duration),
            dt=base.dt if self.dt is None else float(self.dt),
            target_strides=base.target_strides if self.target_strides is None else int(self.target_strides),
            max_strides=None,
            output="summary",
            max_delay_steps=self._delay_buffer(),
        )

    def _delay_buffer(self) -> int:
        return delay_buffer(self.axes, self.base.config.dt if self.dt is None else float(self.dt))

    @property
    def active(self) -> frozenset:
        return frozenset(a for a, sizes in self.axes if any(s != 0 for s in sizes))

    @property
    def nominal_only(self) -> bool:
        """No axis of size > 0: every rollout is the scenario's nominal one (:func:`run_study` runs it once)."""
        return not self.active

    @property
    def points(self) -> list[tuple[str, str, float]]:
        """``(label, axis, size)`` of each point; the grid's point 0 is ``("nominal", "", 0)``."""
        if self.design == "random":
            return [("random", "random", 0.0)]
        pts = [("nominal", "", 0.0)]
        for axis, sizes in self.axes:
            pts += [(f"{axis}={s:g}", axis, float(s)) for s in sizes]
        return pts

    def sizes_table(self) -> np.ndarray:
        """(P, len(AXES)): the size of every axis at every point."""
        table = np.zeros((len(self.points), len(AXES)))
        if self.design == "random":
            for axis, sizes in self.axes:
                table[0, AXES.index(axis)] = sizes[0]
        else:
            for p, (_, axis, size) in enumerate(self.points[1:], start=1):
                table[p, AXES.index(axis)] = size
        return table

    @property
    def total(self) -> int:
        return self.n * len(self.points) if self.counts is None else int(sum(self.counts))

    def validate(self) -> Study:
        validate_study(self)
        return self


def delay_buffer(axes: tuple, dt: float) -> int:
    """``SimConfig.max_delay_steps`` for ``axes`` (as :func:`parse_axes` gives them) at step ``dt``:
    the largest sensing delay in steps, plus the current sample; 0 without a delay axis. A
    rollout whose config keeps no buffer reads its sensors undelayed, one too short the wrong
    samples."""
    largest = max([s for a, sizes in axes if a == "delay" for s in sizes], default=0.0)
    return int(round(largest / dt)) + 1 if largest > 0 else 0


def parse_axes(spec: str, design: str = "random") -> tuple:
    """``"mass=0.1/0.25,noise=0.02"`` -> ``(("mass", (0.1, 0.25)), ("noise", (0.02,)))``.

    The syntax of ``jaxbrach montecarlo --grid/--random``: comma-separated ``axis=size`` items
    (units in the module docstring), several sizes ``axis=s1/s2`` for the grid design; ``"none"``
    is ``()``, the nominal scenario alone. Names and numbers are checked here, sizes against the
    scenario by :func:`validate_study`.
    """
    if design not in ("grid", "random"):
        raise InputError(f"design={design!r} is not one of: grid, random")
    if not isinstance(spec, str):
        raise InputError(f"axes spec {spec!r} must be a string such as 'mass=0.05,q0=0.016'")
    if spec.strip() == "none":
        return ()
    items = []
    for part in filter(None, (p.strip() for p in spec.split(","))):
        name, eq, values = part.partition("=")
        if not eq or not values:
            raise InputError(
                f"{design} axes item {part!r} must look like axis=size" + ("[/size...]" if design == "grid" else "")
            )
        if name not in AXES:
            raise InputError(f"unknown axis {name!r}; choose from: {', '.join(AXES)}")
        try:
            sizes = tuple(float(v) for v in values.split("/"))
        except ValueError:
            raise InputError(f"{design} axes {name}={values!r}: sizes must be numbers") from None
        items.append((name, sizes))
    if not items:
        raise InputError(f"{design} axes {spec!r}: give at least one axis=size item, or none")
    return tuple(items)


def validate_study(study: Study) -> None:
    """Check a study eagerly (nothing is compiled); raise :class:`InputError` on the first fault."""
    if not isinstance(study.scenario, (str, Scenario)):
        raise InputError(
            f"scenario must be a scenario name or a jaxbrach.Scenario, not {type(study.scenario).__name__}"
        )
    sc = study.base  # an unknown name raises with the list of names
    if isinstance(study.scenario, Scenario):
        sc.validate()
    if not isinstance(sc.world, (Member, Ladder)):
        raise InputError(
            f"scenario {sc.name}: studies perturb a member or a ladder; its world is a {type(sc.world).__name__}"
        )
    on_ladder = [a for a, _ in study.axes if isinstance(sc.world, Ladder) and a in MEMBER_ONLY_AXES]
    if on_ladder:
        raise InputError(
            f"axis {on_ladder[0]!r}: scenario {sc.name} holds a ladder of rungs, and {', '.join(MEMBER_ONLY_AXES)} "
            "perturb a member (its slope; a start below it); choose other axes"
        )
    check_integer("n", study.n, 1)
    check_integer("seed", study.seed, 0, 2**32)
    if study.design not in ("grid", "random"):
        raise InputError(f"design={study.design!r} is not one of: grid, random")
    ctrls = tuple(study.controllers)
    offered = study_controllers(study.scenario)
    kinds = KINDS + tuple(k for k in offered if k not in KINDS)  # a file's own registered kind too
    if not ctrls or len(set(ctrls)) != len(ctrls) or any(c not in kinds for c in ctrls):
        raise InputError(f"controllers={','.join(ctrls) or '(none)'} must be distinct names from: {', '.join(kinds)}")
    if any(c not in offered for c in ctrls):
        raise InputError(
            f"controllers={','.join(ctrls)}: scenario {sc.name}, given as a Scenario (or parameter file), "
            f"has a {type(sc.controller).__name__} controller; a study of it runs that controller only: "
            f"{', '.join(offered)}"
        )
    seen = set()
    for item in study.axes:
        if not (isinstance(item, tuple) and len(item) == 2 and isinstance(item[1], tuple)):
            raise InputError(f"axes entry {item!r} must be (axis, (size, ...))")
        axis, sizes = item
        if axis not in AXES:
            raise InputError(f"unknown axis {axis!r}; choose from: {', '.join(AXES)}")
        if axis in seen:
            raise InputError(f"axis {axis!r} is given twice")
        seen.add(axis)
        if not sizes:
            raise InputError(f"axis {axis!r} has no sizes")
        if study.design == "random" and len(sizes) != 1:
            raise InputError(f"axis {axis!r}: the random design takes one size (range) per axis, got {len(sizes)}")
        if len(set(sizes)) != len(sizes):
            raise InputError(f"axis {axis!r} repeats a size: {sizes}")
        for s in sizes:
            _check_size(study, axis, s)
    try:
        study.config.validate()
    except InputError as err:
        raise InputError(f"study horizon/strides: {err}") from None
    if study.impulse_window is not None:
        t0, t1 = study.impulse_window
        if not (0 <= t0 <= t1 <= study.config.duration):
            raise InputError(f"impulse_window={study.impulse_window} must satisfy 0 <= t0 <= t1 <= duration")
    if study.counts is not None:
        if study.design != "grid" or not isinstance(study.counts, tuple) or len(study.counts) != len(study.points):
            raise InputError(f"counts must be a tuple of {len(study.points)} integers (one per point of a grid study)")
        for p, c in enumerate(study.counts):
            check_integer(f"counts[{p}]", c, 0)
        if sum(study.counts) < 1:
            raise InputError("counts must add up to at least one rollout")
    for p, row in enumerate(study.sizes_table()):
        if any(row[AXES.index(a)] != 0 for a in _MODEL_AXES):
            validate_robot(
                _corner_robots(sc.robot, row, study.design == "grid"), f"plant at {study.points[p][0]} (worst case)"
            )


def _check_size(study: Study, axis: str, s) -> None:
    sc = study.base
    signed = axis in _SIGNED_AXES and study.design == "grid"
    if not isinstance(s, (int, float, np.floating, np.integer)) or not math.isfinite(s) or (s < 0 and not signed):
        raise InputError(f"{axis}={s!r} must be a finite size{'' if signed else ' >= 0'} ({_UNITS[axis]})")
    if axis in _SIGNED_AXES:
        for e in (s,) if study.design == "grid" else (-s, s):
            _check_signed(sc, axis, e)
        return
    if axis == "pulses" and study.pulse_window is not None:
        w = study.pulse_window
        if not isinstance(w, (int, float)) or not 0 < w <= study.config.duration:
            raise InputError(f"pulse_window={w!r} s must be in (0, duration={study.config.duration:g}] s")
    if axis == "rotor" and sc.robot.tail is not None:
        raise InputError(f"rotor={s:g}: a rotor is modelled on the two-link robot only; {sc.name} has a tail")
    limits = {"mass": 1.0, "inertia": 1.0, "torque": 1.0, "capture": 1.0}
    if axis in limits and s >= limits[axis]:
        raise InputError(f"{axis}={s:g} must be < 1 (a {s:.0%} error makes the value <= 0)")
    if axis in ("friction", "q0") and s > 1.0:
        raise InputError(f"{axis}={s:g} must be <= 1")
    if axis == "torque" and not math.isfinite(sc.u_max):
        raise InputError(f"torque={s:g}: scenario {sc.name} has no torque limit to reduce; use a limited scenario")
    if axis == "com":
        for k, link in enumerate(sc.robot.links):
            top = float(link.com) * (1 + s)
            if s >= 1 or top > float(link.length):
                raise InputError(
                    f"com={s:g} puts link {k}'s COM at {top:.4g} m, off the {float(link.length):g} m link; "
                    f"use com <= {float(link.length) / float(link.com) - 1:.3g}"
                )
    slope = abs(float(world_slope(sc.world)))
    if axis == "slope" and slope + s >= math.pi / 2:
        raise InputError(f"slope={s:g} rad makes the member slope reach +-pi/2; use < {math.pi / 2 - slope:.3g}")
    if axis == "delay" and s > 1.0:
        raise InputError(f"delay={s:g} s must be <= 1 s")


def _check_signed(sc: Scenario, axis: str, e: float) -> None:
    """A one-parameter axis at signed relative error (or actuator gain - 1) ``e``."""
    if axis == "response" and not -1 < e <= 1:
        raise InputError(
            f"response={e:g} gives the actuator gain k = {1 + e:g}; k must be in (0, 2], so response in (-1, 1]"
        )
    if axis in SHIFT_AXES:  # any sign: double_pendulum sweeps friction through zero
        return
    if axis in FRICTION_AXES and e < -1:
        raise InputError(f"{axis}={e:g} must be >= -1 (-1 removes that friction; below, it would be negative)")
    if axis in LINK_AXES[:4] and e <= -1:
        raise InputError(f"{axis}={e:g} must be > -1 (a {e:.0%} error makes the value <= 0)")
    if axis in LINK_AXES[4:]:
        link = sc.robot.links[int(axis[-1])]
        top = float(link.com) * (1 + e)
        if not 0 < top <= float(link.length):
            raise InputError(
                f"{axis}={e:g} puts link {axis[-1]}'s COM at {top:.4g} m, off the "
                f"{float(link.length):g} m link; use {axis} in (-1, {float(link.length) / float(link.com) - 1:.3g}]"
            )


def _corner_robots(robot: Robot, row: np.ndarray, grid_design: bool) -> Robot:
    """Every corner of the model-error box at ``row`` as one batched robot (for validation)."""

    def own(axis):  # the one-parameter axis' factors: exact in the grid, +- |s| in the random design
        s = row[AXES.index(axis)]
        return (1 + s,) if grid_design else (1 - abs(s), 1 + abs(s))

    factors = []  # 6 factors: (mass, inertia, com) x 2 links, each at a corner of its box
    for quantity in ("mass", "inertia", "com"):
        s = row[AXES.index(quantity)]
        factors += [sorted({a * b for a in (1 - s, 1 + s) for b in own(f"{quantity}{k}")}) for k in range(2)]
    grid = np.array(np.meshgrid(*factors, indexing="ij")).reshape(6, -1)
    f = row[AXES.index("friction")]
    links = tuple(
        Link(
            mass=float(link.mass) * grid[0 + k],
            inertia=float(link.inertia) * grid[2 + k],
            length=np.full(grid.shape[1], float(link.length)),
            com=float(link.com) * grid[4 + k],
        )
        for k, link in enumerate(robot.links)
    )
    lowest = {a: float(getattr(robot, a)) * (1 - f) * min(own(a)) for a in FRICTION_AXES}
    return dataclasses.replace(robot, links=links, **lowest)


# --- controllers -----------------------------------------------------------------------------


def _field_record(value):
    """A controller field in a study's JSON: a gain as a number, a short array as a list, a long
    one (a plan's gains) by its shape only."""
    a = np.asarray(value)
    if a.ndim == 0:
        return float(a)
    return a.tolist() if a.size <= 64 else {"shape": list(a.shape)}


def study_controllers(sc: str | Scenario) -> dict:
    """``{kind: (controller, oscillator, feedback)}`` for a study of ``sc`` (see module doc).

    ``sc`` the name of one of the seed's experiments (:data:`~jaxbrach.SCENARIOS`): every kind, from
    the scenario's family where it is not the scenario's own. ``sc`` a :class:`Scenario` object or
    a shipped result's name: its own controller's kind only (and ``fl_exact`` beside ``fl``).
    """
    if not isinstance(sc, Scenario) and sc not in SCENARIOS:
        sc = scenario(sc)
    if isinstance(sc, Scenario):
        kind, own = controller_kind(sc.controller), (sc.controller, sc.oscillator, sc.feedback)
        return {kind: own, **({"fl_exact": own} if kind == "fl" else {})}
    named = scenario(sc)
    family = "swing-up" if sc.startswith("swing-up") else "climb"
    fl_ref, smc_ref = (SCENARIOS[r] for r in _FAMILIES[family])
    own = controller_kind(named.controller)
    fl = named if own == "fl" else fl_ref
    smc = named if own == "smc" else smc_ref
    td = (
        (named.controller, named.oscillator, named.feedback)
        if own == "td"
        else (TargetDynamics(fl.controller.lam1, fl.controller.lam2), fl.oscillator, fl.feedback)
    )
    return {
        "fl": (fl.controller, fl.oscillator, fl.feedback),
        "fl_exact": (fl.controller, fl.oscillator, fl.feedback),
        "smc": (smc.controller, smc.oscillator, smc.feedback),
        "td": td,
    }


def world_slope(world) -> float:
    """The member's slope (rad); 0 for a ladder (its rungs' tallies bin starts about the vertical)."""
    return float(world.slope) if isinstance(world, Member) else 0.0
