"""Monte-Carlo robustness studies: perturbation protocol, scores, a chunked and sharded runner.

A :class:`Study` names a scenario, the controllers to compare (``fl``, ``smc``, ``td``), a
design and its perturbation axes (:data:`AXES`). Rollout ``i`` of a study draws its
perturbation from ``jax.random.fold_in(PRNGKey(seed), i)`` (:func:`draw`, a pure function of
the key, the study and the point's sizes), so every controller sees the same draws and nothing
depends on the chunk size, the number of devices or hosts.

Designs:
    ``grid``: one axis at a time. Point 0 is the nominal study; then each axis alone at each of
        its sizes. ``n`` rollouts per point, rollout ``i`` belongs to point ``i // n``.
    ``random``: all listed axes at once, each within its size; ``n`` rollouts in one point.

Axes (``size`` s; s = 0 is the nominal scenario). "+-" axes draw uniformly within +-s in both
designs; magnitude axes use exactly s in the grid design and a uniform draw in [0, s] in the
random design:
    ``q0``       +- s*pi on theta1 and theta2 around the scenario's q0, restricted to the
                 reachable range (elbow and gripper >= 2 cm below the member, |theta2| <= 0.9 pi:
                 the first of 32 candidates inside it, else the scenario's q0); from rest.
    ``mass``, ``inertia``, ``com``: relative error +- s of each link's value, each link drawn
                 independently, in the simulated plant; the controller keeps the nominal model.
    ``friction`` relative error +- s of each of the four friction coefficients (plant only).
    ``torque``   motor limit reduced to ``u_max (1 - s)`` (needs a limited scenario).
    ``noise``    measurement noise, std s rad on q and s rad/s on dq; ``q_noise`` (rad) and
                 ``dq_noise`` (rad/s) set one of them (variances add).
    ``torque_noise`` std s N m of additive torque noise, drawn every step.
    ``delay``    sensing delay s seconds (rounded to whole steps).
    ``impulse``  a joint-velocity jump of norm s rad/s, random direction, at a random time in
                 ``Study.impulse_window`` (default the first half of the horizon).
    ``slope``    slope error +- s rad of the member.
    ``capture``  grasp capture tolerance reduced to ``capture_tol (1 - s)``.
    ``pulses``   three Gaussian elbow-torque pulses (:class:`~jaxbrach.Pulses`, external to the
                 motor) per rollout, each of amplitude uniform in ``[s/10, s]`` N m with a random
                 sign and width (std) uniform in [0.05, 0.1] s, beginning at least 1 s apart and
                 ending within the horizon (the same draw in both designs).

One-parameter axes (signed sizes s; the grid uses exactly s, which may be negative; the random
design draws uniformly within +- s): ``mass0``, ``mass1``, ``inertia0``, ``inertia1``, ``com0``,
``com1`` (relative error s of that link's value; link 0 holds at the start),
``wrist_viscous``, ``wrist_coulomb``, ``elbow_viscous``, ``elbow_coulomb`` (relative error s of
that friction coefficient; s = -1 removes it), all in the plant only; ``response``: the
actuator gain ``k = 1 + s`` of :class:`~jaxbrach.Disturbance` (first-order actuator, k in (0, 2]).

A grid study's ``counts`` may give each point its own number of rollouts (default ``n`` each).

Any of ``noise, q_noise, dq_noise, torque_noise, delay, impulse, response, pulses`` in a study makes every rollout
of it (nominal point included) use the sampled-data controller of :class:`Disturbance` (torque
computed once per 1 ms step from the measurement and held).

Controllers for a scenario (:func:`study_controllers`): the scenario's own controller serves its
own kind; the other kinds come from the reference scenario of its family, each with that
scenario's oscillator schedule: climbing (``climb-*``) uses ``climb-fl`` for ``fl`` and
``climb-smc`` for ``smc``; swing-up uses ``swing-up-fl`` and ``swing-up-smc``. ``td`` is the
target-dynamics baseline with the ``fl`` gains. ``fl_exact`` (not in the default comparison) is
FL computing with the perturbed plant's exact model: an oracle that shows how much of FL's loss
under model error comes from the error itself rather than from the changed plant. Plant, start, world, motor limit, horizon and
stride target are the study's scenario's for all of them. A study of a :class:`Scenario` object
(e.g. a parameter file) runs its own controller, oscillator and stride feedback only.

:func:`draw_batch` and :func:`apply_draw` give the same draws and parameters to other code (a
tuner scoring candidates on the study's perturbations).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys
import time
from typing import NamedTuple

import jax
import jax.extend.core
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import PartitionSpec

from . import _dynamics as dyn
from ._body import body_of
from ._controllers import TargetDynamics, controller_kind
from ._disturbance import Disturbance, Pulses
from ._errors import InputError
from ._robot import Link, Robot, validate_robot
from ._params_file import canonical, document
from ._rollout import (FAILURES, RUNNING, SimConfig, SimParams, at_fixed_point, elbow_peak, initial_state, step,
                       summarize)
from ._scenarios import SCENARIOS, Scenario, scenario
from ._world import Member

# --- axes ------------------------------------------------------------------------------------

AXES = (
    "q0", "mass", "inertia", "com", "friction", "torque", "noise", "q_noise", "dq_noise",
    "torque_noise", "delay", "impulse", "slope", "capture",
    "mass0", "mass1", "inertia0", "inertia1", "com0", "com1",
    "wrist_viscous", "wrist_coulomb", "elbow_viscous", "elbow_coulomb", "response", "pulses",
)  # fixed order: axis k draws from fold_in(rollout key, k) whatever else the study perturbs
LINK_AXES = ("mass0", "mass1", "inertia0", "inertia1", "com0", "com1")
FRICTION_AXES = ("wrist_viscous", "wrist_coulomb", "elbow_viscous", "elbow_coulomb")  # Robot's field names
TAIL_STREAM = 1  # a tail's factors come from its axis' stream folded with this, so the links' stay unchanged
_SIGNED_AXES = LINK_AXES + FRICTION_AXES + ("response",)
_MODEL_AXES = ("mass", "inertia", "com", "friction") + LINK_AXES + FRICTION_AXES
_DISTURBANCE_AXES = ("noise", "q_noise", "dq_noise", "torque_noise", "delay", "impulse", "response", "pulses")
_MAGNITUDE_AXES = ("torque", "noise", "q_noise", "dq_noise", "torque_noise", "delay", "impulse", "capture")
_UNITS = {
    "q0": "of the range", "mass": "relative", "inertia": "relative", "com": "relative",
    "friction": "relative", "torque": "relative", "noise": "rad, rad/s", "q_noise": "rad",
    "dq_noise": "rad/s", "torque_noise": "N m", "delay": "s", "impulse": "rad/s",
    "slope": "rad", "capture": "relative", **{a: "relative, signed" for a in LINK_AXES + FRICTION_AXES},
    "response": "actuator gain - 1", "pulses": "N m",
}
PULSES = 3  # torque pulses per rollout on the pulses axis
PULSE_WIDTH = (0.05, 0.1)  # s, range of each pulse's std
PULSE_GAP = 1.0  # s, least time between two pulses' starts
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
        target_strides: grasps that make a success (default: the scenario's).
        impulse_window: s, ``(t0, t1)`` of the impulse time (default ``(0, duration/2)``).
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
    counts: tuple | None = None

    def __post_init__(self):
        if self.controllers is None:  # the default comparison: every kind the scenario offers
            own = isinstance(self.scenario, Scenario)
            object.__setattr__(self, "controllers", (controller_kind(self.scenario.controller),) if own else CONTROLLERS)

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
            target_strides=base.target_strides if self.target_strides is None else int(self.target_strides),
            max_strides=None,
            output="summary",
            max_delay_steps=self._delay_buffer(),
        )

    def _delay_buffer(self) -> int:
        dt = self.base.config.dt
        largest = max([s for a, sizes in self.axes if a == "delay" for s in sizes], default=0.0)
        return int(round(largest / dt)) + 1 if largest > 0 else 0  # +1: the current sample too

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

    def validate(self) -> "Study":
        validate_study(self)
        return self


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
            raise InputError(f"{design} axes item {part!r} must look like axis=size" + ("[/size...]" if design == "grid" else ""))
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


def _integer(name, value, low, high=None):
    ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
    if not ok or value < low or (high is not None and value >= high):
        span = f"in [{low}, {high})" if high is not None else f">= {low}"
        raise InputError(f"{name}={value!r} must be an integer {span}")
    return int(value)


def validate_study(study: Study) -> None:
    """Check a study eagerly (nothing is compiled); raise :class:`InputError` on the first fault."""
    if not isinstance(study.scenario, (str, Scenario)):
        raise InputError(f"scenario must be a scenario name or a jaxbrach.Scenario, not {type(study.scenario).__name__}")
    sc = study.base  # an unknown name raises with the list of names
    if isinstance(study.scenario, Scenario):
        sc.validate()
    if not isinstance(sc.world, Member):
        raise InputError(f"scenario {sc.name}: studies perturb a member; its world is a {type(sc.world).__name__}")
    _integer("n", study.n, 1)
    _integer("seed", study.seed, 0, 2**32)
    if study.design not in ("grid", "random"):
        raise InputError(f"design={study.design!r} is not one of: grid, random")
    ctrls = tuple(study.controllers)
    offered = study_controllers(study.scenario)
    kinds = KINDS + tuple(k for k in offered if k not in KINDS)  # a file's own registered kind too
    if not ctrls or len(set(ctrls)) != len(ctrls) or any(c not in kinds for c in ctrls):
        raise InputError(f"controllers={','.join(ctrls) or '(none)'} must be distinct names from: {', '.join(kinds)}")
    if any(c not in offered for c in ctrls):
        raise InputError(f"controllers={','.join(ctrls)}: scenario {sc.name}, given as a Scenario (or parameter file), "
                         f"has a {type(sc.controller).__name__} controller; a study of it runs that controller only: "
                         f"{', '.join(offered)}")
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
            _integer(f"counts[{p}]", c, 0)
        if sum(study.counts) < 1:
            raise InputError("counts must add up to at least one rollout")
    for p, row in enumerate(study.sizes_table()):
        if any(row[AXES.index(a)] != 0 for a in _MODEL_AXES):
            validate_robot(_corner_robots(sc.robot, row, study.design == "grid"), f"plant at {study.points[p][0]} (worst case)")


def _check_size(study: Study, axis: str, s) -> None:
    sc = study.base
    signed = axis in _SIGNED_AXES and study.design == "grid"
    if not isinstance(s, (int, float, np.floating, np.integer)) or not math.isfinite(s) or (s < 0 and not signed):
        raise InputError(f"{axis}={s!r} must be a finite size{'' if signed else ' >= 0'} ({_UNITS[axis]})")
    if axis in _SIGNED_AXES:
        for e in (s,) if study.design == "grid" else (-s, s):
            _check_signed(sc, axis, e)
        return
    if axis == "pulses":
        span = (PULSES - 1) * PULSE_GAP + 6 * PULSE_WIDTH[1]
        if study.config.duration < span:
            raise InputError(f"pulses={s:g}: {PULSES} pulses {PULSE_GAP:g} s apart need a horizon of at least "
                             f"{span:g} s, not {study.config.duration:g} s")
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
    slope = abs(float(sc.world.slope))
    if axis == "slope" and slope + s >= math.pi / 2:
        raise InputError(f"slope={s:g} rad makes the member slope reach +-pi/2; use < {math.pi / 2 - slope:.3g}")
    if axis == "delay" and s > 1.0:
        raise InputError(f"delay={s:g} s must be <= 1 s")


def _check_signed(sc: Scenario, axis: str, e: float) -> None:
    """A one-parameter axis at signed relative error (or actuator gain - 1) ``e``."""
    if axis == "response" and not -1 < e <= 1:
        raise InputError(f"response={e:g} gives the actuator gain k = {1 + e:g}; k must be in (0, 2], so response in (-1, 1]")
    if axis in FRICTION_AXES and e < -1:
        raise InputError(f"{axis}={e:g} must be >= -1 (-1 removes that friction; below, it would be negative)")
    if axis in LINK_AXES[:4] and e <= -1:
        raise InputError(f"{axis}={e:g} must be > -1 (a {e:.0%} error makes the value <= 0)")
    if axis in LINK_AXES[4:]:
        link = sc.robot.links[int(axis[-1])]
        top = float(link.com) * (1 + e)
        if not 0 < top <= float(link.length):
            raise InputError(f"{axis}={e:g} puts link {axis[-1]}'s COM at {top:.4g} m, off the "
                             f"{float(link.length):g} m link; use {axis} in (-1, {float(link.length) / float(link.com) - 1:.3g}]")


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

    ``sc`` a name: every kind, from the scenario's family where it is not the scenario's own.
    ``sc`` a :class:`Scenario` object: its own controller's kind only (and ``fl_exact`` beside ``fl``).
    """
    if isinstance(sc, Scenario):
        kind, own = controller_kind(sc.controller), (sc.controller, sc.oscillator, sc.feedback)
        return {kind: own, **({"fl_exact": own} if kind == "fl" else {})}
    named = scenario(sc)
    family = "climb" if sc.startswith("climb") else "swing-up"
    fl_ref, smc_ref = (SCENARIOS[r] for r in _FAMILIES[family])
    fl = named if controller_kind(named.controller) == "fl" else fl_ref
    smc = named if controller_kind(named.controller) == "smc" else smc_ref
    td = TargetDynamics(fl.controller.lam1, fl.controller.lam2)
    return {"fl": (fl.controller, fl.oscillator, fl.feedback), "fl_exact": (fl.controller, fl.oscillator, fl.feedback),
            "smc": (smc.controller, smc.oscillator, smc.feedback), "td": (td, fl.oscillator, fl.feedback)}


# --- perturbation protocol -------------------------------------------------------------------


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Draw:
    """One rollout's perturbation: start (rad, from rest), plant, motor limit, world, disturbance.

    Attributes:
        q0: (n,) rad, start configuration (from rest; n = 3 with a tail).
        robot: the perturbed plant.
        u_max: N m, motor limit.
        world: the perturbed member.
        disturbance: noise, delay and impulse (``None`` unless a disturbance axis is active).
        tail_u_max: N m, the tail motor's limit (``None`` without a tail).
        model_error: static: a model axis (mass, inertia, com, friction) is active, so a
            model-based controller computes with the nominal robot, not the plant.
    """

    q0: jax.Array
    robot: Robot
    u_max: jax.Array
    world: Member
    disturbance: Disturbance | None
    model_error: bool = dataclasses.field(default=False, metadata=dict(static=True))
    tail_u_max: jax.Array | None = None


def rollout_key(seed: int, index):
    """The PRNG key of rollout ``index`` (global, over the whole study)."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), index)


def draw(study: Study, key, sizes) -> Draw:
    """The perturbation of one rollout: a pure function of its key and its point's ``sizes``.

    ``sizes``: (len(AXES),) sizes of every axis at the rollout's point. Traceable (vmap it).
    """
    sc = study.base
    config = study.config
    grid = study.design == "grid"
    dtype = jnp.result_type(float)
    active = study.active

    def size(axis):
        return sizes[AXES.index(axis)].astype(dtype)

    def uniform(axis, shape, stream=None):  # stream: a further stream of the axis (the tail's)
        k = jax.random.fold_in(key, AXES.index(axis))
        return jax.random.uniform(k if stream is None else jax.random.fold_in(k, stream), shape, dtype)

    def magnitude(axis, extra=0, stream=None):
        u = uniform(axis, (1 + extra,), stream)
        return (size(axis) if grid else size(axis) * u[0]), u[1:]

    # an axis the study does not perturb (size 0 at every point) gives exactly the factor 1 or
    # the offset 0 its draw would: written as constants, they do not depend on the rollout, so
    # the runner keeps what they make unbatched, shared by all lanes (as bench's shared params)
    def spread(axis, shape, stream=None):
        if axis not in active:
            return jnp.ones(shape, dtype)
        return 1.0 + size(axis) * (2.0 * uniform(axis, shape, stream) - 1.0)

    def signed(axis):
        if axis not in active:
            return jnp.zeros((), dtype)
        return size(axis) if grid else size(axis) * (2.0 * uniform(axis, ()) - 1.0)

    def factors(shared, own):  # the shared axis' factors times each one-parameter axis' own
        return spread(shared, (len(own),)) * (1.0 + jnp.stack([signed(a) for a in own]))

    nominal = sc.robot
    fm, fi, fc = (factors(q, (f"{q}0", f"{q}1")) for q in ("mass", "inertia", "com"))
    ff = factors("friction", FRICTION_AXES)
    links = tuple(
        Link(mass=link.mass * fm[k], inertia=link.inertia * fi[k], length=jnp.asarray(link.length, dtype),
             com=link.com * fc[k])
        for k, link in enumerate(nominal.links)
    )
    robot = dataclasses.replace(
        nominal,
        links=links,
        wrist_viscous=nominal.wrist_viscous * ff[0],
        wrist_coulomb=nominal.wrist_coulomb * ff[1],
        elbow_viscous=nominal.elbow_viscous * ff[2],
        elbow_coulomb=nominal.elbow_coulomb * ff[3],
    )
    tail_u_max = None
    if nominal.tail is not None:  # the tail's mass, inertia, friction and motor limit, from streams of their own
        fm, fi, ff = (spread(a, shape, TAIL_STREAM) for a, shape in (("mass", ()), ("inertia", ()), ("friction", (2,))))
        # its centre of mass stays where it is: a tip mass has no room beyond its tip
        robot = dataclasses.replace(
            robot, tail=dataclasses.replace(nominal.tail, mass=nominal.tail.mass * fm, inertia=nominal.tail.inertia * fi),
            tail_viscous=nominal.tail_viscous * ff[0], tail_coulomb=nominal.tail_coulomb * ff[1])
        tail_u_max = jnp.asarray(sc.tail_u_max, dtype)
        if "torque" in active:
            tail_u_max = tail_u_max * (1.0 - magnitude("torque", stream=TAIL_STREAM)[0])
    robot = jax.tree.map(lambda x: jnp.asarray(x, dtype), robot)

    u_max = jnp.asarray(sc.u_max, dtype)
    if "torque" in active:
        u_max = u_max * (1.0 - magnitude("torque")[0])
    base_world = sc.world
    slope, capture_tol = jnp.asarray(base_world.slope, dtype), jnp.asarray(base_world.capture_tol, dtype)
    if "slope" in active:
        slope = slope + size("slope") * (2.0 * uniform("slope", ()) - 1.0)
    if "capture" in active:
        capture_tol = capture_tol * (1.0 - magnitude("capture")[0])
    world = Member(
        slope=slope,
        capture_tol=capture_tol,
        min_stride=jnp.asarray(base_world.min_stride, dtype),
        start=jnp.asarray(base_world.start, dtype),
    )
    q0 = _start(study, world, size("q0"), uniform("q0", (Q0_CANDIDATES, 2)))

    disturbance = None
    if study.active & set(_DISTURBANCE_AXES):
        noise, _ = magnitude("noise")
        qn, _ = magnitude("q_noise")
        dqn, _ = magnitude("dq_noise")
        tau_std, _ = magnitude("torque_noise")
        steps = jnp.round(size("delay") / config.dt)
        delay = steps if grid else jnp.floor(uniform("delay", ()) * (steps + 1.0))
        strength, (u_dir, u_time) = magnitude("impulse", 2)
        t0, t1 = study.impulse_window or (0.0, 0.5 * config.duration)
        angle = 2.0 * jnp.pi * u_dir
        disturbance = Disturbance(
            key=jax.random.fold_in(key, len(AXES)),
            q_std=jnp.sqrt(noise**2 + qn**2),
            dq_std=jnp.sqrt(noise**2 + dqn**2),
            tau_std=tau_std,
            delay_steps=jnp.minimum(delay, steps).astype(jnp.int32),
            impulse_time=jnp.where(strength > 0, t0 + (t1 - t0) * u_time, jnp.inf),
            impulse_dq=strength * jnp.stack([jnp.cos(angle), jnp.sin(angle)]),
            response=1.0 + signed("response") if "response" in study.active else None,
            pulses=_pulses(size("pulses"), uniform("pulses", (PULSES, 4)), config.duration)
            if "pulses" in study.active else None,
        )
    return Draw(q0=q0, robot=robot, u_max=u_max, world=world, disturbance=disturbance,
                model_error=bool(study.active & set(_MODEL_AXES)), tail_u_max=tail_u_max)


def _pulses(s, u, duration: float) -> Pulses:
    """:data:`PULSES` pulses of largest amplitude ``s`` (N m) from uniforms ``u`` (PULSES, 4).

    Starts: sorted uniforms over the slack the gaps and the last pulse's length leave, plus
    ``j`` gaps, so they are ``PULSE_GAP`` apart and every pulse ends within ``duration``.
    """
    lo, hi = PULSE_WIDTH
    slack = duration - (PULSES - 1) * PULSE_GAP - 6.0 * hi
    sign = jnp.where(u[:, 2] < 0.5, -1.0, 1.0)
    return Pulses(start=jnp.sort(u[:, 3]) * slack + PULSE_GAP * jnp.arange(PULSES, dtype=u.dtype),
                  width=lo + (hi - lo) * u[:, 0], amplitude=sign * s * (0.1 + 0.9 * u[:, 1]))


def _start(study: Study, world: Member, s, u) -> jax.Array:
    """First reachable candidate of ``q0 + s pi (2u - 1)`` (u: (C, 2)), else the scenario's q0.

    The arm's angles are perturbed; a tail's angle keeps the scenario's value (and its tip,
    like the elbow and the gripper, must start below the member)."""
    sc = study.base
    nominal_q0 = jnp.asarray(sc.q0, u.dtype)
    shift = s * jnp.pi * (2.0 * u - 1.0)
    shift = jnp.pad(shift, ((0, 0), (0, nominal_q0.shape[-1] - shift.shape[-1])))
    candidates = dyn.wrap_angle(nominal_q0 + shift)
    body = body_of(sc.robot)
    c = body.chain(sc.robot, 0)
    pts = jax.vmap(lambda q: body.points(c, q))(candidates)
    below = jax.vmap(lambda p: functools.reduce(
        jnp.logical_and, [world.height(x) <= -Q0_MARGIN for x in (p.elbow, p.gripper, *body.strikers(p))]))(pts)
    ok = below & (jnp.abs(candidates[:, 1]) <= Q2_LIMIT)
    return jnp.where(jnp.any(ok), candidates[jnp.argmax(ok)], nominal_q0)


def draws(study: Study, indices) -> Draw:
    """The perturbations of global rollouts ``indices`` (shape (B,)), batched (for inspection)."""
    validate_study(study)
    return _validated_draws(study, indices)


def draw_batch(scenario: str | Scenario, axes: tuple, n: int, seed: int) -> Draw:
    """Draws ``0 .. n-1`` of ``Study(scenario=scenario, design="random", axes=axes, n=n, seed=seed)``.

    Every leaf has a leading axis ``n``; draw ``i`` is the one the study's rollout ``i`` runs
    (:func:`draw` of the same key and sizes, the same compiled function as :func:`draws`).
    ``axes`` as :func:`parse_axes` gives them (``()``: the nominal scenario). Validated eagerly
    (:class:`InputError`). Score a candidate ``params`` on them with :func:`apply_draw`::

        jax.vmap(lambda d: rollout(config, apply_draw(params, d), d.q0))(draw_batch(sc, axes, n, seed))
    """
    study = Study(scenario=scenario, design="random", axes=axes, n=n, seed=seed)
    validate_study(study)
    return _validated_draws(study, np.arange(study.n))


def _validated_draws(study: Study, indices) -> Draw:
    table = jnp.asarray(study.sizes_table())
    indices = jnp.asarray(indices, jnp.int32)
    return _draws(dataclasses.replace(study, controllers=()), table, indices)  # draws ignore the controllers


@functools.partial(jax.jit, static_argnums=0)
def _draws(study: Study, table, indices):
    point = _point_of(study, indices)
    return jax.vmap(lambda i, p: draw(study, rollout_key(study.seed, i), table[p]))(indices, point)


def _point_of(study: Study, indices):
    if study.design == "random":
        return 0 * indices
    if study.counts is not None:
        ends = jnp.asarray(np.cumsum(study.counts), jnp.asarray(indices).dtype)
        return jnp.minimum(jnp.searchsorted(ends, indices, side="right"), len(study.points) - 1)
    return jnp.minimum(indices // study.n, len(study.points) - 1)


def apply_draw(params: SimParams, d: Draw) -> SimParams:
    """``params`` on draw ``d``: the drawn plant, world, motor limits and disturbance.

    With model error in the draw (``d.model_error``) a controller that uses a model (FL, TD)
    computes with the nominal robot ``params.robot``; otherwise ``params.model`` is kept.
    Controller, oscillator and feedback are ``params``' own. Traceable: ``vmap`` it over a
    batch of draws, and ``params`` may hold tracers (gains being differentiated).
    """
    with_model = d.model_error and params.controller.uses_model
    return dataclasses.replace(params, robot=d.robot, world=d.world, u_max=d.u_max, disturbance=d.disturbance,
                               model=params.robot if with_model else params.model,
                               tail_u_max=params.tail_u_max if d.tail_u_max is None else d.tail_u_max)


def sim_params(study: Study, kind: str, d: Draw) -> SimParams:
    """The :class:`SimParams` of controller ``kind`` on draw ``d`` (:func:`apply_draw` of the nominal ones).

    FL and TD compute with the nominal model; ``fl_exact`` with the perturbed plant itself, which
    separates what the model error costs from what the changed plant costs.
    """
    ctrl, osc, feedback = study_controllers(study.scenario)[kind]
    nominal = dataclasses.replace(study.base.params(), controller=ctrl, oscillator=osc, feedback=feedback)
    params = apply_draw(nominal, d)
    return dataclasses.replace(params, model=None) if kind == "fl_exact" else params


# --- runner ----------------------------------------------------------------------------------


class Record(NamedTuple):
    """Per-rollout outcome returned by the device (batched)."""

    success: jax.Array
    failure: jax.Array
    strides: jax.Array
    end_time: jax.Array  # s
    first_grasp: jax.Array  # s, nan without a grasp
    peak_torque: jax.Array  # N m, the elbow's
    stride_lengths: jax.Array  # (K,) m
    q0: jax.Array  # (n,) rad
    steps: jax.Array  # steps simulated (fewer than end_time / dt for a rollout ended at a fixed point)
    settled: jax.Array  # bool, ended early at an exact fixed point (see jaxbrach._rollout.at_fixed_point)


def _record(config, params, s, q0, settled) -> Record:
    sm = summarize(config, params, s)
    return Record(sm.success, sm.failure, sm.strides, sm.end_time, sm.grasp_times[0], elbow_peak(sm.max_abs_torque),
                  sm.stride_lengths, q0, s.step, settled)


def _select(mask, a, b):
    return jax.tree.map(lambda x, y: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)), x, y), a, b)


def _rollout_dependent(study: Study, table) -> list[bool]:
    """Per leaf of :func:`draw`'s result: whether it depends on the rollout's key or sizes."""
    closed = jax.make_jaxpr(lambda k, z: draw(study, k, z))(rollout_key(study.seed, 0), table[0])
    jaxpr = closed.jaxpr
    dependent = set(jaxpr.invars)
    for eqn in jaxpr.eqns:
        if any(not isinstance(x, jax.extend.core.Literal) and x in dependent for x in eqn.invars):
            dependent.update(eqn.outvars)
    return [not isinstance(x, jax.extend.core.Literal) and x in dependent for x in jaxpr.outvars]


def _pool(study: Study, kind: str, table, base, local: int, lanes: int, block: int):
    """Run global rollouts ``base + [0, local)`` through ``lanes`` vmapped lanes.

    A lane whose rollout has ended (success, failure or horizon) is refilled with the next
    rollout after each block of ``block`` steps, so lanes stay busy whatever the spread of
    rollout lengths; the scan stops when every rollout has ended. A rollout whose last step of a
    block reached an exact fixed point (:func:`~jaxbrach._rollout.at_fixed_point`, only without
    a disturbance) has ended too: its record is the one the horizon would give.
    """
    config = study.config
    # leaves of a draw that depend on the rollout (its key or point) are carried per lane; the
    # others (axes the study does not perturb) are shared constants, as bench's params are, so
    # the step does not recompute per lane what is the same for all (e.g. the plant's model
    # terms' constant parts when no model axis is active)
    first = draw(study, rollout_key(study.seed, 0), table[0])
    shared, treedef = jax.tree.flatten(first)
    varies = _rollout_dependent(study, table)

    def merge(v):  # per-lane leaves (in a vmap: one lane's) + shared ones -> a Draw
        it = iter(v)
        return jax.tree.unflatten(treedef, [next(it) if var else c for c, var in zip(shared, varies)])

    def params_of(v):
        return sim_params(study, kind, merge(v))

    def start(pos):
        index = base + pos

        def one(i, p):
            d = draw(study, rollout_key(study.seed, i), table[p])
            v = [x for x, var in zip(jax.tree.leaves(d), varies) if var]
            return v, initial_state(config, params_of(v), d.q0, jnp.zeros_like(d.q0))

        return jax.vmap(one)(index, _point_of(study, index))

    def records(v, state, settled):
        return jax.vmap(lambda vv, s, f: _record(config, params_of(vv), s, merge(vv).q0, f))(v, state, settled)

    def ended(s):
        return (s.status != RUNNING) | (s.step >= config.n_steps)

    def advance(d, s):
        return jax.vmap(lambda dd, x: step(config, params_of(dd), x))(d, s)

    # without a disturbance the step is autonomous wherever the oscillator is zero: a rollout at
    # an exact fixed point there ends now with the summary it would have at the horizon
    autonomous = first.disturbance is None

    d, state = start(jnp.arange(lanes, dtype=jnp.int32))
    no = jnp.zeros(lanes, bool)
    out = jax.tree.map(lambda x: jnp.zeros((local,) + x.shape[1:], x.dtype), records(d, state, no))
    carry = (d, state, jnp.arange(lanes, dtype=jnp.int32), jnp.int32(lanes), out)

    def cond(c):
        return jnp.any(c[2] >= 0)

    def body(c):
        d, state, pos, next_pos, out = c

        def inner(s, _):
            return advance(d, s), None

        state, _ = jax.lax.scan(inner, state, None, length=block - 1)
        before, state = state, advance(d, state)
        settled = jax.vmap(at_fixed_point)(before, state) if autonomous else no
        done = (pos >= 0) & (jax.vmap(ended)(state) | settled)
        where = jnp.where(done, pos, local)
        out = jax.tree.map(lambda o, r: o.at[where].set(r, mode="drop"), out, records(d, state, settled))
        new_pos = next_pos + jnp.cumsum(done, dtype=jnp.int32) - 1
        take = done & (new_pos < local)
        fresh = jax.lax.cond(jnp.any(take), lambda: start(jnp.where(take, new_pos, 0)), lambda: (d, state))
        d, state = _select(take, fresh, (d, state))
        pos = jnp.where(done, jnp.where(take, new_pos, -1), pos)
        next_pos = jnp.minimum(next_pos + jnp.sum(done, dtype=jnp.int32), local)
        return d, state, pos, next_pos, out

    return jax.lax.while_loop(cond, body, carry)[4]


_RUNNERS: dict = {}
_TRACED = ("robot", "world", "u_max", "q0")  # the scenario's numbers a rollout reads, besides the controller's


def _inputs(study: Study, kind: str) -> dict:
    """The numbers of ``study``'s scenario that controller ``kind``'s rollouts read, as a pytree.

    The runner takes them as arguments, not constants, so studies that differ only in numbers
    (the parameter files of a tuning sweep: gains, schedules, slopes) share one compile."""
    controller, oscillator, feedback = study_controllers(study.scenario)[kind]
    numbers = {name: getattr(study.base, name) for name in _TRACED}
    return jax.tree.map(np.asarray, numbers | {"controller": controller, "oscillator": oscillator, "feedback": feedback})


def _with_inputs(study: Study, inputs: dict) -> Study:
    """``study`` on a scenario object carrying ``inputs`` (tracers inside the runner)."""
    return dataclasses.replace(study, scenario=study.base.replace(**inputs))


def _runner(study: Study, kind: str, devices: tuple, local: int, lanes: int, block: int, shared: bool = False):
    """``run(table, start) -> Record`` of ``lanes`` x ``block`` pools of ``local`` rollouts per
    device. Compiled once per study, the scenario's numbers constants; with ``shared``, once per
    study *structure*, the numbers arguments (one compile for many same-shaped files, at about
    15 % more time per rollout-step: measured on climb-fl, 20 000 rollouts, ±25 % mass)."""
    inputs = _inputs(study, kind)
    leaves, tree = jax.tree.flatten(inputs)
    if shared:
        others = tuple(getattr(study, f.name) for f in dataclasses.fields(study) if f.name != "scenario")
        key = (others, study.config, tree, tuple((x.shape, x.dtype.str) for x in leaves))
    else:
        key = (study,)
    key += (kind, devices, local, lanes, block)
    if key not in _RUNNERS:
        mesh = jax.sharding.Mesh(np.asarray(devices), ("batch",))

        def per_device(table, start, numbers):
            base = start + jax.lax.axis_index("batch").astype(jnp.int32) * local
            return _pool(_with_inputs(study, numbers) if shared else study, kind, table, base, local, lanes, block)

        # no collective inside: each device runs its slice to the end on its own
        fn = jax.jit(jax.shard_map(per_device, mesh=mesh, in_specs=(PartitionSpec(), PartitionSpec(), PartitionSpec()),
                                   out_specs=PartitionSpec("batch"), check_vma=False))

        def gathered(table, start, numbers):
            out = fn(table, start, numbers)
            if jax.process_count() > 1:  # the other hosts' slices
                out = multihost_utils.process_allgather(out, tiled=True)
            return jax.device_get(out)

        _RUNNERS[key] = gathered
    compiled = _RUNNERS[key]
    return lambda table, start: compiled(table, start, inputs)


# --- scores ----------------------------------------------------------------------------------


def wilson(successes, n, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (default 95 %); ``(0, 1)`` for ``n = 0``."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # rounding can put a bound a few ulps past p at 0 or n successes: the interval holds p
    return max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half))


_FIXED = 1_000_000  # sums are kept as integers of 1e-6 units, so they do not depend on order
Q0_BINS = 24


@dataclasses.dataclass
class Tally:
    """Exact running statistics of one (controller, point): integer counts and fixed-point sums.

    Histograms: first-grasp time over [0, duration] s, stride length over [0, 1] m, peak torque
    over [0, 2 u_max] (or [0, 20]) N m, 40 bins each (values beyond go to the last bin); the map
    of starts over theta1 in [phi - pi/2, phi + pi/2], theta2 in [-pi, pi] rad.
    """

    strides_target: int
    duration: float
    torque_top: float
    slope: float
    n: int = 0
    successes: int = 0
    failures: np.ndarray = None
    strides: np.ndarray = None
    grasp_hist: np.ndarray = None
    length_hist: np.ndarray = None
    torque_hist: np.ndarray = None
    q0_tries: np.ndarray = None
    q0_wins: np.ndarray = None
    sums: dict = None
    counts: dict = None
    peak_max: float = 0.0

    BINS = 40

    def __post_init__(self):
        z = np.zeros
        self.failures = z(len(FAILURES), np.int64)
        self.strides = z(self.strides_target + 1, np.int64)
        self.grasp_hist, self.length_hist, self.torque_hist = (z(self.BINS, np.int64) for _ in range(3))
        self.q0_tries, self.q0_wins = z((Q0_BINS, Q0_BINS), np.int64), z((Q0_BINS, Q0_BINS), np.int64)
        self.sums = {"first_grasp": 0, "stride_length": 0, "peak_torque": 0}
        self.counts = {"first_grasp": 0, "stride_length": 0, "peak_torque": 0}

    def edges(self, what: str) -> np.ndarray:
        top = {"first_grasp": self.duration, "stride_length": 1.0, "peak_torque": self.torque_top}[what]
        return np.linspace(0.0, top, self.BINS + 1)

    def q0_edges(self):
        return (np.linspace(self.slope - np.pi / 2, self.slope + np.pi / 2, Q0_BINS + 1),
                np.linspace(-np.pi, np.pi, Q0_BINS + 1))

    def _hist(self, what, values):
        values = values[np.isfinite(values)]
        edges = self.edges(what)
        idx = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, self.BINS - 1)
        self.sums[what] += int(np.sum(np.rint(values.astype(np.float64) * _FIXED).astype(np.int64)))
        self.counts[what] += int(values.size)
        return np.bincount(idx, minlength=self.BINS)

    def add(self, r: dict) -> None:
        """Add a batch of records (numpy arrays, leading axis the rollouts)."""
        success = r["success"].astype(bool)
        self.n += int(success.size)
        self.successes += int(success.sum())
        self.failures += np.bincount(r["failure"], minlength=len(FAILURES))
        self.strides += np.bincount(np.minimum(r["strides"], self.strides_target), minlength=self.strides_target + 1)
        self.grasp_hist += self._hist("first_grasp", r["first_grasp"])
        self.length_hist += self._hist("stride_length", r["stride_lengths"].ravel())
        self.torque_hist += self._hist("peak_torque", r["peak_torque"])
        if success.size:
            self.peak_max = max(self.peak_max, float(np.max(r["peak_torque"])))
        e1, e2 = self.q0_edges()
        i = np.clip(np.searchsorted(e1, r["q0"][:, 0], side="right") - 1, 0, Q0_BINS - 1)
        j = np.clip(np.searchsorted(e2, r["q0"][:, 1], side="right") - 1, 0, Q0_BINS - 1)
        np.add.at(self.q0_tries, (i, j), 1)
        np.add.at(self.q0_wins, (i, j), success.astype(np.int64))

    def mean(self, what):
        c = self.counts[what]
        return self.sums[what] / _FIXED / c if c else None

    def stats(self, *, q0_map: bool = False) -> dict:
        low, high = wilson(self.successes, self.n)
        out = {
            "n": self.n,
            "successes": self.successes,
            "rate": self.successes / self.n if self.n else None,
            "ci_low": low,
            "ci_high": high,
            "failures": {name: int(c) for name, c in zip(FAILURES, self.failures) if name != "none"},
            "strides_made": [int(c) for c in self.strides],
            "first_grasp_s": self._dist("first_grasp", self.grasp_hist),
            "stride_length_m": self._dist("stride_length", self.length_hist),
            "peak_torque_Nm": dict(self._dist("peak_torque", self.torque_hist), max=self.peak_max),
        }
        if q0_map:
            e1, e2 = self.q0_edges()
            out["q0_map"] = {"theta1_edges": e1.tolist(), "theta2_edges": e2.tolist(),
                             "tries": self.q0_tries.tolist(), "successes": self.q0_wins.tolist()}
        return out

    def _dist(self, what, hist):
        return {"count": self.counts[what], "mean": self.mean(what), "edges": self.edges(what).tolist(),
                "hist": [int(c) for c in hist]}


@dataclasses.dataclass
class StudyResult:
    """Statistics per controller and point, and how the run went (``run``: varies between runs).

    ``results()["paired"][point]`` counts the draws by the set of controllers that succeeded on
    them (``"fl,smc"``: FL and SMC succeeded, TD failed; ``"none"``: all failed). ``study`` is
    the study that ran: a nominal one asked for with ``n`` rollouts ran with ``n = 1``, and
    ``n_requested`` holds the ``n`` asked for (JSON: ``study.n_requested``); else ``None``.
    """

    study: Study
    tallies: dict  # kind -> list[Tally], one per point
    paired: list  # per point: {"fl,smc": count, ...}, which controllers succeeded on each draw
    run: dict
    n_requested: int | None = None

    def results(self) -> dict:
        q0_map = "q0" in self.study.active
        out = {
            kind: {
                label: dict(axis=axis, size=size, **t.stats(q0_map=q0_map))
                for (label, axis, size), t in zip(self.study.points, tallies)
            }
            for kind, tallies in self.tallies.items()
        }
        out["paired"] = {label: dict(sorted(c.items())) for (label, _, _), c in zip(self.study.points, self.paired)}
        return out

    def to_json(self) -> dict:
        """The JSON document; ``study.params`` is the scenario's parameter document when it was given as an object."""
        s = self.study
        ctrls = study_controllers(s.scenario)
        study = {
            "scenario": s.base.name, "n": s.n, "seed": s.seed, "design": s.design,
            "axes": {a: list(sizes) for a, sizes in s.axes}, "controllers": list(s.controllers),
            **({"counts": list(s.counts)} if s.counts is not None else {}),
            "duration_s": s.config.duration, "dt_s": s.config.dt, "target_strides": s.config.target_strides,
            "controller_params": {k: {"type": type(ctrls[k][0]).__name__,
                                      **{f.name: _field_record(getattr(ctrls[k][0], f.name))
                                         for f in dataclasses.fields(ctrls[k][0])},
                                      "alpha0": np.asarray(ctrls[k][1].alpha0).tolist(),
                                      "nu0": np.asarray(ctrls[k][1].nu0).tolist(),
                                      "omega": np.asarray(ctrls[k][1].omega).tolist()}
                                  for k in s.controllers},
        }
        if self.n_requested is not None:
            study["n_requested"] = self.n_requested
        if isinstance(s.scenario, Scenario):
            study["params"] = document(s.scenario)
        return {"study": study, "results": self.results(), "run": self.run}


def _progress(label: str, done: int, total: int, t0: float, stream) -> None:
    if stream is None:
        return
    frac = done / total
    rate = done / max(time.perf_counter() - t0, 1e-9)
    eta = (total - done) / rate if rate > 0 else float("inf")
    bar = "#" * int(30 * frac)
    stream.write(f"\r{label:>4} [{bar:<30}] {done}/{total} rollouts, {rate:,.0f}/s, ETA {eta:,.0f} s ")
    if done >= total:
        stream.write("\n")
    stream.flush()


def run_study(study: Study, *, chunk: int = 8192, lanes: int = 512, block: int = 100,
              devices=None, progress=True, share_compile: bool = False) -> StudyResult:
    """Run every controller of ``study`` on the same draws; return the exact statistics.

    A study without a perturbation (no axis of size > 0) runs its nominal rollout once per
    controller, since all ``n`` would be the same: the result reports ``n = 1`` (and its Wilson
    interval), with the ``n`` asked for in :attr:`StudyResult.n_requested`.

    Args:
        chunk: rollouts per device call (rounded up to a multiple of the device count); memory
            is O(chunk), independent of ``study.n``. The last chunk is padded and masked; a
            study of fewer rollouts than ``chunk`` runs in one call of its own size.
        lanes: rollouts simulated at once per device (vmap width); finished lanes are refilled.
        block: steps between refills.
        devices: JAX devices to shard over (default all, on every host after
            ``jax.distributed.initialize``).
        progress: a progress bar on stderr (or a text stream, or False).
        share_compile: compile the runner once per study *structure* (the scenario's numbers
            passed as arguments), so that studies of many same-shaped parameter files (a
            tuning sweep's) share one compile; each rollout-step then costs about 15 % more,
            and results can differ from the default's in the last bits (constants folded
            differently). Default: one compile per study, its numbers constants.
    """
    validate_study(study)
    for name, value in (("chunk", chunk), ("lanes", lanes), ("block", block)):
        _integer(name, value, 1)
    n_requested = None
    if study.nominal_only and study.n > 1:
        n_requested, study = study.n, dataclasses.replace(study, n=1)
    devices = tuple(jax.devices() if devices is None else devices)
    if not devices:
        raise InputError("devices must name at least one JAX device")
    ndev = len(devices)
    total = study.total
    local = -(-min(chunk, total) // ndev)  # a study smaller than a chunk simulates no padding lanes
    width = min(lanes, local)
    chunk = local * ndev
    stream = (sys.stderr if progress is True else progress) or None
    table = jnp.asarray(study.sizes_table())
    config = study.config
    u_max = float(study.base.u_max)
    torque_top = 2 * u_max if math.isfinite(u_max) else 20.0
    tallies = {k: [Tally(config.target_strides, config.duration, torque_top, float(study.base.world.slope))
                   for _ in study.points] for k in study.controllers}
    paired = [dict() for _ in study.points]
    fns = {k: _runner(study, k, devices, local, width, block, share_compile) for k in study.controllers}
    timing = {k: {"wall_s": 0.0, "first_call_s": None, "rollout_steps": 0, "settled": 0}
              for k in study.controllers}
    t_all = time.perf_counter()
    for start in range(0, total, chunk):
        m = min(chunk, total - start)
        point = np.asarray(_point_of(study, np.arange(start, start + m)))
        wins = []
        for kind in study.controllers:
            t0 = time.perf_counter()
            rec = fns[kind](table, jnp.int32(start))
            rec = {k: np.asarray(v)[:m] for k, v in rec._asdict().items()}
            lap = time.perf_counter() - t0
            info = timing[kind]
            info["wall_s"] += lap
            info["first_call_s"] = info["first_call_s"] or lap
            info["rollout_steps"] += int(np.sum(rec["steps"], dtype=np.int64))
            info["settled"] += int(np.sum(rec["settled"]))
            for p in np.unique(point):
                sel = point == p
                tallies[kind][p].add({k: v[sel] for k, v in rec.items()})
            wins.append(rec["success"].astype(bool))
        for p, pattern in zip(point, zip(*wins)):  # which controllers succeed on the same draw
            key = ",".join(k for k, w in zip(study.controllers, pattern) if w) or "none"
            paired[p][key] = paired[p].get(key, 0) + 1
        _progress(",".join(study.controllers), start + m, total, t_all, stream)
    for info in timing.values():
        info["rollouts_per_s"] = total / info["wall_s"]
        info["rollout_steps_per_s"] = info["rollout_steps"] / info["wall_s"]
    run = {"wall_s": time.perf_counter() - t_all, "devices": ndev, "processes": jax.process_count(),
           "platform": devices[0].platform, "chunk": chunk, "lanes": width, "block": block,
           "per_controller": timing, "jax": jax.__version__}
    return StudyResult(study, tallies, paired, run, n_requested)
