"""``python -m tuning sweep|frontier|bound|track|stride|steep|ship``: gradient-based tuning from the command line.

Every value and the output folder are checked before anything compiles; errors in user input
print one line (``tuning: error: ...``) and exit with status 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import jaxbrach as jb
from jaxbrach import InputError
from jaxbrach.cli import dispatch
from jaxbrach.cli.main import HelpFormatter, Parser
from jaxbrach.core.errors import (
    MAX_STEPS,
    check_integer,
    check_interval,
    check_memory,
    check_positive,
    check_steps,
    lanes_bytes,
)
from jaxbrach.io.atomic import check_output_path

from . import _frontier, _ship, _steep
from ._frontier import GYRATION, frontier, parse_tails, tail_of
from ._space import CONTROLLERS, TAIL_LAW_SPACES, tail_robot
from ._steep import steep
from ._stride import BUDGET_PER_STRIDE as STRIDE_BUDGET
from ._stride import check_tuned, stride_control, stride_table
from ._sweep import BUDGET_PER_STRIDE, DEFAULT_ROBUST, DT, FILE_DT, HOLDOUT_OFFSET, sweep, table
from .plan.tvlqr import ANGLE, RATE, SAMPLES, TERMINAL, TORQUE


class _Parser(Parser):
    name = "tuning"


def _float(text: str, name: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise InputError(f"{name}={text!r} is not a number") from None


SLOPE_LIMIT = 1.5  # rad: slopes are inside (-SLOPE_LIMIT, SLOPE_LIMIT)
SLOPE_DECIMALS = 6  # slopes are kept to 1e-6 rad


def _check_slope(option: str, value: float) -> None:
    if not -SLOPE_LIMIT < value < SLOPE_LIMIT:
        raise InputError(f"{option}: slope {value:g} rad must be inside (-{SLOPE_LIMIT:g}, {SLOPE_LIMIT:g})")


def parse_slopes(text: str, option: str = "--slopes") -> list[float]:
    """``A:B:STEP`` (inclusive of B, within rounding) or ``A,B,C`` (rad)."""
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 3:
            raise InputError(f"{option}={text!r} must be START:STOP:STEP or comma-separated values")
        a, b, step = (_float(p, option) for p in parts)
        if not (step > 0 and b >= a):
            raise InputError(f"{option}={text!r} needs STEP > 0 and STOP >= START")
        _check_slope(option, a)
        _check_slope(option, b)
        if step < 10.0**-SLOPE_DECIMALS:  # finer steps would repeat slopes (and list millions)
            raise InputError(f"{option}={text!r}: STEP must be >= 1e-{SLOPE_DECIMALS} rad, the slopes' precision")
        n = int(round((b - a) / step)) + 1
        values = [a + i * step for i in range(n) if a + i * step <= b + 1e-9]
    else:
        values = [_float(p, option) for p in text.split(",")]
    for v in values:
        _check_slope(option, v)
    return [round(v, SLOPE_DECIMALS) for v in values]


# ----------------------------------------------------------------------------- checks before any work


def _flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def _check_counts(args, **lowest: int) -> None:
    """Each option given (``dest=lowest``) an integer from ``lowest`` to ``MAX_STEPS`` (counts
    index int32 arrays)."""
    for dest, low in lowest.items():
        value = getattr(args, dest)
        if value is not None:
            check_integer(_flag(dest), value, low, MAX_STEPS + 1)


def _check_positive(args, *dests: str) -> None:
    """Each option given a positive finite number."""
    for dest in dests:
        value = getattr(args, dest)
        if value is not None:
            check_positive(_flag(dest), value)


def _check_seeds(args, *dests: str) -> None:
    for dest in dests:
        value = getattr(args, dest)
        if value is not None:
            check_integer(_flag(dest), value, 0, 2**32)


def _check_horizon(args, per_stride: float, steps: dict[str, float]) -> None:
    """The horizon, ``--duration`` (where the command has it and it is given) or ``per_stride`` s
    per stride, in steps of each step size (its name -> s) must fit a rollout."""
    duration, spelled = getattr(args, "duration", None), None
    if duration is None:
        duration = per_stride * args.strides
        which = "the default --duration" if hasattr(args, "duration") else "the horizon"
        spelled = f"{which} ({per_stride:g} s x --strides={args.strides} = {duration:g} s)"
    for dt_name, dt in steps.items():
        check_steps("--duration", duration, dt, dt_name=dt_name, spelled=spelled)


def _check_batch(option: str, lanes: int, strides: int) -> None:
    """``lanes`` rollouts of ``strides`` strides simulated at once must fit in memory."""
    check_memory(option, lanes_bytes(lanes, strides), f"{lanes:,} rollouts of {strides:,} strides at once")


def _check_out(args) -> None:
    check_output_path("--out", args.out, folder=True)


def _check_walk(args) -> None:
    """The law-free walk's settings, named by their options (:func:`tuning.bound` checks them too,
    by its parameters' names)."""
    _check_counts(args, iters=1, refine=1, descend=0, refine_iters=1)
    _check_positive(args, "step", "min_step")


def _check_plan(args, strides: int, tail: bool) -> None:
    """The law-free walk's sizes (``bound``, ``steep``): ``--steps`` a multiple of
    ``--segments``, the re-solve's steps in a rollout, and the Levenberg-Marquardt system (about
    three square matrices of the plan's unknowns) with a stride's forward-mode path in memory."""
    _check_counts(args, knots=2, segments=1, steps=1)
    check_interval(
        "--stop",
        args.stop,
        -SLOPE_LIMIT,
        SLOPE_LIMIT,
        text=f"inside (-{SLOPE_LIMIT:g}, {SLOPE_LIMIT:g}] rad",
        closed_high=True,
    )
    if args.steps % args.segments:
        raise InputError(f"--steps={args.steps} must be a multiple of --segments={args.segments}")
    fine = args.steps * args.refine
    if fine > MAX_STEPS:
        raise InputError(f"--steps x --refine = {fine:,} steps per stride; a rollout holds at most {MAX_STEPS:,}")
    coordinates, motors = (3, 2) if tail else (2, 1)
    unknowns = strides * (args.knots * motors + 1) + (strides * args.segments - 1) * 2 * coordinates
    columns = args.knots * motors + 1 + 2 * args.segments * 2 * coordinates  # a stride's block
    nbytes = 8 * (3 * unknowns**2 + fine * 2 * coordinates * columns)
    check_memory(
        "--knots/--segments/--steps/--refine",
        nbytes,
        f"a plan of {unknowns:,} unknowns re-solved at {fine:,} steps per stride",
    )


def _check_tracking(option: str, samples: int, steps: int) -> None:
    """Tracking samples: ``samples - 1`` divides the plan's ``steps`` per stride."""
    check_integer(option, samples, 2, MAX_STEPS + 1)
    if steps % (samples - 1):
        raise InputError(f"{option}={samples}: samples - 1 must divide the re-solved plan's {steps:,} steps per stride")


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
        refine_iters=args.refine_iters,
    )


def _sub(sub, name: str, help: str, description: str, epilog: str):
    resumes = (
        " An interrupted run, or one whose final write failed, resumes from the checkpoints in --out."
        if name in RESUMABLE
        else ""
    )
    return sub.add_parser(name, help=help, description=description, epilog=epilog + OUTPUT_RULE + resumes)


def build_parser() -> argparse.ArgumentParser:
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
    p.set_defaults(func=_sweep)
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
    p.set_defaults(func=_frontier_command)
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
    _outputs(p, "bound", "no progress lines", "bound.json, the plans plan.npz and refined.npz (the checkpoints)")
    p.set_defaults(func=_bound_command)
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
    _outputs(p, "track", "no progress lines", "plan-tracking.json (the law) and track.json")
    p.set_defaults(func=_track_command)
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
    p.set_defaults(func=_stride)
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
    p.set_defaults(func=_steep_command)
    _ship.add_parser(sub)
    ship = sub.choices["ship"]
    ship.formatter_class = HelpFormatter  # prose wrapped to the terminal, as every command's
    for action in ship._actions:  # a required argument has no default to show
        if action.required:
            action.help += " (required)"
    ship.set_defaults(func=_ship_command)
    return parser


def _print(report: dict, text: str, as_json: bool) -> None:
    print(json.dumps(report) if as_json else text)


def _swings(value: int | None, default: int) -> int | None:
    """``--max-swings`` (checked >= 0): ``None`` (no limit) for 0, the command's default when not given."""
    value = default if value is None else value
    return value or None


def _devices(count: int | None):
    """The first ``count`` local devices (``None``: all)."""
    if count is None:
        return None
    import jax  # noqa: PLC0415 (after argument checks)

    if count < 1 or count > jax.local_device_count():
        raise InputError(f"--devices={count} must be in [1, {jax.local_device_count()}] (local devices)")
    return jax.local_devices()[:count]


HOLDOUT_CHUNK = 8192  # rollouts per device call of the held-out Monte Carlo (jaxbrach.run_study's default)


def _check_sweep(args, slopes: list[float]) -> None:
    _check_counts(
        args,
        strides=1,
        stages=1,
        beam=1,
        fan=1,
        samples=0,
        generations=0,
        population=1,
        restarts=1,
        iterations=1,
        max_swings=0,
    )
    check_integer("--holdout", args.holdout, 0, MAX_STEPS - HOLDOUT_CHUNK)
    _check_seeds(args, "seed", "holdout_seed")
    _check_positive(args, "umax", "dt", "duration", "lr", "file_dt")
    check_interval("--cvar", args.cvar, 0.0, 1.0, text="in (0, 1] (1: the mean over the batch)", closed_high=True)
    _check_horizon(args, BUDGET_PER_STRIDE[args.search], {"--dt": args.dt, "--file-dt": args.file_dt})
    widest = max(args.beam * args.fan, max(args.population, args.beam, args.restarts) * max(args.samples, 1))
    _check_batch("--beam/--fan/--samples/--population/--restarts", len(slopes) * widest, args.strides)
    _check_out(args)


def _sweep(args) -> int:
    slopes = parse_slopes(args.slopes)
    _check_sweep(args, slopes)
    init = None
    if args.init is not None:
        try:
            with open(args.init) as fh:
                init = json.load(fh)
        except (OSError, ValueError) as err:
            raise InputError(f"--init={args.init!r}: cannot read a sweep report ({err})") from None
    robust = jb.parse_axes(args.robust)  # checked before anything compiles
    tail = _tail(args)
    report = sweep(
        slopes,
        controller=args.controller,
        u_max=args.umax,
        strides=args.strides,
        duration=args.duration,
        dt=args.dt,
        stages=args.stages,
        restarts=args.restarts,
        iterations=args.iterations,
        lr=args.lr,
        robust=robust,
        samples=args.samples,
        cvar=args.cvar,
        generations=args.generations,
        population=args.population,
        feedback=args.feedback,
        compare=not args.no_compare,
        holdout=args.holdout,
        holdout_seed=args.holdout_seed,
        file_dt=args.file_dt,
        seed=args.seed,
        out=args.out,
        init=init,
        max_swings=_swings(args.max_swings, 1),
        search=args.search,
        beam=args.beam,
        fan=args.fan,
        devices=_devices(args.devices),
        progress=not args.quiet,
        tail=tail,
        equal_mass=args.equal_mass,
        tail_law=args.tail_law,
    )
    _print(report, table(report), args.json)
    return 0


def _tail(args):
    """``(mass, inertia, length, com)`` of ``--robot tail`` (validated), or ``None``."""
    if args.robot == "two-link":
        if args.equal_mass:
            raise InputError("--equal-mass needs --robot tail")
        if args.tail_law != "phase-locked":
            raise InputError(f"--tail-law={args.tail_law} needs --robot tail")
        return None
    _check_positive(args, "tail_mass", "tail_length")
    mass, inertia, length, com = tail_of(args.tail_mass, args.tail_length)
    tail = (
        mass,
        inertia if args.tail_inertia is None else args.tail_inertia,
        length,
        com if args.tail_com is None else args.tail_com,
    )
    jb.validate_robot(tail_robot(tail, args.equal_mass), "tail robot")
    return tail


def _check_climb_search(args, slopes: int) -> None:
    """The nominal curriculum of ``frontier`` and ``steep``: its counts, seed and sizes (at the
    sweep's default steps and time budget)."""
    _check_counts(args, strides=1, beam=1, fan=1)
    _check_seeds(args, "seed")
    _check_horizon(args, BUDGET_PER_STRIDE["curriculum"], {"the tuning rollouts' dt": DT, "the files' dt": FILE_DT})
    _check_batch("--beam/--fan", slopes * args.beam * args.fan, args.strides)


def _frontier_command(args) -> int:
    slopes = parse_slopes(args.slopes)
    _check_climb_search(args, len(slopes))
    _check_positive(args, "umax")
    _check_out(args)
    tails = parse_tails(args.tails)
    equal = (
        tails
        if args.equal_mass is None
        else []
        if args.equal_mass == "none"
        else parse_tails(args.equal_mass, "--equal-mass")
    )
    free = [] if args.frictionless == "none" else parse_tails(args.frictionless, "--frictionless")
    for robot in [(t, False) for t in tails + free] + [(t, True) for t in equal]:  # checked before anything compiles
        (mass, length), taken = robot
        jb.validate_robot(tail_robot(tail_of(mass, length), taken), f"tail {mass:g}x{length:g}")
    report = frontier(
        slopes,
        tails,
        equal_mass=equal,
        frictionless=free,
        strides=args.strides,
        u_max=args.umax,
        beam=args.beam,
        fan=args.fan,
        seed=args.seed,
        out=args.out,
        progress=not args.quiet,
        joint_friction=not args.no_friction,
        tail_law=args.tail_law,
    )
    _print(report, _frontier.table(report) + "\n" + _frontier.energy_table(report), args.json)
    return 0


def _bound_command(args) -> int:
    tails = [] if args.tails == "none" else parse_tails(args.tails)
    sc = jb.load_params(args.params)  # a missing, junk or NaN-holding file: refused naming the field
    _check_walk(args)
    _check_plan(args, sc.config.target_strides, sc.robot.tail is not None or bool(tails))
    _check_positive(args, "tail_umax")
    _check_out(args)
    import jax  # noqa: PLC0415 (after argument checks)

    jax.config.update("jax_enable_x64", True)
    from . import plan  # noqa: PLC0415

    report = plan.bound(
        args.params,
        **_bound_settings(args),
        tails=tails,
        tail_u_max=args.tail_umax,
        out=args.out,
        progress=not args.quiet,
    )
    _print(report, plan.bound_table(report), args.json)
    return 0


def _track_command(args) -> int:
    _check_counts(args, samples=2)
    _check_positive(args, "angle", "rate", "torque", "terminal")
    _check_out(args)
    import jax  # noqa: PLC0415 (after argument checks)

    jax.config.update("jax_enable_x64", True)
    from . import plan  # noqa: PLC0415

    report = plan.track(
        args.params,
        args.plan,
        out=args.out,
        samples=args.samples,
        angle=args.angle,
        rate=args.rate,
        torque=args.torque,
        terminal=args.terminal,
        progress=not args.quiet,
    )
    _print(report, plan.track_table(report), args.json)
    return 0


def _stride(args) -> int:
    slope = parse_slopes(repr(args.slope), "--slope")[0]
    _check_counts(args, strides=1, restarts=1, iterations=1, max_swings=0)
    _check_positive(args, "target", "tol", "umax", "dt", "duration")
    _check_horizon(args, STRIDE_BUDGET, {"--dt": args.dt})
    tuned = check_tuned(tuple(name.strip() for name in args.tune.split(",")), "--tune")
    _check_batch("--restarts/--strides", args.restarts * len(tuned), args.strides)  # one tangent per tuned name
    _check_out(args)
    report = stride_control(
        slope,
        args.target,
        strides=args.strides,
        tol=args.tol,
        controller=args.controller,
        u_max=args.umax,
        duration=args.duration,
        dt=args.dt,
        restarts=args.restarts,
        iterations=args.iterations,
        tuned=tuned,
        out=args.out,
        max_swings=_swings(args.max_swings, 0),
        progress=not args.quiet,
    )
    _print(report, stride_table(report), args.json)
    return 0


def _steep_command(args) -> int:
    slope = parse_slopes(repr(args.slope), "--slope")[0]
    tails = [] if args.tails == "none" else parse_tails(args.tails)
    _check_climb_search(args, 1)
    _check_walk(args)  # the bound and the tracking run after hours of climb search: checked now
    _check_plan(args, args.strides, bool(tails))
    _check_tracking("--samples", args.samples, args.steps * args.refine)
    _check_out(args)
    import jax  # noqa: PLC0415 (after argument checks)

    jax.config.update("jax_enable_x64", True)
    report = steep(
        slope,
        tails,
        strides=args.strides,
        beam=args.beam,
        fan=args.fan,
        seed=args.seed,
        samples=args.samples,
        out=args.out,
        progress=not args.quiet,
        **_bound_settings(args),
    )
    _print(report, _steep.table(report), args.json)
    return 0


def _ship_command(args) -> int:
    check_output_path("--into", args.into, folder=True)  # the output rule of every command
    return _ship._ship_command(args)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    resumable = args.command in RESUMABLE
    return dispatch(
        "tuning",
        args,
        interrupted=f"interrupted ({RESUME})" if resumable else "interrupted",
        unwritten=f"the work so far is kept: {RESUME}" if resumable else "",
    )


if __name__ == "__main__":
    sys.exit(main())
