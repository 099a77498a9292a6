"""``jaxbrach closed-loop``: AcroMonk's TVLQR stride from the hardware's logged release states on the
URDF's robot and on the identified one, against the ``BF_tvlqr`` logs
(:mod:`jaxbrach.acromonk.closed_loop`): numbers (JSON, table) and a figure."""

from __future__ import annotations

import json
import os

from ..core.errors import InputError
from ..io.atomic import check_output_path, write_json

HELP_EPILOG = """examples:
  jaxbrach identify --out out/acromonk
  jaxbrach closed-loop --identified out/acromonk

Reads DIR/identified.json (the robot) and DIR/report.json (its sensor offsets), both written by
jaxbrach identify; writes DIR/closed_loop.json and DIR/closed_loop.png. Runs in float64."""


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "closed-loop",
        help="AcroMonk's TVLQR stride simulated from the hardware's release states, against its logs",
        description="Fly AcroMonk's BF TVLQR stride (its repository's trajectory and gains) in the simulator "
        "from every logged release state of the hardware's BF_tvlqr strides, on the URDF's robot and on the "
        "identified one, and compare stride time, release and grasp states and the swing with the logs.",
        epilog=HELP_EPILOG,
    )
    p.add_argument("--identified", required=True, metavar="DIR", help="jaxbrach identify's output folder (required)")
    p.add_argument("--json", action="store_true", help="print the numbers as one JSON object (default: a table)")
    p.set_defaults(func=_closed_loop)


def table(result: dict) -> str:
    """One line per robot and stride: stride time, grasp angles and the swing's RMS angle error (rad),
    simulated against the hardware (angles as the hardware reads them)."""
    lines = [
        "robot       stride                 hw t [s]  sim t [s]  hw grasp (q1, q2)    sim grasp (q1, q2)   "
        "swing RMS (q1, q2)"
    ]
    for robot, rows in result["robots"].items():
        for r in rows:
            sim_t = f"{r['sim_time']:.3f}" if r["grasped"] else "none"
            hw, sim = r["hardware_grasp"], r["sim_grasp"]
            lines.append(
                f"{robot:<11} {r['stride']:<22} {r['hardware_time']:8.3f}  {sim_t:>9}  "
                f"({hw[0]:+.3f}, {hw[1]:+.3f})     ({sim[0]:+.3f}, {sim[1]:+.3f})     "
                f"({r['swing_rms'][0]:.3f}, {r['swing_rms'][1]:.3f})"
            )
    return "\n".join(lines) + "\n"


def _closed_loop(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    from ..acromonk import closed_loop as cl
    from ..acromonk.robot import URDF_OFFSETS, acromonk_robot
    from ..io.params_file import load_params, provenance_now

    folder = args.identified
    report_path = os.path.join(folder, "report.json")
    check_output_path("--identified", folder, folder=True)
    sc = load_params(os.path.join(folder, "identified.json"))
    try:
        with open(report_path) as fh:
            parameters = json.load(fh)["parameters"]
        offsets = (float(parameters["shoulder_offset"]), float(parameters["elbow_offset"]))
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise InputError(f"--identified: {report_path}: no sensor offsets ({err})") from None
    flights = {"URDF": cl.fly(acromonk_robot(), URDF_OFFSETS), "identified": cl.fly(sc.robot, offsets)}
    command = "jaxbrach " + " ".join(args.argv or ["closed-loop", "--identified", folder])
    provenance = provenance_now(command)
    result = {"robots": cl.numbers(flights), "offsets": {"URDF": URDF_OFFSETS, "identified": offsets}}
    result["provenance"] = provenance
    write_json(os.path.join(folder, "closed_loop.json"), result)
    caption = f"{command}, {provenance['created'][:10]}, commit {str(provenance.get('commit') or 'unknown')[:7]}"
    cl.figure(flights, os.path.join(folder, "closed_loop.png"), caption)
    print(json.dumps(result, indent=1) if args.json else table(result))
    return 0
