"""``jaxbrach bench``: throughput and memory against the peers (:mod:`jaxbrach.bench.throughput`).

The benchmark runs in a fresh Python process with ``XLA_FLAGS`` set to one forced host device per
core (to shard the batch): JAX reads it when its backend starts, which this process has already
done. The peers (SciPy, diffrax) are the ``bench`` extra.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys

from ..core.errors import InputError
from ..io.atomic import check_output_path, make_parent

DEVICES_FLAG = "--xla_force_host_platform_device_count"


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "bench",
        help="rollout throughput and memory against SciPy, NumPy and diffrax",
        description="Measure hybrid-rollout throughput (rollout-steps per second), compile time and peak memory of "
        "jaxbrach against peer implementations (SciPy solve_ivp, a NumPy RK4, diffrax) on climb-fl.",
        epilog="examples:\n  jaxbrach bench --quick\n  jaxbrach bench --json > out/bench.json\n"
        "  jaxbrach bench --plot out/throughput.png\n\n"
        "Needs the bench extra: pip install 'jaxbrach[bench]'. --plot: a missing folder is created; a path\n"
        "under a file or in a folder that cannot be written is refused before the benchmark runs.",
    )
    p.add_argument("--json", action="store_true", help="print the report as one JSON object (default: a table)")
    p.add_argument(
        "--quick", action="store_true", help="a small run, under a minute on 2 cores (default: the full sweep)"
    )
    p.add_argument(
        "--plot",
        metavar="FILE",
        help="write throughput against batch size to FILE (.png, .pdf or .svg; default: no figure)",
    )
    p.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)  # the tests' smoke run
    p.set_defaults(func=_bench)


def _bench(args) -> int:
    for module in ("scipy", "diffrax"):
        if importlib.util.find_spec(module) is None:
            raise InputError(f"the benchmark needs {module}: pip install 'jaxbrach[bench]'")
    check_output_path("--plot", args.plot, suffixes=(".png", ".pdf", ".svg"))
    flags = [f for f, on in (("--json", args.json), ("--quick", args.quick), ("--tiny", args.tiny)) if on]
    if args.plot:
        flags += ["--plot", make_parent(args.plot)]  # the benchmark writes into an existing folder
    env = dict(os.environ)
    if DEVICES_FLAG not in env.get("XLA_FLAGS", ""):
        env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} {DEVICES_FLAG}={os.cpu_count() or 1}".strip()
    return subprocess.call([sys.executable, "-m", "jaxbrach.bench.throughput", *flags], env=env)
