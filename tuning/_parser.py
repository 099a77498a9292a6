"""The argument parser of ``python -m tuning``: every command, its options, defaults and examples."""

from __future__ import annotations

import argparse
import os

from jaxbrach.cli.main import HelpFormatter, Parser

from . import _harden_report, _ship
from ._checks import MARGIN_OPTIONS, margins_of
from ._frontier import GYRATION
from ._space import CONTROLLERS, TAIL_LAW_SPACES
from ._sweep import BUDGET_PER_STRIDE, DEFAULT_ROBUST, DT, FILE_DT, HOLDOUT_OFFSET
from .plan.problem import Margins
from .plan.tvlqr import ANGLE, RATE, SAMPLES, TERMINAL, TORQUE


class _Parser(Parser):
    name = "tuning"


SWEEP_EXAMPLES = """examples:
  python -m tuning sweep --slopes 0.1,0.2 --robust none --no-compare --out out/tuning-quick
  python -m tuning sweep --slopes 0.1:0.6:0.1 --feedback
  python -m tuning sweep --robot tail --tail-mass 0.3 --tail-length 0.5 --robust none"""
STRIDE_EXAMPLES = """examples:
  python -m tuning stride
  python -m tuning stride --slope 0.2 --target 0.45 --strides 4 --out out/stride-0.2
  python -m tuning stride --tune nu0 --tol 0.01 --json"""
FRONTIER_EXAMPLES = """examples:
  python -m tuning frontier
  python -m tuning frontier --slopes 0.6:0.8:0.1 --tails 0.6x0.5 --equal-mass none
  python -m tuning frontier --no-friction --out out/frontier-frictionless"""
BOUND_EXAMPLES = """examples:
  jaxbrach run climb-fl --save-params out/climb.json && python -m tuning bound out/climb.json
  python -m tuning bound out/climb.json --tails 0.3x0.5,1x0.5 --out out/bound-tails
  python -m tuning bound out/climb.json --iters 200 --refine 2 --json"""
STEEP_EXAMPLES = """examples:
  python -m tuning steep                                  # 0.75 rad start, the 1 kg x 0.5 m tail; hours
  python -m tuning steep --tails 0.6x0.5,1x0.5 --out out/steep-tails
  python -m tuning steep --tails none --stop 0.85         # the two-link robot only"""
TRACK_EXAMPLES = """examples:
  python -m tuning track out/climb.json out/bound/refined.npz
  python -m tuning track out/climb.json out/bound-tails/tail-1x0.5/refined.npz --out out/track-tail
  python -m tuning track out/climb.json out/bound/refined.npz --samples 61 --json"""
OUTPUT_RULE = (
    "\n\n--out: a missing folder is created; a path under a file or a folder that cannot be written is "
    "refused before anything runs."
)
RESUMABLE = frozenset({"sweep", "frontier", "bound", "steep"})  # the commands that keep checkpoints in --out
RESUME = "rerun the same command to resume from the checkpoints in --out"


def _outputs(p, folder: str, quiet: str, what: str):
    p.add_argument(
        "--out",
        default=os.path.join("out", folder),
        help=f"folder for {what} (default %(default)s)",
    )
    p.add_argument("--json", action="store_true", help="print the report as one JSON object (default: a table)")
    p.add_argument("--quiet", action="store_true", help=f"{quiet} (default: shown on stderr)")


# the options sweep and stride share, described per command: (default, help)
_SHARED = {
    "sweep": {
        "dt": (DT, "s, RK4 step of the tuning rollouts (default %(default)s)"),
        "duration": (
            None,
            "s, time budget for the strides (default: 2 s per stride; 1.5 s per stride with --search global)",
        ),
        "restarts": (4, "Adam restarts per slope (the curriculum: from the best beam members; default %(default)s)"),
        "iterations": (25, "Adam iterations per restart (default %(default)s)"),
        "out": (
            os.path.join("out", "tuning"),
            "folder for sweep.json/.csv/.md/.png, the parameter files and the resumable checkpoints "
            "(default %(default)s)",
        ),
        "max_swings": (None, "forward swings allowed per stride, 0 for no limit (default 1: single-swing strides)"),
    },
    "stride": {
        "dt": (2e-3, "s, RK4 step of the rollouts and of the parameter files written (default %(default)s)"),
        "duration": (None, "s, time budget for the strides (default: 2 s per stride)"),
        "restarts": (12, "Gauss-Newton candidates per stride (default %(default)s)"),
        "iterations": (8, "Gauss-Newton steps per candidate and stride (default %(default)s)"),
        "out": (
            os.path.join("out", "stride"),
            "folder for stride.json and the parameter files params/*.json (default %(default)s)",
        ),
        "max_swings": (None, "forward swings allowed per stride, 0 for no limit (default 0: no limit)"),
    },
}


def _common(p, command: str):
    """The options ``sweep`` and ``stride`` share, with this command's defaults and meanings."""
    shared = _SHARED[command]
    p.add_argument(
        "--controller",
        default="fl",
        choices=tuple(CONTROLLERS),
        help="fl (feedback linearization) or smc (sliding mode); default %(default)s",
    )
    p.add_argument("--umax", type=float, default=5.0, help="N m, elbow torque limit (default %(default)s)")
    for name in ("dt", "duration", "restarts", "iterations"):
        default, text = shared[name]
        kind = int if name in ("restarts", "iterations") else float
        p.add_argument(f"--{name}", type=kind, default=default, help=text)
    if command == "sweep":
        p.add_argument(
            "--lr", type=float, default=0.03, help="peak Adam learning rate in z space (default %(default)s)"
        )
    default, text = shared["out"]
    p.add_argument("--out", default=default, help=text)
    p.add_argument("--json", action="store_true", help="print the report as one JSON object (default: a table)")
    p.add_argument("--quiet", action="store_true", help="no progress bar (default: a bar on stderr)")
    default, text = shared["max_swings"]
    p.add_argument("--max-swings", type=int, default=default, help=text)


def _bound_options(p, stop: float = 1.5, descend: int = 0, refine_iters: int | None = None):
    """The law-free walk's options (``bound`` and ``steep``)."""
    p.add_argument(
        "--step", type=float, default=0.025, help="rad, first slope step (halved on a miss; default %(default)s)"
    )
    p.add_argument("--min-step", type=float, default=0.00625, help="rad, smallest step (default %(default)s)")
    p.add_argument("--stop", type=float, default=stop, help="rad, steepest slope tried (default %(default)s)")
    p.add_argument(
        "--iters", type=int, default=800, help="Levenberg-Marquardt iterations per slope (default %(default)s)"
    )
    p.add_argument("--knots", type=int, default=40, help="torque values per motor and stride (default %(default)s)")
    p.add_argument("--segments", type=int, default=4, help="shooting segments per stride (default %(default)s)")
    p.add_argument("--steps", type=int, default=300, help="RK4 steps per stride (default %(default)s)")
    p.add_argument(
        "--refine",
        type=int,
        default=4,
        help="solve the steepest plan again at this many times the steps (default %(default)s)",
    )
    p.add_argument(
        "--descend",
        type=int,
        default=descend,
        help="where the steepest plan does not solve again at the finer step, turn it down by --min-step up to "
        "this many times and solve there (default %(default)s)",
    )
    p.add_argument(
        "--margin",
        type=float,
        default=0.0,
        help="rad: confirm each steepest plan turned down by this much first, so it keeps the clearance "
        "of a steeper member (default %(default)s)",
    )
    for field, (option, text) in MARGIN_OPTIONS.items():
        unit, end = Margins.RANGES[field]
        within = "below the smallest motor limit" if end is None else f"in [0, {end:g})"
        p.add_argument(
            option,
            type=float,
            default=getattr(Margins(), field),
            help=f"{unit} {within}: {text}, in every plan the walk solves (default %(default)s)",
        )
    p.add_argument(
        "--refine-iters",
        type=int,
        default=refine_iters,
        help="Levenberg-Marquardt iterations per re-solve at the finer step (default: "
        + ("--iters)" if refine_iters is None else "%(default)s)"),
    )


def _bound_settings(args) -> dict:
    return dict(
        step=args.step,
        min_step=args.min_step,
        stop=args.stop,
        iters=args.iters,
        knots=args.knots,
        segments=args.segments,
        steps=args.steps,
        refine=args.refine,
        descend=args.descend,
        margin=args.margin,
        margins=margins_of(args),
        refine_iters=args.refine_iters,
    )


def _sub(sub, name: str, help: str, description: str, epilog: str):
    resumes = (
        " An interrupted run, or one whose final write failed, resumes from the checkpoints in --out."
        if name in RESUMABLE
        else ""
    )
    return sub.add_parser(name, help=help, description=description, epilog=epilog + OUTPUT_RULE + resumes)


def build_parser(commands: dict) -> argparse.ArgumentParser:
    """The parser; ``commands`` maps each command's name to the function that runs it."""
    parser = _Parser(
        prog="python -m tuning",
        description="Tune the brachiator's controllers and plans with gradients: per-slope sweeps, stride "
        "control, the tail experiment, the law-free bound and its tracking law.",
        epilog="examples:\n  python -m tuning sweep --slopes 0.1,0.2 --robust none\n"
        "  python -m tuning stride --slope 0.1 --target 0.5\n\n"
        "`python -m tuning COMMAND --help` explains each command; docs/cli.md has the reference.",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = _sub(
        sub,
        "sweep",
        "tune per slope: K strides from rest, fastest climb",
        "Tune a controller and its oscillator schedule on each slope so that the robot makes K strides "
        "from rest as fast as it can, robust to the training perturbations, and write each result as "
        "a parameter file with its replay command.",
        SWEEP_EXAMPLES,
    )
    p.add_argument("--slopes", default="0.1:0.6:0.1", help="rad, START:STOP:STEP or A,B,C (default %(default)s)")
    p.add_argument("--strides", type=int, default=5, help="consecutive strides from rest (default %(default)s)")
    p.add_argument(
        "--search",
        default="curriculum",
        choices=tuple(BUDGET_PER_STRIDE),
        help="curriculum (per-stride schedule, stride by stride) or global (all at once); default %(default)s",
    )
    p.add_argument(
        "--stages",
        type=int,
        default=None,
        help="global search: oscillator schedule length (default 2: swing-up, climbing; the curriculum: K)",
    )
    p.add_argument(
        "--beam", type=int, default=32, help="curriculum: beam members kept per stride (default %(default)s)"
    )
    p.add_argument(
        "--fan", type=int, default=128, help="curriculum: random draws per beam member and stride (default %(default)s)"
    )
    p.add_argument(
        "--robust",
        default=DEFAULT_ROBUST,
        help="training perturbations, Monte-Carlo axes as for `jaxbrach montecarlo --random` "
        "(default %(default)s), or none: nominal tuning",
    )
    p.add_argument("--samples", type=int, default=64, help="perturbed rollouts per evaluation (default %(default)s)")
    p.add_argument(
        "--generations",
        type=int,
        default=16,
        help="curriculum, robust arms: generations of the robust polish (default %(default)s; 0: none)",
    )
    p.add_argument(
        "--population",
        type=int,
        default=32,
        help="curriculum, robust arms: children per slope and polish generation (default %(default)s)",
    )
    p.add_argument(
        "--cvar",
        type=float,
        default=1.0,
        help="score the mean J of this worst fraction of the batch (default 1: the plain mean)",
    )
    p.add_argument(
        "--feedback",
        action="store_true",
        help="main arm: robust tuning with the stride feedback (default: without; tuned for comparison "
        "unless --no-compare)",
    )
    p.add_argument(
        "--no-compare",
        action="store_true",
        help="tune the main arm only (default: also nominal and robust-without-feedback, for comparison)",
    )
    p.add_argument(
        "--holdout",
        type=int,
        default=1000,
        help="held-out Monte-Carlo rollouts per result (fresh seed; default %(default)s, 0: none)",
    )
    p.add_argument(
        "--holdout-seed", type=int, default=None, help=f"seed of the held-out draws (default: seed + {HOLDOUT_OFFSET})"
    )
    p.add_argument(
        "--file-dt",
        type=float,
        default=FILE_DT,
        help="s, step written into the parameter files and used for selection and held-out evaluation "
        "(default %(default)s)",
    )
    p.add_argument("--devices", type=int, default=None, help="devices for the held-out Monte Carlo (default: all)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--init",
        metavar="SWEEP.json",
        help="global search: continue from a previous sweep, exploring around its results (default: none, "
        "from the seed's parameters)",
    )
    p.add_argument(
        "--robot",
        default="two-link",
        choices=("two-link", "tail"),
        help="two-link (the seed's robot, default) or tail (with a tail "
        "at the elbow and its own motor, limited to --umax too; its law is tuned with the rest)",
    )
    p.add_argument("--tail-mass", type=float, default=0.6, help="kg, --robot tail (default %(default)s)")
    p.add_argument("--tail-length", type=float, default=0.5, help="m, pivot to tip, --robot tail (default %(default)s)")
    p.add_argument(
        "--tail-com", type=float, default=None, help="m from the pivot, --robot tail (default: the tip, a tip mass)"
    )
    p.add_argument(
        "--tail-inertia",
        type=float,
        default=None,
        help=f"kg m^2 about its COM, --robot tail (default: mass x {GYRATION:g}^2, a compact tip mass)",
    )
    p.add_argument(
        "--equal-mass",
        action="store_true",
        help="--robot tail: take the tail's mass from the links "
        "(masses and inertias scaled), so the robot weighs what the two-link robot does (default: added)",
    )
    p.add_argument(
        "--tail-law",
        default="phase-locked",
        choices=tuple(TAIL_LAW_SPACES),
        help="--robot tail: the tail motor's law (default %(default)s)",
    )
    _common(p, "sweep")
    p.set_defaults(func=commands["sweep"])
    p = _sub(
        sub,
        "frontier",
        "the tail experiment: the steepest slope with K single-swing strides, "
        "two-link robot against tailed ones, tuned with the same budget",
        "Find, for the two-link robot and each tailed one, the steepest slope on which a nominal "
        "curriculum of the same budget climbs K single-swing strides from rest.",
        FRONTIER_EXAMPLES,
    )
    p.add_argument("--slopes", default="0.6:1.0:0.1", help="rad (default %(default)s)")
    p.add_argument(
        "--tails",
        default="0.3x0.5,0.6x0.5,1x0.5,0.6x0.3",
        help="tip-mass tails MASSxLENGTH (kg x m), comma-separated (default %(default)s)",
    )
    p.add_argument(
        "--equal-mass",
        default=None,
        metavar="TAILS",
        help="tails (as --tails) also run with their mass taken from the links, or none "
        "(default: every tail of --tails)",
    )
    p.add_argument(
        "--frictionless",
        default="none",
        metavar="TAILS",
        help="tails (as --tails) also run with a frictionless tail joint (default none)",
    )
    p.add_argument(
        "--no-friction",
        action="store_true",
        help="every robot without friction in any joint (wrists, elbow, tail): a what-if (default: with friction)",
    )
    p.add_argument(
        "--tail-law",
        default="phase-locked",
        choices=tuple(TAIL_LAW_SPACES),
        help="every tailed robot's tail law (default %(default)s)",
    )
    p.add_argument("--strides", type=int, default=5, help="consecutive strides from rest (default %(default)s)")
    p.add_argument("--umax", type=float, default=5.0, help="N m, both motors' limit (default %(default)s)")
    p.add_argument(
        "--beam", type=int, default=32, help="curriculum: beam members kept per stride (default %(default)s)"
    )
    p.add_argument(
        "--fan", type=int, default=128, help="curriculum: random draws per beam member and stride (default %(default)s)"
    )
    p.add_argument("--seed", type=int, default=0, help="random seed, an integer >= 0 (default %(default)s)")
    _outputs(p, "frontier", "no progress lines", "frontier.json, frontier.md and each robot's sweep")
    p.set_defaults(func=commands["frontier"])
    p = _sub(
        sub,
        "bound",
        "law-free: the steepest slope at which any torque history climbs a file's "
        "strides (multiple shooting from the file's climb, then up the slope)",
        "Find the steepest slope at which some torque history, free of any control law, climbs the "
        "strides of a parameter file's rollout: multiple shooting from the file's climb, then up the slope.",
        BOUND_EXAMPLES,
    )
    p.add_argument("params", help="a parameter file whose rollout climbs its strides on a member (required)")
    _bound_options(p)
    p.add_argument(
        "--tails",
        default="none",
        help="a two-link file only: tip-mass tails MASSxLENGTH (kg x m), comma-separated, each hung from "
        "the two-link plan at the file's slope, grown to its mass, walked up (default none)",
    )
    p.add_argument(
        "--tail-umax", type=float, default=None, help="N m, the tails' motor limit (default: the file's elbow limit)"
    )
    p.add_argument(
        "--tails-only",
        action="store_true",
        help="with --tails: walk the tails alone; the two-link plan is solved at the file's slope, where they "
        "hang, and not walked up (default: walk it too)",
    )
    _outputs(p, "bound", "no progress lines", "bound.json, the plans plan.npz and refined.npz (the checkpoints)")
    p.set_defaults(func=commands["bound"])
    p = _sub(
        sub,
        "track",
        "a law that replays a bound's plan: feed-forward torques plus TVLQR, written "
        "as a parameter file and replayed at several steps",
        "Turn a plan solved by `python -m tuning bound` into a control law (the plan's torques plus "
        "time-varying LQR feedback), write it as a parameter file and replay it at several steps.",
        TRACK_EXAMPLES,
    )
    p.add_argument("params", help="the parameter file the bound started from (required)")
    p.add_argument("plan", help="the bound's re-solved plan, its refined.npz or tail-MxL/refined.npz (required)")
    p.add_argument(
        "--samples", type=int, default=SAMPLES, help="reference and gain samples per stride (default %(default)s)"
    )
    p.add_argument("--angle", type=float, default=ANGLE, help="rad, angle error of unit cost (default %(default)s)")
    p.add_argument("--rate", type=float, default=RATE, help="rad/s, rate error of unit cost (default %(default)s)")
    p.add_argument(
        "--torque", type=float, default=TORQUE, help="N m, feedback torque of unit cost (default %(default)s)"
    )
    p.add_argument(
        "--terminal", type=float, default=TERMINAL, help="the grasp's state cost in running costs (default %(default)s)"
    )
    p.add_argument(
        "--retime",
        type=float,
        default=0.0,
        help="0...1, the share of the step to the nearest planned state the law takes to re-time "
        "itself by the state (0: by the clock alone; default %(default)s)",
    )
    _outputs(p, "track", "no progress lines", "plan-tracking.json (the law) and track.json")
    p.set_defaults(func=commands["track"])
    p = _sub(
        sub,
        "stride",
        "tune a per-stride schedule for a commanded stride length",
        "Tune the oscillator schedule stride by stride (Gauss-Newton on each stride's length) so that "
        "every stride on the member is the commanded length, and write it as a parameter file with "
        "its replay command.",
        STRIDE_EXAMPLES,
    )
    p.add_argument("--slope", type=float, default=0.1, help="rad, member slope (default %(default)s)")
    p.add_argument("--target", type=float, default=0.5, help="m, commanded stride length (default %(default)s)")
    p.add_argument("--strides", type=int, default=6, help="strides from rest (default %(default)s)")
    p.add_argument("--tol", type=float, default=0.02, help="m, allowed error per stride (default %(default)s)")
    p.add_argument(
        "--tune",
        default="alpha0,nu0,omega",
        help="schedule entries set per stride, from alpha0,nu0,omega (default %(default)s)",
    )
    _common(p, "stride")
    p.set_defaults(func=commands["stride"])
    p = _sub(
        sub,
        "steep",
        "the steep climbs from nothing: a two-link climb, the law-free walk with tails, tracked plans",
        "Tune the two-link robot nominally on SLOPE (the frontier's search), walk its plan up the slope "
        "without a law (bound), hang each tail from it and walk that up too, confirm every steepest "
        "plan at the finer step (turned down where it does not hold) and turn each into a tracking law "
        "replayed at 0.5, 1 and 2 ms. One resumable chain; its report is OUT/steep.json.",
        STEEP_EXAMPLES,
    )
    p.add_argument("--slope", type=float, default=0.75, help="rad, the two-link climb's member (default %(default)s)")
    p.add_argument(
        "--tails",
        default="1x0.5",
        help="tip-mass tails MASSxLENGTH (kg x m), comma-separated, or none (default %(default)s)",
    )
    p.add_argument("--strides", type=int, default=5, help="consecutive strides from rest (default %(default)s)")
    p.add_argument(
        "--beam", type=int, default=64, help="climb search: beam members kept per stride (default %(default)s)"
    )
    p.add_argument(
        "--fan",
        type=int,
        default=256,
        help="climb search: random draws per beam member and stride (default %(default)s)",
    )
    p.add_argument(
        "--seed", type=int, default=0, help="climb search: random seed, an integer >= 0 (default %(default)s)"
    )
    p.add_argument(
        "--samples",
        type=int,
        default=SAMPLES,
        help="tracking: reference and gain samples per stride (default %(default)s)",
    )
    _bound_options(p, stop=1.0, descend=8, refine_iters=200)  # re-solves that hold take 9-89 iterations
    _outputs(p, "steep", "no progress lines", "steep.json and each stage's folder: climb/, bound/, track/")
    p.set_defaults(func=commands["steep"])
    _harden_report.add_parser(sub, _outputs, OUTPUT_RULE)
    _ship.add_parser(sub)
    ship = sub.choices["ship"]
    ship.formatter_class = HelpFormatter  # prose wrapped to the terminal, as every command's
    for action in ship._actions:  # a required argument has no default to show
        if action.required:
            action.help += " (required)"
    ship.set_defaults(func=commands["ship"])
    return parser
