"""``jaxbrach identify``: AcroMonk's physical parameters fitted to its hardware logs
(:mod:`jaxbrach.acromonk.identify`), a parameter file of the identified robot and a report."""

from __future__ import annotations

import json
import os
import time

from ..io.atomic import check_output_path, write_json, write_text

HELP_EPILOG = """examples:
  jaxbrach identify --out out/acromonk
  jaxbrach identify --out out/acromonk --json

Writes DIR/identified.json (a parameter file: jaxbrach run --params, jaxbrach montecarlo --params),
DIR/urdf.json (the same scenario with the URDF's robot), DIR/report.json and DIR/report.md.
The split of the logs is fixed (docs/acromonk.md). Runs in float64."""


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "identify",
        help="fit AcroMonk's parameters to its hardware logs",
        description="Fit AcroMonk's inertial and friction parameters, its rotor and its sensor offsets to the "
        "training strides of its hardware logs by gradient through the simulator (multiple shooting, "
        "Levenberg-Marquardt), and report the replay errors of the URDF's and the identified robot on the "
        "training and held-out strides.",
        epilog=HELP_EPILOG,
    )
    p.add_argument(
        "--out", required=True, metavar="DIR", help="folder for the parameter files and the report (required)"
    )
    p.add_argument("--json", action="store_true", help="print the report as one JSON object (default: a table)")
    p.set_defaults(func=_identify)


def report_text(report: dict) -> str:
    """The report as a Markdown table: each log's median elbow / shoulder RMS (rad) per horizon."""
    lines = ["| split | log | robot | " + " | ".join(f"{h} s elbow / shoulder" for h in report["horizons"]) + " |"]
    lines.append("|" + "---|" * (3 + len(report["horizons"])))
    for split in ("held_out", "train"):
        for log, robots in report[split].items():
            for robot in ("urdf", "identified"):
                cells = [
                    f"{robots[robot][h]['elbow_rms']:.3f} / {robots[robot][h]['shoulder_rms']:.3f}"
                    for h in report["horizons"]
                ]
                lines.append(f"| {split} | {log} | {robot} | " + " | ".join(cells) + " |")
    params = ", ".join(f"{k} {v:.4g}" for k, v in report["parameters"].items())
    determined = ", ".join(
        f"{k} {v:.4g} (URDF {report['determined']['urdf'][k]:.4g})"
        for k, v in report["determined"]["identified"].items()
    )
    goals = report["goals"]
    checks = []
    for k, goal in goals["goals"].items():
        missed = [f"{log} ({c[k]['rms']:.3f})" for log, c in goals["held_out"].items() if not c[k]["met"]]
        checks.append(
            f"{k.split('_')[0]} <= {goal:g} rad {'met on every log' if not missed else 'missed on ' + ', '.join(missed)}"
        )
    verdict = f"goals at {goals['horizon']} s, held out: " + "; ".join(checks)
    if goals["limits"]:
        verdict += f". What limits it: {goals['limits']}"
    return (
        "\n".join(lines)
        + f"\n\n{verdict}\nparameters: {params}\ndetermined: {determined}\nfit: {report['seconds']:.1f} s\n"
    )


def _identify(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    from ..acromonk import identify as idf
    from ..acromonk.robot import URDF_OFFSETS, acromonk_robot, acromonk_scenario
    from ..io.params_file import provenance_now, save_params

    check_output_path("--out", args.out, folder=True)
    os.makedirs(args.out, exist_ok=True)
    start = time.perf_counter()
    result = idf.fit()
    fitted = result.physical
    command = "jaxbrach " + " ".join(args.argv or ["identify", "--out", args.out])
    robots = {"urdf": (acromonk_robot(), URDF_OFFSETS), "identified": (fitted.robot, fitted.offsets)}
    report = {"held_out": {}, "train": {}}
    for split, logs in (("held_out", idf.HELD_OUT), ("train", idf.TRAIN)):
        errors = {label: idf.horizon_errors(robot, offsets, logs) for label, (robot, offsets) in robots.items()}
        floor = idf.noise_floor(logs)
        report[split] = {log: {label: errors[label][log] for label in robots} | {"noise": floor[log]} for log in logs}
    report |= {
        "goals": idf.goal_checks(report["held_out"], result.seconds),
        "parameters": {k: float(v) for k, v in idf.values(fitted).items()},
        "determined": {
            label: {k: float(v) for k, v in idf.determined(physical).items()}
            for label, physical in (("urdf", idf.Physical(*robots["urdf"])), ("identified", fitted))
        },
        "seconds": result.seconds,
        "fit": {"loss_start": result.loss_start, "loss_end": result.loss_end, "steps": result.steps},
        "horizons": list(idf.HORIZONS),
        "split": {"train": idf.TRAIN, "held_out": idf.HELD_OUT},
        "total_seconds": time.perf_counter() - start,
    }
    provenance = provenance_now(command, fit_seconds=result.seconds)
    offsets = tuple(float(x) for x in fitted.offsets)
    save_params(
        os.path.join(args.out, "identified.json"),
        acromonk_scenario(fitted.robot, name="acromonk-identified", offsets=offsets),
        provenance,
    )
    save_params(os.path.join(args.out, "urdf.json"), acromonk_scenario(name="acromonk-urdf"), provenance)
    write_json(os.path.join(args.out, "report.json"), report)
    write_text(os.path.join(args.out, "report.md"), report_text(report))
    print(json.dumps(report, indent=1) if args.json else report_text(report))
    return 0
