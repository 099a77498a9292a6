"""``jaxbrach bench``: throughput and memory against the peers (benchmarks/throughput.py).

The benchmark runs in a fresh Python process: it sets ``XLA_FLAGS`` (one forced host device per
core, to shard the batch) before JAX is imported, which this process has already done. The
script lives in the source checkout, and its peers (SciPy, diffrax) are the ``bench`` extra.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys

from ._errors import InputError

SCRIPT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks", "throughput.py")


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("bench", help="rollout throughput and memory against scipy, NumPy, diffrax")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument("--quick", action="store_true", help="a small run (under a minute)")
    p.add_argument("--plot", metavar="FILE", help="write throughput against batch size to FILE")
    p.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)  # the tests' smoke run
    p.set_defaults(func=_bench)


def _bench(args) -> int:
    if not os.path.isfile(SCRIPT):
        raise InputError(f"benchmark script not found at {SCRIPT}; run from a source checkout of jaxbrach")
    for module in ("scipy", "diffrax"):
        if importlib.util.find_spec(module) is None:
            raise InputError(f"the benchmark needs {module}: pip install 'jaxbrach[bench]'")
    if args.plot and not os.path.isdir(os.path.dirname(os.path.abspath(args.plot))):
        raise InputError(f"--plot {args.plot}: directory does not exist")
    flags = [f for f, on in (("--json", args.json), ("--quick", args.quick), ("--tiny", args.tiny)) if on]
    if args.plot:
        flags += ["--plot", args.plot]
    return subprocess.call([sys.executable, SCRIPT, *flags])
