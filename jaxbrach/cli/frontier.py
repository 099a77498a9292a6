"""``jaxbrach frontier``: held-out success of the shipped climbs against slope (table, JSON, figure).

Examples::

    jaxbrach frontier --json docs/figures/frontier.json --plot docs/figures/frontier.png
    jaxbrach frontier --from docs/figures/frontier.json --plot out/frontier.png

What is measured: :mod:`jaxbrach.studies.frontier` and docs/frontier.md.
"""

from __future__ import annotations

import json
import os
import shlex
import sys

from ..control.controllers import controller_kind
from ..core.errors import InputError
from ..io.atomic import check_output_path
from ..io.params_file import load_params, provenance_now
from ..studies.frontier import SEED, SHIPPED, SLOPE_ERROR, frontier, frontier_studies, markdown
from .montecarlo import _devices, _reexec, write_json

EXAMPLES = """examples:
  jaxbrach frontier --json docs/figures/frontier.json --plot docs/figures/frontier.png
  jaxbrach frontier --scenarios climb-robust-0.5,climb-tail-fl --n 200
  jaxbrach frontier --scenarios climb-robust-0.5 --params out/tuning/params/robust-slope-0.60.json
  jaxbrach frontier --from docs/figures/frontier.json --plot out/frontier.png  # redraw, no rollouts"""


def _entries(text: str | None, files: str | None):
    """The shipped climbs named (default all), then each parameter file of ``files`` as a series of its own."""
    chosen = SHIPPED
    if text is not None:
        names = [n.strip() for n in text.split(",") if n.strip()]
        known = {entry[0]: entry for entry in SHIPPED}
        if not names or any(n not in known for n in names):
            raise InputError(f"--scenarios={text}: give names from: {', '.join(known)}")
        chosen = tuple(known[n] for n in names)
    extra = []
    for path in [] if files is None else [f.strip() for f in files.split(",") if f.strip()]:
        sc = load_params(path)
        robot = "two links" if sc.robot.tail is None else "tail"
        extra.append((sc, robot, f"{controller_kind(sc.controller)} law, file {os.path.basename(path)}"))
    return (*chosen, *extra)


def _argv(args) -> list[str]:
    out = ["frontier", "--n", str(args.n), "--seed", str(args.seed), "--slope-error", str(args.slope_error)]
    for flag in ("scenarios", "params", "json", "plot", "devices"):
        if getattr(args, flag) is not None:
            out += [f"--{flag}", str(getattr(args, flag))]
    return out


def run(args) -> int:
    from ..plot.frontier import frontier_figure  # noqa: PLC0415 (matplotlib only when drawing)

    for option, path, suffix in (("--json", args.json, ".json"), ("--plot", args.plot, ".png")):
        if path is not None:
            check_output_path(option, path, suffixes=(suffix,))
    if args.from_json is not None:
        try:
            with open(args.from_json) as fh:
                doc = json.load(fh)
        except (OSError, ValueError) as err:
            raise InputError(f"--from={args.from_json}: cannot read a frontier JSON ({err})") from None
        if not isinstance(doc, dict) or "rows" not in doc or "settings" not in doc:
            raise InputError(f"--from={args.from_json}: not a frontier JSON (no settings and rows)")
    else:
        entries = _entries(args.scenarios, args.params)
        frontier_studies(entries, n=args.n, seed=args.seed, slope_error=args.slope_error)  # checked before compiling
        devices = _devices(args.devices)
        if isinstance(devices, int):
            _reexec(args, devices, _argv(args))
        doc = frontier(entries, n=args.n, seed=args.seed, slope_error=args.slope_error, devices=devices)
        command = "jaxbrach " + " ".join(shlex.quote(a) for a in (args.argv or sys.argv[1:]))
        doc["provenance"] = provenance_now(command)
    if args.json is not None:
        write_json(doc, args.json)
    print(markdown(doc))
    if args.json is not None:
        print(f"wrote {args.json}")
    if args.plot is not None:
        print(f"wrote {frontier_figure(doc, args.plot)}")
    return 0


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "frontier",
        help="held-out success of the shipped climbs against slope, and what binds at the steep end",
        description="Study every shipped climb on held-out draws under the robustness protocol "
        "(+-5 %% mass, inertia, COM, start within +-0.05 rad), and again with the member's slope "
        "perturbed too; print a Markdown table, write the JSON and the frontier figure.",
        epilog=EXAMPLES,
    )
    p.add_argument("--n", type=int, default=1000, help="rollouts per study (default %(default)s)")
    p.add_argument("--seed", type=int, default=SEED, help="held-out seed (default %(default)s)")
    p.add_argument(
        "--slope-error", type=float, default=SLOPE_ERROR, help="rad, +- slope perturbation (default %(default)s)"
    )
    p.add_argument("--scenarios", help="comma-separated subset of the shipped climbs (default: all)")
    p.add_argument(
        "--params",
        help="comma-separated parameter files to study as well, each its own series (default: none)",
    )
    p.add_argument("--json", help="write the measurements here (default: not written)")
    p.add_argument("--plot", help="write the figure here, .png (default: not drawn)")
    p.add_argument(
        "--from",
        dest="from_json",
        help="draw from a saved frontier JSON instead of running (default: run the studies)",
    )
    p.add_argument("--devices", type=int, help="CPU devices to shard over (default: every core)")
    p.set_defaults(func=run)
