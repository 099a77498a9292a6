"""The sweep's report: its Markdown table, its files (JSON, CSV, Markdown) and its figure."""

from __future__ import annotations

import csv
import io
import json
import os

import numpy as np

import jaxbrach as jb

FIELDS = (
    "slope",
    "strides",
    "success",
    "mean_stride",
    "climb_rate",
    "max_abs_torque",
    "objective",
    "search",
    "gradient_objective",
    "random_objective",
    "seed_objective",
    "success_rate",
    "params_file",
)


def _rate(h) -> str:
    return "-" if h is None else f"{h['success_rate']:.1%} [{h['ci_low']:.1%}, {h['ci_high']:.1%}]"


def table(report: dict) -> str:
    """Markdown tables of a sweep report: the main arm's results, then held-out success per arm."""
    k = report["task"]["strides"]
    lines = [
        f"| slope (rad) | strides (of {k}) | mean stride (m) | climb rate (m/s) | peak torque (N m) "
        "| J (search) | J gradient | J random | J seed | held-out success |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in report["results"]:
        lines.append(
            f"| {r['slope']:.3f} | {r['strides']} | {r['mean_stride']:.3f} | {r['climb_rate']:.3f} "
            f"| {r['max_abs_torque']:.2f} | {r['objective']:.3f} ({r['search']}) "
            f"| {r['gradient_objective']:.3f} | {r['random_objective']:.3f} "
            f"| {r['seed_objective']:.3f} | {_rate(r.get('heldout'))} |"
        )
    best = report["highest_slope"]
    g = report["gradient_beats_random"]
    task = report["task"]
    swings = task.get("max_swings")
    kind = "single-swing strides" if swings == 1 else "strides" if swings is None else f"strides of <= {swings} swings"
    lines += [
        "",
        f"Highest slope with {k} {kind} (nominal replay at dt = {task['file_dt'] * 1e3:g} ms): "
        f"{'none' if best is None else f'{best:.3f} rad'}. Main arm: {task['main_arm']}. "
        f"Gradient tuning beats random search on {g['wins']} of {g['slopes']} slopes "
        f"({g['ties']} ties) at {report['budget']['rollouts_per_slope']} rollouts per slope.",
    ]
    if task.get("holdout"):
        arms = list(report["arms"])
        lines += [
            "",
            f"Held-out success (n = {task['holdout']}, seed {task['holdout_seed']}, "
            f"{task['holdout_protocol']}, dt = {task['file_dt'] * 1e3:g} ms; 95 % Wilson interval; "
            "nominal replay strides in parentheses):",
            "",
            "| slope (rad) | " + " | ".join(arms) + " |",
            "|---|" + "---|" * len(arms),
        ]
        for i, r in enumerate(report["results"]):
            cells = [f"{_rate(report['arms'][a][i].get('heldout'))} ({report['arms'][a][i]['strides']})" for a in arms]
            lines.append(f"| {r['slope']:.3f} | " + " | ".join(cells) + " |")
        if report.get("seed_heldout"):
            lines += [
                "",
                f"The seed's climb-fl (0.1 rad, as the seed runs it: 6 strides, no swing limit), "
                f"same protocol: {_rate(report['seed_heldout'])}.",
            ]
    return "\n".join(lines) + "\n"


def write(report: dict, out: str) -> None:
    """``sweep.json``, ``sweep.csv``, ``sweep.md`` and ``sweep.png`` in ``out`` (atomic writes)."""
    jb.write_text(os.path.join(out, "sweep.json"), json.dumps(report, indent=1) + "\n")
    buf = io.StringIO()
    names = list(FIELDS) + [f"param_{k}" for k in report["results"][0]["params"] if k != "gain"] + ["replay"]
    w = csv.writer(buf)
    w.writerow(names)
    for r in report["results"]:
        row = [r.get(f, "") for f in FIELDS]
        row += [";".join(map(str, v)) if isinstance(v, list) else v for k, v in r["params"].items() if k != "gain"]
        w.writerow(row + [r["replay"]])
    jb.write_text(os.path.join(out, "sweep.csv"), buf.getvalue())
    jb.write_text(os.path.join(out, "sweep.md"), table(report))
    figure(report, os.path.join(out, "sweep.png"))


def figure(report: dict, path: str) -> None:
    """Held-out success against slope per arm (95 % intervals; the seed's at 0.1 rad; without a
    held-out evaluation the nominal climb rate), and the main arm's strides (nominal replay)
    against the random-search baseline's own pick."""
    import matplotlib  # noqa: PLC0415 (only when a figure is written)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    res, rnd = report["results"], report["random_search"]
    slopes = np.array([r["slope"] for r in res])
    fig, (a, b) = plt.subplots(1, 2, figsize=(10.5, 3.9))
    if report["task"].get("holdout"):
        width = 0.012 * (len(report["arms"]) - 1)
        for j, (arm, recs) in enumerate(report["arms"].items()):
            h = [r["heldout"] for r in recs]
            rate = np.array([x["success_rate"] for x in h])
            err = np.clip(
                [[x["success_rate"] - x["ci_low"] for x in h], [x["ci_high"] - x["success_rate"] for x in h]], 0, 1
            )
            a.errorbar(slopes + (j * 0.012 - width / 2), rate, yerr=err, fmt="o-", capsize=2, label=arm)
        if report.get("seed_heldout"):
            x = report["seed_heldout"]
            a.errorbar(
                [0.1],
                [x["success_rate"]],
                yerr=np.clip([[x["success_rate"] - x["ci_low"]], [x["ci_high"] - x["success_rate"]]], 0, 1),
                fmt="k*",
                ms=9,
                capsize=2,
                label="seed's climb-fl",
            )
        a.set_ylim(-0.03, 1.03)
        a.set_ylabel(f"held-out success (n = {report['task']['holdout']})")
        a.set_title(report["task"]["holdout_protocol"], fontsize=8)
        a.legend(fontsize=7, loc="lower left")
    else:  # no held-out evaluation: the climb rate of the nominal successes
        a.plot(slopes, [r["climb_rate"] if r["success"] else np.nan for r in res], "o-")
        a.set_ylabel("climb rate (m/s), nominal successes")
    a.set_xlabel("slope (rad)")
    b.plot(slopes, [r["strides"] for r in res], "o-", label=f"{report['task']['main_arm']} (the better search's pick)")
    b.plot(slopes, [r["strides"] for r in rnd], "s--", label="random search (same budget)")
    b.set_xlabel("slope (rad)")
    b.set_ylabel("strides made, nominal replay")
    b.set_ylim(-0.2, report["task"]["strides"] + 0.2)
    b.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    jb.save_figure(fig, path)
