"""``jaxbrach demo`` (``make demo``): the seed's experiments, their figures, a results table and a
sensitivity study.

    jaxbrach demo --out out

For every scenario: ``<name>-panels.png`` (theta, alpha and torque against time) and
``<name>-configurations.png`` (stick figures along the member); ``climb-fl.gif``. Then
``results.{csv,md,json}``: the seed's reported result beside ours, with the tolerance
checks of :data:`~jaxbrach.SEED_CHECKS`, and ``sensitivity.{csv,md,json}``: strides made by ``climb-fl`` and ``climb-smc`` for
omega in 3.0..4.0 rad/s under each impact model and swap mode, the choices the seed leaves open.
Each sweep over omega is one ``vmap``-ed, compiled call.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from ..io.atomic import check_output_path, write_text
from ..io.records import summary_record
from ..io.scenarios import SCENARIOS, SEED_CHECKS, scenario
from ..plot import figures as _plot
from ..sim.config import FAILURES, cast
from ..sim.rollout import simulate
from .run import PLOT_STEP

ANIMATED = "climb-fl"
OMEGAS = (3.0, 3.25, 3.5, 3.75, 4.0)  # rad/s, climbing oscillator frequencies swept
SWEPT = ("climb-fl", "climb-smc")
SWEEP_CAP = 16  # strides: a sweep rollout runs until this many grasps, a failure, or the horizon


def _progress(message: str) -> None:
    print(f"[demo] {message}", file=sys.stderr, flush=True)


def _csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def _cell(value) -> str:
    text = ("yes" if value else "no") if isinstance(value, bool) else str(value)
    return text.replace("|", "\\|")


def _markdown(rows: list[dict], columns: dict[str, str]) -> str:
    lines = ["| " + " | ".join(columns.values()) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(_cell(row[k]) for k in columns) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def _ours(r: dict) -> str:
    if r["strides"] == 0:
        return f"no grasp ({r['failure']} at {r['end_time']:.2f} s), peak {r['max_abs_torque']:.2f} N m"
    if r["strides"] == 1:
        return (
            f"bar at {r['first_grasp_time']:.3f} s, peak {r['max_abs_torque']:.2f} N m, "
            f"{r['stride_lengths'][0]:.3f} m from the handhold"
        )
    end = "" if r["success"] else f", then {r['failure']}"
    return (
        f"{r['strides']} strides in {r['end_time']:.2f} s{end}, peak {r['max_abs_torque']:.2f} N m, "
        f"climbed {r['climb']:.3f} m"
    )


def run_scenarios(out: str) -> list[dict]:
    """Simulate every scenario with a trace; draw it; return one results row per scenario."""
    rows = []
    for k, (name, sc) in enumerate(SCENARIOS.items()):
        start = time.perf_counter()
        config = dataclasses.replace(sc.config, output="trace", decimate=max(1, round(PLOT_STEP / sc.config.dt)))
        params = sc.params()
        summary, trace = simulate(config, params, jnp.asarray(sc.q0, jnp.float32))
        rec = summary_record(name, summary)
        title = f"{name}: {sc.summary}"
        _plot.plot_panels(summary, trace, params, title=title, path=os.path.join(out, f"{name}-panels.png"))
        _plot.plot_configurations(
            summary, trace, params, config, title=title, path=os.path.join(out, f"{name}-configurations.png")
        )
        if name == ANIMATED:
            _plot.animate_rollout(summary, trace, params, config, os.path.join(out, f"{name}.gif"), title=title)
        checks = [(label, bool(test(rec))) for label, test in SEED_CHECKS.get(name, [])]
        rows.append(
            {
                "scenario": name,
                "seed_reports": sc.seed_result,
                "ours": _ours(rec),
                "strides": rec["strides"],
                "first_grasp_time_s": rec["first_grasp_time"],
                "max_abs_torque_Nm": rec["max_abs_torque"],
                "first_stride_m": rec["stride_lengths"][0] if rec["stride_lengths"] else None,
                "climb_m": rec["climb"],
                "success": rec["success"],
                "failure": rec["failure"],
                "checks": "; ".join(f"{label}: {'yes' if ok else 'NO'}" for label, ok in checks),
                "meets_seed": all(ok for _, ok in checks),
                "notes": sc.notes,
                "record": rec,
            }
        )
        _progress(
            f"{k + 1}/{len(SCENARIOS)} {name}: {rows[-1]['ours']} "
            f"[{'meets the seed' if rows[-1]['meets_seed'] else 'DIFFERS from the seed'}] "
            f"({time.perf_counter() - start:.1f} s)"
        )
    return rows


def sweep(name: str, impact: str, swap: str, omegas=OMEGAS) -> list[dict]:
    """Strides made by scenario ``name`` for each climbing ``omega``, one vmapped call."""
    sc = scenario(name)
    config = dataclasses.replace(sc.config, impact=impact, swap=swap, target_strides=SWEEP_CAP)
    params = sc.params()
    batch = len(omegas)
    batched = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch,) + jnp.shape(x)), cast(params, jnp.float32))
    osc = batched.oscillator
    omega = jnp.broadcast_to(jnp.asarray(omegas, jnp.float32)[:, None], osc.omega.shape)
    batched = dataclasses.replace(batched, oscillator=dataclasses.replace(osc, omega=omega))
    q0 = jnp.broadcast_to(jnp.asarray(sc.q0, jnp.float32), (batch, 2))
    summary = jax.tree.map(np.asarray, simulate(config, batched, q0, params_batched=True))
    return [
        {
            "scenario": name,
            "impact": impact,
            "swap": swap,
            "omega": float(w),
            "strides": int(summary.strides[i]),
            "ended": "cap" if summary.success[i] else FAILURES[int(summary.failure[i])].replace("timeout", "horizon"),
            "end_time_s": float(summary.end_time[i]),
            "max_abs_torque_Nm": float(summary.max_abs_torque[i]),
        }
        for i, w in enumerate(omegas)
    ]


def run_sensitivity() -> list[dict]:
    rows = []
    combos = [(n, i, s) for n in SWEPT for i in ("plastic", "arrest") for s in ("physical", "relabel")]
    for k, (name, impact, swap) in enumerate(combos):
        start = time.perf_counter()
        part = sweep(name, impact, swap)
        rows += part
        made = ", ".join(f"{r['omega']:g}: {r['strides']}" for r in part)
        _progress(
            f"sensitivity {k + 1}/{len(combos)} {name} impact={impact} swap={swap}: strides by "
            f"omega {{{made}}} ({time.perf_counter() - start:.1f} s)"
        )
    return rows


def _sensitivity_markdown(rows: list[dict]) -> str:
    head = ["scenario", "impact", "swap"] + [f"omega {w:g}" for w in OMEGAS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    keys = sorted(
        {(r["scenario"], r["impact"], r["swap"]) for r in rows},
        key=lambda k: (SWEPT.index(k[0]), k[1] != "plastic", k[2] != "physical"),
    )
    for key in keys:
        cells = []
        for w in OMEGAS:
            r = next(r for r in rows if (r["scenario"], r["impact"], r["swap"]) == key and r["omega"] == w)
            ended = "" if r["ended"] in ("cap", "horizon") else f" ({r['ended'].replace('_', ' ')})"
            cells.append(f"{r['strides']}{ended}")
        lines.append("| " + " | ".join(list(key) + cells) + " |")
    return "\n".join(lines) + "\n"


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "demo",
        help="the seed's experiments: figures, a results table and a sensitivity study",
        description="Run every named scenario of the seed's experiments; write their figures, a results table "
        "(the seed's reported result beside ours, checked) and a sensitivity study over omega to OUT.",
        epilog="examples:\n  jaxbrach demo\n  jaxbrach demo --out out/demo --no-sensitivity\n\n"
        "--out: a missing folder is created; a path under a file or a folder that cannot be written\n"
        "is refused before anything runs.",
    )
    p.add_argument("--out", default="out", help="output folder, created if missing (default: %(default)s)")
    p.add_argument(
        "--no-sensitivity",
        action="store_true",
        help="skip the sensitivity study over omega (default: run it)",
    )
    p.set_defaults(func=demo)


def demo(args) -> int:
    check_output_path("--out", args.out, folder=True)
    os.makedirs(args.out, exist_ok=True)
    start = time.perf_counter()

    rows = run_scenarios(args.out)
    columns = {
        "scenario": "scenario",
        "seed_reports": "seed reports",
        "ours": "ours (computed)",
        "checks": "checks",
        "meets_seed": "meets the seed",
    }
    flat = [{k: v for k, v in r.items() if k != "record"} for r in rows]
    write_text(os.path.join(args.out, "results.csv"), _csv(flat))
    write_text(os.path.join(args.out, "results.md"), _markdown(flat, columns))
    write_text(os.path.join(args.out, "results.json"), json.dumps(rows, indent=1) + "\n")
    print(_markdown(flat, columns))

    if not args.no_sensitivity:
        sens = run_sensitivity()
        table = _sensitivity_markdown(sens)
        note = (
            f"Strides made by `omega` (rad/s) until {SWEEP_CAP} grasps, the scenario's horizon, or a "
            "failure (named in brackets), from `jaxbrach demo`.\n\n"
        )
        write_text(os.path.join(args.out, "sensitivity.csv"), _csv(sens))
        write_text(os.path.join(args.out, "sensitivity.md"), note + table)
        write_text(os.path.join(args.out, "sensitivity.json"), json.dumps(sens, indent=1) + "\n")
        print(table)
    differ = [r["scenario"] for r in rows if not r["meets_seed"]]
    if differ:
        _progress(f"WARNING: these differ from the seed's reported result: {', '.join(differ)}")
    _progress(f"done in {time.perf_counter() - start:.0f} s; wrote {os.path.abspath(args.out)}")
    return 0
