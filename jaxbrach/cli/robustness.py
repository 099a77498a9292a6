"""``jaxbrach robustness``: the brachiation robustness scorecard (leaderboard table, JSON, figure).

Examples::

    jaxbrach robustness --scenario climb-fl --controllers fl,smc,td --json scores.json
    jaxbrach robustness --params tuned.json --plot figures/ --devices 2

Criteria and scoring: :mod:`jaxbrach.studies.robustness` and docs/robustness.md.
"""

from __future__ import annotations

import os

from ..core.errors import InputError, check_integer
from ..io.atomic import atomic_output
from ..io.params_file import load_params
from ..plot.studies import robustness_figure
from ..studies.montecarlo import CONTROLLERS
from ..studies.realaigym import DT, T_FINAL
from ..studies.realaigym import SCENARIOS as REALAIGYM
from ..studies.realaigym import scorecard as realaigym_scorecard
from ..studies.robustness import CRITERIA, FORMS, OPTIONAL, leaderboard, robustness, robustness_study
from .montecarlo import DEFAULT_SCENARIO, _devices, _reexec, check_output_options, check_study_size, report, write_plots

DESCRIPTION = (
    "Score controllers on the brachiation robustness scorecard (model errors, noise, delay, torque "
    "response and pulses, after the double_pendulum robustness_v2 protocol) and print the leaderboard."
)
EXAMPLES = """examples:
  jaxbrach robustness --scenario climb-fl --controllers fl,smc,td --json out/scores.json
  jaxbrach robustness --params out/climb.json --plot out/robustness --devices 2
  jaxbrach robustness --criteria delay,perturbation --repeats 4 --perturbation-runs 10
  jaxbrach robustness --scenario climb-smc --levels relative --dt 0.001 --duration 12

Output files: a missing folder is created; a path under a file or in a folder that cannot be
written is refused before anything runs. If the final write fails anyway, the result is saved
to a file in the current folder (or the system's temporary folder) that the message names."""


def _plots(table: str):
    """``draw(doc, folder)`` for :func:`~jaxbrach.cli.montecarlo.write_plots`: the figure and the leaderboard."""

    def draw(doc, folder):
        md = os.path.join(folder, "leaderboard.md")
        with atomic_output(md) as tmp, open(tmp, "w") as fh:
            fh.write(table + "\n")
        return [robustness_figure(doc, os.path.join(folder, "robustness.png")), md]

    return draw


def _names(text: str | None):
    return None if text is None else tuple(c.strip() for c in text.split(",") if c.strip())


def run(args) -> int:
    if args.scenario is not None and args.params is not None:
        raise InputError("give either --scenario NAME or --params FILE.json, not both")
    if args.params is not None and args.controllers is not None:
        raise InputError("--controllers goes with --scenario; a parameter file runs its own controller")
    check_integer("--seed", args.seed, 0, 2**32)
    check_integer("--repeats", args.repeats, 1)
    check_integer("--perturbation-runs", args.perturbation_runs, 1)
    if args.scenario in REALAIGYM:  # their acrobot task, their protocol exactly
        if (args.levels, args.dt, args.duration) != ("leaderboard", DT, T_FINAL):
            raise InputError(
                f"{args.scenario} runs the leaderboard's own levels, step and horizon; drop --levels, --dt, --duration"
            )
        check_output_options(args)
        doc = realaigym_scorecard(
            args.scenario,
            seed=args.seed,
            repeats=args.repeats,
            perturbation_runs=args.perturbation_runs,
            criteria=_names(args.criteria),
        )
        table = leaderboard(doc)
        status = report(doc, args.json, table, f"{doc['run']['rollouts']} rollouts in {doc['run']['wall_s']:.1f} s")
        if args.plot is not None:
            status = max(status, write_plots(doc, args.plot, _plots(table), args.json))
        return status
    sc = load_params(args.params) if args.params is not None else args.scenario or DEFAULT_SCENARIO
    options = dict(
        controllers=_names(args.controllers),
        seed=args.seed,
        repeats=args.repeats,
        perturbation_runs=args.perturbation_runs,
        criteria=_names(args.criteria) or CRITERIA,
        form=args.levels,
        dt=args.dt,
        duration=args.duration,
    )
    study, _ = robustness_study(sc, **options)  # every check before jax compiles anything (or the re-exec)
    check_study_size(study, option=f"--repeats={args.repeats}, --perturbation-runs={args.perturbation_runs}")
    check_output_options(args)
    devices = _devices(args.devices)
    if isinstance(devices, int):  # CPU host devices to force: re-run this command with them
        _reexec(args, devices, args.argv)
    doc = robustness(sc, devices=devices, progress=not args.quiet, **options)
    if args.params is not None:
        doc["run"]["params_file"] = os.path.abspath(args.params)
    table = leaderboard(doc)
    status = report(
        doc,
        args.json,
        table,
        f"{doc['run']['rollouts']} rollouts x {len(doc['scores'])} controllers in "
        f"{doc['run']['wall_s']:.1f} s on {doc['run']['devices']} {doc['run']['platform']} device(s)",
    )
    if args.plot is not None:
        status = max(status, write_plots(doc, args.plot, _plots(table), args.json))
    return status


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "robustness",
        help="robustness scorecard (double_pendulum robustness_v2 protocol)",
        description=DESCRIPTION,
        epilog=EXAMPLES,
    )
    p.add_argument(
        "--scenario",
        help=f"scenario name, see `jaxbrach list`, or RealAIGym's acrobot: {', '.join(REALAIGYM)} (default {DEFAULT_SCENARIO})",
    )
    p.add_argument(
        "--params",
        metavar="FILE.json",
        help="score the scenario of this parameter file instead, with its own controller (default: none)",
    )
    p.add_argument("--controllers", help=f"with --scenario: subset of {','.join(CONTROLLERS)} (default: all)")
    p.add_argument(
        "--criteria",
        help=f"subset of {','.join(CRITERIA)} (default: all six), and the opt-in {','.join(OPTIONAL)}",
    )
    p.add_argument(
        "--levels",
        default="leaderboard",
        choices=FORMS,
        help="level grids: leaderboard (double_pendulum's own: absolute rotor, friction and torque levels) or "
        "relative (model factors of the robot's own values, torque levels times its motor limit / 6 N m); "
        "default %(default)s",
    )
    p.add_argument(
        "--dt", type=float, default=DT, help="s, integration and control step (default %(default)s, the leaderboard's)"
    )
    p.add_argument(
        "--duration", type=float, default=T_FINAL, help="s, horizon (default %(default)s, the leaderboard's)"
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="random seed of the noise and pulse draws, an integer in [0, 2^32) (default %(default)s)",
    )
    p.add_argument("--repeats", type=int, default=10, help="rollouts per noise level (default %(default)s)")
    p.add_argument(
        "--perturbation-runs", type=int, default=50, help="rollouts with torque pulses (default %(default)s)"
    )
    p.add_argument(
        "--devices",
        type=int,
        help="JAX devices to shard over; on CPU forces N host devices (default: every local core, or every accelerator)",
    )
    p.add_argument(
        "--json",
        nargs="?",
        const="-",
        metavar="PATH",
        help="write the scores as JSON to PATH, or to stdout without PATH (default: the leaderboard only)",
    )
    p.add_argument(
        "--plot", metavar="DIR", help="write robustness.png and leaderboard.md into the folder DIR (default: none)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar (default: a bar on stderr)")
    p.set_defaults(func=run)
