"""``jaxbrach robustness``: the brachiation robustness scorecard (leaderboard table, JSON, figure).

Examples::

    jaxbrach robustness --scenario climb-fl --controllers fl,smc,td --json scores.json
    jaxbrach robustness --params tuned.json --plot figures/ --devices 2

Criteria and scoring: :mod:`jaxbrach.studies.robustness` and docs/robustness.md.
"""

from __future__ import annotations

import os
import sys

from ..core.errors import InputError
from ..io.atomic import atomic_output
from ..io.params_file import load_params
from ..plot.studies import robustness_figure
from ..studies.montecarlo import CONTROLLERS
from ..studies.robustness import CRITERIA, leaderboard, robustness, robustness_study
from .montecarlo import DEFAULT_SCENARIO, _devices, _reexec, report


def _names(text: str | None):
    return None if text is None else tuple(c.strip() for c in text.split(",") if c.strip())


def run(args) -> int:
    if args.scenario is not None and args.params is not None:
        raise InputError("give either --scenario NAME or --params FILE.json, not both")
    if args.params is not None and args.controllers is not None:
        raise InputError("--controllers goes with --scenario; a parameter file runs its own controller")
    sc = load_params(args.params) if args.params is not None else args.scenario or DEFAULT_SCENARIO
    options = dict(
        controllers=_names(args.controllers),
        seed=args.seed,
        repeats=args.repeats,
        perturbation_runs=args.perturbation_runs,
        criteria=_names(args.criteria) or CRITERIA,
    )
    robustness_study(sc, **options)  # every check before jax compiles anything (or the re-exec)
    devices = _devices(args.devices)
    if isinstance(devices, int):  # CPU host devices to force: re-run this command with them
        _reexec(args, devices, args.argv)
    doc = robustness(sc, devices=devices, progress=not args.quiet, **options)
    if args.params is not None:
        doc["run"]["params_file"] = os.path.abspath(args.params)
    table = leaderboard(doc)
    report(
        doc,
        args.json,
        table,
        f"{doc['run']['rollouts']} rollouts x {len(doc['scores'])} controllers in "
        f"{doc['run']['wall_s']:.1f} s on {doc['run']['devices']} {doc['run']['platform']} device(s)",
    )
    if args.plot is not None:
        os.makedirs(args.plot, exist_ok=True)
        md = os.path.join(args.plot, "leaderboard.md")
        with atomic_output(md) as tmp, open(tmp, "w") as fh:
            fh.write(table + "\n")
        for path in (robustness_figure(doc, os.path.join(args.plot, "robustness.png")), md):
            print(f"wrote {path}", file=sys.stderr if args.json == "-" else sys.stdout)
    return 0


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "robustness",
        help="robustness scorecard (double_pendulum robustness_v2 protocol)",
        description=__doc__.splitlines()[0],
    )
    p.add_argument("--scenario", help=f"scenario name (default {DEFAULT_SCENARIO})")
    p.add_argument("--params", metavar="FILE.json", help="score the scenario of this parameter file (its controller)")
    p.add_argument("--controllers", help=f"with --scenario: subset of {','.join(CONTROLLERS)} (default all)")
    p.add_argument("--criteria", help=f"subset of {','.join(CRITERIA)} (default all)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=10, help="rollouts per noise level (default 10)")
    p.add_argument("--perturbation-runs", type=int, default=50, help="rollouts with torque pulses (default 50)")
    p.add_argument("--devices", type=int, help="JAX devices to shard over (CPU: forces N host devices)")
    p.add_argument("--json", nargs="?", const="-", metavar="PATH", help="write JSON (stdout without PATH)")
    p.add_argument("--plot", metavar="DIR", help="write robustness.png and leaderboard.md into DIR")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
