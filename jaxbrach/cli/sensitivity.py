"""``jaxbrach grad NAME | --params FILE --wrt lam1,omega``: Jacobian of each stride length and grasp time.

Takes the same scenario overrides as ``jaxbrach run`` (applied by the same code), validates
every value and the ``--wrt`` names before anything is compiled, and prints a table or one
JSON object whose rows are the strides made and whose columns follow ``--wrt``.
"""

from __future__ import annotations

import dataclasses
import json
import re

import jax
import jax.numpy as jnp
import numpy as np

from ..core.errors import check_memory
from ..sim.config import cast
from ..studies.sensitivity import check_names, jacobian
from . import run as _cli_run

CHECKPOINT_BYTES = 4096  # about: bytes of the rollout state kept per checkpointed chunk in reverse mode


def add_parser(subparsers) -> None:
    """Register ``grad`` on the ``jaxbrach`` command."""
    p = subparsers.add_parser(
        "grad",
        help="Jacobian of stride lengths and grasp times w.r.t. gains and oscillator parameters",
        description="Compute the derivatives of each stride length (m) and grasp time (s) with respect "
        "to the --wrt parameters (each shifted by the same amount on every stride), exact for the "
        "simulator (grasps located inside the step). Overrides as for `jaxbrach run`; values that "
        "start with '-' may be written --q0=-0.6,-1.2.",
        epilog="examples:\n  jaxbrach grad climb-fl --wrt lam1,omega\n"
        "  jaxbrach grad climb-fl --wrt lam1,lam2,alpha0,nu0,omega --x64 --json\n"
        "  jaxbrach grad --params out/climb.json --wrt nu0 --mode reverse",
    )
    p._negative_number_matcher = re.compile(r"^-\.?\d")  # "-0.6,-1.2" is a value, as for run
    _cli_run.add_source(p, "differentiate")
    p.add_argument(
        "--wrt",
        required=True,
        metavar="NAMES",
        help="required, comma-separated: the controller's gains (lam1, lam2 | lam1, k0, c2, eps) and "
        "alpha0, nu0, omega (no default)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object (default: a text table)")
    p.add_argument("--x64", action="store_true", help="differentiate in float64 (default: float32)")
    p.add_argument(
        "--mode",
        choices=("forward", "reverse"),
        default="forward",
        help="forward (jax.jacfwd) or reverse (jax.jacrev over checkpointed chunks); default %(default)s",
    )
    _cli_run.add_overrides(p)
    p.set_defaults(func=_grad, plot=None, animate=None, save_params=None)  # build_run also checks run's outputs


def _rows(values, jac, k):
    return [float(v) for v in values[:k]], [[float(x) for x in row] for row in jac[:k]]


def grad_record(name: str, sens) -> dict:
    """The JSON-ready record of a :class:`~jaxbrach.Sensitivity` (rows: strides made)."""
    v = jax.tree.map(np.asarray, sens.values)
    d = jax.tree.map(np.asarray, sens.jacobian)
    k = int(sens.strides)
    lengths, d_lengths = _rows(v.stride_lengths, d.stride_lengths, k)
    times, d_times = _rows(v.grasp_times, d.grasp_times, k)
    return {
        "scenario": name,
        "wrt": list(sens.wrt),
        "strides": k,
        "stride_lengths": lengths,
        "d_stride_lengths": d_lengths,
        "grasp_times": times,
        "d_grasp_times": d_times,
        "climb": float(v.climb),
        "d_climb": [float(x) for x in d.climb],
        "max_abs_torque": float(v.max_abs_torque),
        "d_max_abs_torque": [float(x) for x in d.max_abs_torque],
    }


def _report(rec: dict) -> str:
    wrt = rec["wrt"]
    head = "".join(f"  d/d{w:<8}" for w in wrt)
    lines = [f"{rec['scenario']}: {rec['strides']} strides; derivatives per unit of each parameter"]
    for label, key, unit in (("stride length", "stride_lengths", "m"), ("grasp time", "grasp_times", "s")):
        lines.append(f"  stride  {label + ' [' + unit + ']':>17}{head}")
        for k, (value, row) in enumerate(zip(rec[key], rec["d_" + key])):
            lines.append(f"  {k + 1:>6}  {value:>17.6f}" + "".join(f"  {x:>+10.4e}" for x in row))
    for label, key in (("climb [m]", "climb"), ("peak |tau| [N m]", "max_abs_torque")):
        lines.append(f"  {label:>24}  {rec[key]:.6f}" + "".join(f"  {x:>+10.4e}" for x in rec["d_" + key]))
    return "\n".join(lines)


def _grad(args) -> int:
    if args.x64:
        jax.config.update("jax_enable_x64", True)  # before any of this run's arrays exist
    sc = _cli_run.build_run(args)
    params = sc.params()
    wrt = check_names(params, [w.strip() for w in args.wrt.split(",")], "--wrt")
    dtype = jnp.float64 if args.x64 else jnp.float32
    config = sc.config
    if args.mode == "reverse":
        config = dataclasses.replace(config, checkpoint=True)
        chunks = config.n_chunks  # reverse mode keeps a state per checkpointed chunk
        check_memory("--mode reverse", chunks * CHECKPOINT_BYTES, f"{chunks:,} checkpointed chunks of the horizon")
    sens = jacobian(config, cast(params, dtype), jnp.asarray(sc.q0, dtype), wrt, mode=args.mode)
    rec = grad_record(sc.name, sens)
    print(json.dumps(rec) if args.json else _report(rec))
    return 0
