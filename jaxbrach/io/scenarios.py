"""The seed's numerical experiments, by name, with the parameters it reports.

Where the seed is silent this module chooses, and says so in ``notes``: omega for climbing
(3.5 rad/s), the sliding-mode boundary layer for swing-up (0.01 rad/s), the motor limit for the
sliding-mode runs (the seed says only "limited elbow joint torque"; we use the +-4 N m motor of
experiment 2 for swing-up and the +-5 N m of experiment 6 for climbing) and the impact model
(plastic).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import pathlib

from ..control.controllers import FeedbackLinearization, SlidingMode, TargetDynamics
from ..control.feedback import StrideFeedback
from ..control.oscillator import Oscillator, oscillator
from ..control.tail_laws import PhaseLockedTail, tail_law
from ..core.errors import InputError
from ..physics.robot import Link, Robot, paper_robot
from ..physics.world import Ladder, Member
from ..sim.config import SimConfig, SimParams, validate

INF = float("inf")
TAIL = Link(mass=0.3, inertia=0.3 * 0.05**2, length=0.5, com=0.5)  # climb-tail-fl's tip-mass tail


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A named experiment: what to simulate and what the seed reported for it.

    ``q0`` (rad) is the start configuration (from rest; three angles for a robot with a tail),
    ``u_max`` (N m) the elbow torque limit (``inf``: none), ``world`` a :class:`~jaxbrach.Member`
    (or :class:`~jaxbrach.Ladder`). A robot with a tail (``robot.tail``) has a tail law
    ``tail_controller`` (``None``: passive) and the tail motor's limit ``tail_u_max`` (N m).
    ``provenance`` is free-form JSON-ready data on where the scenario came from (the command,
    objective value, seed, ...), kept by :func:`~jaxbrach.load_params` and
    :func:`~jaxbrach.save_params`; it never affects a rollout.
    """

    name: str
    summary: str
    seed_result: str
    controller: FeedbackLinearization | SlidingMode | TargetDynamics
    oscillator: Oscillator
    config: SimConfig
    q0: tuple[float, ...] = (0.0, 0.0)
    world: Member | Ladder = Member()
    u_max: float = INF
    robot: Robot = dataclasses.field(default_factory=paper_robot)
    notes: str = ""
    feedback: StrideFeedback | None = None
    provenance: dict | None = None
    tail_controller: PhaseLockedTail | None = None
    tail_u_max: float = INF

    def params(self) -> SimParams:
        return SimParams(
            robot=self.robot,
            controller=self.controller,
            world=self.world,
            oscillator=self.oscillator,
            u_max=self.u_max,
            feedback=self.feedback,
            tail_controller=self.tail_controller,
            tail_u_max=self.tail_u_max,
        )

    def replace(self, **changes) -> Scenario:
        return dataclasses.replace(self, **changes)

    def validate(self) -> Scenario:
        """Check every value eagerly (nothing is traced); raise :class:`InputError` on the first fault."""
        for field in ("name", "summary", "seed_result", "notes"):
            if not isinstance(getattr(self, field), str):
                raise InputError(f"{field}={getattr(self, field)!r} must be a string")
        if self.provenance is not None and not isinstance(self.provenance, dict):
            raise InputError(f"provenance must be a dict (a JSON object) or None, not {type(self.provenance).__name__}")
        validate(self.config, self.params(), self.q0)
        return self


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in [
        Scenario(
            name="swing-up-fl",
            summary="FL swing-up from rest, no torque limit (seed experiment 1)",
            seed_result="bar at 2.2 s, peak torque 7.7 N m, grasp 0.6 m from the handhold",
            controller=FeedbackLinearization(5.0, 5.0),
            oscillator=oscillator(math.pi / 2, 0.0, 3.0),
            config=SimConfig(duration=4.0, target_strides=1),
        ),
        Scenario(
            name="swing-up-fl-limited",
            summary="FL swing-up from rest, torque limited to +-4 N m (seed experiment 2, Fig. 2)",
            seed_result="bar at 2.2 s with |tau| <= 4 N m",
            controller=FeedbackLinearization(5.0, 5.0),
            oscillator=oscillator(math.pi / 2, 0.0, 3.0),
            config=SimConfig(duration=4.0, target_strides=1),
            u_max=4.0,
        ),
        Scenario(
            name="swing-up-fl-fast",
            summary="FL fast swing-up, alpha0 = 0, nu0 = -4.7 rad/s",
            seed_result="bar at 1.6 s",
            controller=FeedbackLinearization(5.0, 5.0),
            oscillator=oscillator(0.0, -4.7, 3.0),
            config=SimConfig(duration=4.0, target_strides=1),
        ),
        Scenario(
            name="swing-up-smc",
            summary="Sliding-mode swing-up, model-free (seed experiment 3, Fig. 3)",
            seed_result="bar at 1.6 s, with limited torque and no model",
            controller=SlidingMode(lam1=5.0, k0=7.0, c2=0.1, eps=0.01),
            oscillator=oscillator(0.0, -4.7, 3.0),
            config=SimConfig(duration=4.0, target_strides=1),
            u_max=4.0,
            notes="eps = 0.01 rad/s and the +-4 N m limit are our choices (the seed gives neither)",
        ),
        Scenario(
            name="climb-fl",
            summary="FL climbing a 0.1 rad member from rest, +-5 N m (seed experiment 6, Figs. 4, 6)",
            seed_result="six strides",
            controller=FeedbackLinearization(5.0, 5.0),
            oscillator=oscillator(-1.8, 1.3, 3.5),
            config=SimConfig(duration=12.0, target_strides=6),
            world=Member(slope=0.1),
            u_max=5.0,
            notes="omega = 3.5 rad/s is our choice (the seed gives none for climbing)",
        ),
        Scenario(
            name="climb-smc",
            summary="Sliding-mode climbing a 0.1 rad member from q0 = (-0.6, -1.2) (experiment 7)",
            seed_result="eight strides, torque about +-4 N m",
            controller=SlidingMode(lam1=5.0, k0=3.0, c2=0.2, eps=0.001),
            oscillator=oscillator(-1.7, 1.3, 3.5),
            config=SimConfig(duration=12.0, target_strides=8),
            q0=(-0.6, -1.2),
            world=Member(slope=0.1),
            u_max=5.0,
            notes="omega = 3.5 rad/s and the +-5 N m motor are our choices",
        ),
        Scenario(
            name="climb-tail-fl",
            summary="FL elbow with a phase-locked tail (0.3 kg tip mass, 0.5 m) climbing a 0.6 rad member, "
            "+-5 N m on both motors",
            seed_result="(not in the seed: its hypothesis) five single-swing strides from rest",
            controller=FeedbackLinearization(0.796443, 0.60065323),
            oscillator=oscillator(
                [1.6381586, -0.3032601, -0.34225655, -0.74301124, -0.38440895],
                [0.47810078, -5.6221504, -5.540668, -5.1919494, -5.2419877],
                [3.3932722, 2.3089242, 2.5800862, 2.2062356, 2.7404826],
            ),
            config=SimConfig(duration=10.0, target_strides=5, max_swings=1),
            q0=(0.0, 0.0, 0.0),
            world=Member(slope=0.6),
            u_max=5.0,
            robot=paper_robot(tail=TAIL),
            tail_controller=tail_law(
                [0.8344923, 0.18903217, 0.36487514, 0.17278165, 1.2324458],
                [1.3962309, -0.5432687, 2.6170213, 0.62276363, -1.0378778],
                [0.102516174, -1.4426291, -0.12371886, -1.0811063, -1.375536],
                kp=11.008937,
                kd=0.70020926,
            ),
            tail_u_max=5.0,
            notes="tuned by `python -m tuning frontier` (nominal curriculum, beam 32 x fan 128): "
            "the tail law tracks the tail's absolute angle; single-swing strides (max_swings=1)",
        ),
        Scenario(
            name="brachiate-td",
            summary="Target-dynamics baseline (seed ref. [15]) brachiating a level member, from a two-hand hold "
            "at rest and settling to one after every grasp",
            seed_result="(its introduction, on ref. [15]) exactly mirrored strides when all kinetic energy "
            "dies off after each swing; its experiments do not run this",
            controller=TargetDynamics(5.0, 5.0),
            oscillator=oscillator([0.0] * 8, [0.0] * 8, [3.359, 3.515] * 4),
            config=SimConfig(duration=10.0, target_strides=8, impact="settle"),
            q0=(-math.asin(0.6), 2.0 * math.asin(0.6) - math.pi),
            world=Member(slope=0.0),
            u_max=5.0,
            notes="q0: both grippers on the member 0.6 m apart; omega per holding link (3.359 rad/s heavy, "
            "3.515 light) by the symmetry condition: the arm hangs straight down (theta2 = 0) when theta "
            "crosses 0, solved to 1e-3 rad/s at the 0.6 m stride; alpha0, nu0 are unused (TD restarts "
            "from the robot's state); the +-5 N m motor of climb-fl is our choice and not binding",
        ),
        Scenario(
            name="swing-up-td",
            summary="Target-dynamics baseline (seed ref. [15]) from rest: oscillator started from the robot's own state",
            seed_result="cannot swing up from rest (reverse-time symmetric target dynamics)",
            controller=TargetDynamics(5.0, 5.0),
            oscillator=oscillator(0.0, 0.0, 3.0),
            config=SimConfig(duration=4.0, target_strides=1),
        ),
    ]
}


def _within(value, target, rel):
    return value is not None and abs(value - target) <= rel * target


def _first_length(r):
    return r["stride_lengths"][0] if r["stride_lengths"] else None


# What the seed reports, as tolerance checks on a rollout's JSON record (jaxbrach.summary_record):
# scenario -> [(label, test)]; `make demo` reports each, and the tests assert them.
SEED_CHECKS = {
    "swing-up-fl": [
        ("bar at 2.2 s +-15 %", lambda r: _within(r["first_grasp_time"], 2.2, 0.15)),
        ("peak 7.7 N m +-20 %", lambda r: _within(r["max_abs_torque"], 7.7, 0.20)),
        ("grasp 0.6 m +-10 % from the handhold", lambda r: _within(_first_length(r), 0.6, 0.10)),
    ],
    "swing-up-fl-limited": [
        ("bar at 2.2 s +-15 %", lambda r: _within(r["first_grasp_time"], 2.2, 0.15)),
        ("|tau| <= 4 N m", lambda r: r["max_abs_torque"] <= 4.0 + 1e-5),
    ],
    "swing-up-fl-fast": [("bar at 1.6 s +-15 %", lambda r: _within(r["first_grasp_time"], 1.6, 0.15))],
    "swing-up-smc": [("bar at 1.6 s +-15 %", lambda r: _within(r["first_grasp_time"], 1.6, 0.15))],
    "climb-fl": [
        (">= 6 strides, no bar strike", lambda r: r["strides"] >= 6 and r["success"]),
        ("|tau| <= 5 N m", lambda r: r["max_abs_torque"] <= 5.0 + 1e-5),
    ],
    "climb-smc": [(">= 8 strides, no bar strike", lambda r: r["strides"] >= 8 and r["success"])],
    "swing-up-td": [("never reaches the bar from rest", lambda r: r["strides"] == 0)],
    "brachiate-td": [
        ("8 strides, no strike", lambda r: r["strides"] >= 8 and r["success"]),
        ("every stride 0.6 m +-1 %", lambda r: all(_within(x, 0.6, 0.01) for x in r["stride_lengths"])),
        ("|tau| <= 5 N m", lambda r: r["max_abs_torque"] <= 5.0 + 1e-5),
    ],
    "climb-tail-fl": [
        ("5 single-swing strides, no strike", lambda r: r["strides"] >= 5 and r["success"]),
        ("|tau| <= 5 N m on both motors", lambda r: max(r["max_abs_torque"], r["max_abs_tail_torque"]) <= 5.0 + 1e-5),
    ],
}


# results shipped with the package: parameter files (docs/params.md), each named by its file
SHIPPED_FOLDER = pathlib.Path(__file__).resolve().parent.parent / "data" / "scenarios"


def shipped() -> dict[str, pathlib.Path]:
    """``{name: path}`` of the results shipped as parameter files with the package (their names
    are the files' names without ``.json``), sorted by name."""
    return {p.stem: p for p in sorted(SHIPPED_FOLDER.glob("*.json"))}


def scenario_names() -> list[str]:
    """Every name :func:`scenario` takes: the seed's experiments, then the shipped results."""
    return [*SCENARIOS, *shipped()]


@functools.cache
def _load_shipped(path: pathlib.Path) -> Scenario:
    from .params_file import load_params  # noqa: PLC0415 (params_file reads Scenario from this module)

    return load_params(path)


def scenario(name: str) -> Scenario:
    """The named scenario: one of :data:`SCENARIOS` or a shipped result (:func:`shipped`);
    :class:`InputError` lists the names if ``name`` is unknown."""
    if name in SCENARIOS:
        return SCENARIOS[name]
    files = shipped()
    if name not in files:
        raise InputError(f"unknown scenario {name!r}; choose one of: {', '.join(scenario_names())}")
    return _load_shipped(files[name])
