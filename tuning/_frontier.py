"""The tail experiment: the steepest slope with K single-swing strides, with and without a tail.

The seed's hypothesis (its conclusion): a tail may let the brachiator climb members of greater
slope. :func:`frontier` tunes the two-link robot and each tailed robot of a grid with the same
nominal curriculum (:func:`~tuning.sweep`, same budget, same slopes, same seed, in one run) and
reports, per robot, the steepest slope whose tuned parameter file, replayed through ``jaxbrach
run --params``, makes all K strides (single-swing, from rest, no strike, both motors within
``u_max``). Tails are ``MASSxLENGTH`` (kg x m) tip masses (the centre of mass at the tip, radius of
gyration :data:`GYRATION`), added to the robot, and with ``equal_mass`` also taken from its links.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxbrach as jb
from jaxbrach import InputError

from ._sweep import sweep

GYRATION = 0.05  # m, a tail's radius of gyration about its centre of mass (a compact tip mass)


def parse_tails(text: str, option: str = "--tails") -> list[tuple[float, float]]:
    """``"0.3x0.5,0.6x0.5"`` -> ``[(0.3, 0.5), (0.6, 0.5)]`` (kg, m), each positive and finite."""
    out = []
    for item in text.split(","):
        parts = item.strip().split("x")
        try:
            mass, length = (float(p) for p in parts)
        except ValueError:
            raise InputError(f"{option} item {item!r} must be MASSxLENGTH (kg x m), e.g. 0.6x0.5") from None
        if not (0 < mass < math.inf and 0 < length < math.inf):
            raise InputError(f"{option} item {item!r}: mass and length must be positive finite numbers")
        out.append((mass, length))
    return out


def tail_of(mass: float, length: float) -> tuple[float, float, float, float]:
    """``(mass, inertia, length, com)`` of a tip-mass tail."""
    return (mass, mass * GYRATION**2, length, length)


FRICTIONLESS = (0.0, 0.0)  # a tail joint's (viscous, coulomb) friction in the frictionless runs


def _robots(tails, equal_mass, frictionless=()):
    """``[(label, tail or None, equal_mass, tail_friction)]``: the two-link robot, each tail added,
    each tail of ``equal_mass`` taken from the links, each of ``frictionless`` with a frictionless
    joint (``tail_friction`` ``None``: the elbow's friction)."""
    robots = [("two-link", None, False, None)]
    robots += [(f"tail {m:g} kg x {l:g} m", tail_of(m, l), False, None) for m, l in tails]
    robots += [(f"tail {m:g} kg x {l:g} m, equal mass", tail_of(m, l), True, None) for m, l in equal_mass]
    robots += [
        (f"tail {m:g} kg x {l:g} m, frictionless joint", tail_of(m, l), False, FRICTIONLESS) for m, l in frictionless
    ]
    return robots


def _folder(label: str) -> str:
    """``"tail 0.6 kg x 0.5 m, equal mass"`` -> ``"tail-0.6x0.5-equal"`` (``-free``: frictionless joint)."""
    return (
        label.replace(", equal mass", "-equal")
        .replace(", frictionless joint", "-free")
        .replace(" kg x ", "x")
        .replace(" m", "")
        .replace(" ", "-")
    )


def frontier(
    slopes,
    tails,
    *,
    equal_mass=(),
    frictionless=(),
    strides=5,
    u_max=5.0,
    beam=32,
    fan=128,
    seed=0,
    out=None,
    progress=True,
    joint_friction=True,
    tail_law="phase-locked",
    **sweep_options,
) -> dict:
    """Tune every robot on every slope (rad) with the same nominal budget; the JSON-ready report.

    ``tails``: ``[(mass, length)]`` (kg, m), each added to the robot; ``equal_mass``: tails
    (the same form) also run with their mass taken from the links; ``frictionless``: tails also
    run with a frictionless joint; ``joint_friction=False``: every robot without friction in any
    joint (a what-if: whether friction is what stops the climb); ``tail_law``: every tailed
    robot's law (a kind of :data:`~tuning._space.TAIL_LAW_SPACES`). Per robot: per slope the replayed strides, success, parameter
    file (``OUT/ROBOT/params/nominal-slope-X.json``) and its :func:`energy_budget`, and
    ``frontier``: the steepest slope with a success (``None`` if none). Each robot's sweep resumes from its checkpoints.
    ``sweep_options`` (e.g. ``restarts``, ``iterations``, ``duration``) go to every robot's
    :func:`~tuning.sweep` alike.
    """
    out = os.path.join("out", "frontier") if out is None else out
    slopes = [float(s) for s in slopes]
    report = {
        "slopes": slopes,
        "strides": strides,
        "u_max": u_max,
        "beam": beam,
        "fan": fan,
        "seed": seed,
        "gyration": GYRATION,
        "joint_friction": bool(joint_friction),
        "tail_law": tail_law,
        "robots": [],
    }
    t0 = time.perf_counter()
    for label, tail, equal, friction in _robots(tails, equal_mass, frictionless):
        if progress:
            print(f"frontier: {label}", file=sys.stderr, flush=True)  # progress: stdout is the report (--json)
        r = sweep(
            slopes,
            u_max=u_max,
            strides=strides,
            robust="none",
            compare=False,
            holdout=0,
            seed=seed,
            out=os.path.join(out, _folder(label)),
            beam=beam,
            fan=fan,
            progress=progress,
            tail=tail,
            equal_mass=equal,
            tail_friction=friction,
            joint_friction=joint_friction,
            tail_law="phase-locked" if tail is None else tail_law,
            **sweep_options,
        )
        rows = [
            {
                "slope": x["slope"],
                "strides": x["strides"],
                "success": x["success"],
                "failure": x["failure"],
                "max_abs_torque": x["max_abs_torque"],
                "max_abs_tail_torque": x.get("max_abs_tail_torque"),
                "mean_stride": x["mean_stride"],
                "params_file": x["params_file"],
                "replay": x["replay"],
                "energy": energy_budget(x["params_file"])["strides"],
            }
            for x in r["results"]
        ]
        made = [x["slope"] for x in rows if x["success"]]
        report["robots"].append(
            {
                "robot": label,
                "tail": None if tail is None else dict(zip(("mass", "inertia", "length", "com"), tail)),
                "equal_mass": equal,
                "tail_friction": None if friction is None else list(friction),
                "frontier": max(made) if made else None,
                "results": rows,
                "wall_s": r["wall_s"]["total"],
            }
        )
        write(report, out)  # after every robot: an interruption keeps what is done
    report["wall_s"] = time.perf_counter() - t0
    write(report, out)
    return report


def energy_budget(path: str) -> dict:
    """Where a replayed parameter file's energy goes, stride by stride (J; float32 as ``jaxbrach
    run`` replays it, every step sampled).

    ``E = T + V`` is the robot's mechanical energy with the potential measured from a fixed
    level (the first handhold), so a climb raises it. Per stride: ``gain`` (E at its end minus E
    at its start, the grasp's impact excluded), ``elbow`` and ``tail`` (the motors' work, the
    integral of ``tau * rate`` of their joints), ``friction`` (the rest, ``gain`` minus the
    work: what the joints' friction took; ``joints`` splits it into the holding wrist's, the
    elbow's and the tail joint's, each the integral of the friction torque, read as the
    difference of :func:`jaxbrach.bias` with and without friction, times the joint's rate) and
    ``impact`` (the jump of E at the grasp that ends it, <= 0). ``rise``: the handhold's rise
    over the stride (m), ``lift``: ``M g rise``.
    """
    sc = jb.load_params(path)
    config = dataclasses.replace(sc.config, output="trace", decimate=1)
    params = jb.cast(sc.params(), jnp.float32)
    _, tr = jb.simulate(config, params, jnp.asarray(sc.q0, jnp.float32))
    tr = jax.tree.map(
        lambda x: np.asarray(x, np.float64) if np.issubdtype(np.asarray(x).dtype, np.floating) else np.asarray(x), tr
    )
    robot = params.robot
    live = np.flatnonzero(tr.status == 0)  # samples while running (the rest repeat the end)
    n = min(int(live[-1]) + 2, len(tr.t)) if live.size else 1
    t, q, dq, support, handhold, stride = (x[:n] for x in (tr.t, tr.q, tr.dq, tr.support, tr.handhold, tr.stride))
    tau = tr.tau[:n].reshape(n, -1)
    mass = sum(float(link.mass) for link in robot.links) + (0.0 if robot.tail is None else float(robot.tail.mass))
    g = float(robot.gravity)
    e = np.asarray(jax.vmap(lambda a, b, c: jb.energy(robot, a, b, c))(q, dq, support)) + mass * g * handhold[:, 1]
    power = tau[:, 0] * dq[:, 1] + (tau[:, 1] * dq[:, 2] if tau.shape[1] > 1 else 0.0)
    elbow_power = tau[:, 0] * dq[:, 1]
    smooth = jb.without_friction(robot)
    friction = jax.vmap(lambda a, b, c: jb.bias(robot, a, b, c) - jb.bias(smooth, a, b, c))(q, dq, support)
    joint_power = -np.asarray(friction, np.float64) * dq  # (n, joints), W, <= 0
    strides = []
    for k in range(int(stride.max()) + 1):
        idx = np.flatnonzero(stride == k)
        a, b = int(idx[0]), int(idx[-1])
        if a == b:  # the stride that would follow the last grasp: the rollout ended there
            continue
        dt = np.diff(t[a : b + 1])
        mid = lambda x: 0.5 * (x[a:b] + x[a + 1 : b + 1])  # noqa: E731 (trapezoid rule)
        elbow = float(np.sum(dt * mid(elbow_power)))
        work = float(np.sum(dt * mid(power)))
        gain = float(e[b] - e[a])
        ended = b + 1 < n and stride[b + 1] == k + 1
        rise = float(handhold[b + 1, 1] - handhold[a, 1]) if ended else 0.0
        joints = [float(np.sum(dt * mid(joint_power[:, j]))) for j in range(joint_power.shape[1])]
        strides.append(
            {
                "stride": k,
                "duration": float(t[b] - t[a]),
                "gain": gain,
                "elbow": elbow,
                "tail": work - elbow,
                "friction": gain - work,
                "joints": joints,
                "impact": float(e[b + 1] - e[b]) if ended else 0.0,
                "grasped": bool(ended),
                "rise": rise,
                "lift": mass * g * rise,
            }
        )
    return {"params_file": path, "mass": mass, "strides": strides}


def table(report: dict) -> str:
    """Markdown: strides made per robot and slope, and each robot's frontier."""
    slopes = report["slopes"]
    k = report["strides"]
    lines = [
        "| robot | " + " | ".join(f"{s:g} rad" for s in slopes) + f" | steepest with {k} strides |",
        "|---|" + "---|" * (len(slopes) + 1),
    ]
    for r in report["robots"]:
        cells = [
            f"{x['strides']}" + ("" if x["success"] else f" ({x['failure'].replace('_', ' ')})") for x in r["results"]
        ]
        best = "none" if r["frontier"] is None else f"{r['frontier']:g} rad"
        lines.append(f"| {r['robot']} | " + " | ".join(cells) + f" | **{best}** |")
    return "\n".join(lines) + "\n"


ENERGY = ("elbow", "tail", "friction", "impact", "lift")


def energy_totals(row: dict) -> dict:
    """A frontier row's :func:`energy_budget` summed over its strides (J), and ``lost``: the
    share of the motors' work that friction took."""
    totals = {k: sum(x[k] for x in row["energy"]) for k in ENERGY}
    work = totals["elbow"] + totals["tail"]
    joints = np.sum([x.get("joints", [np.nan]) for x in row["energy"]], axis=0) if row["energy"] else [np.nan]
    return {
        **totals,
        "lost": -totals["friction"] / work if work > 0 else float("nan"),
        "elbow_joint": -float(joints[1]) / work if len(joints) > 1 and work > 0 else float("nan"),
    }


def _percent(share: float) -> str:
    """``0.71`` -> ``"71%"``; a share that rounds to zero (a robot without friction) is ``"0%"``, not ``"-0%"``."""
    return f"{0.0 if abs(share) < 0.005 else share:.0%}"


def energy_table(report: dict) -> str:
    """Markdown: per robot and slope, where the energy went over the whole replayed rollout (J)."""
    lines = [
        "| robot | slope | strides | elbow work | tail work | friction | impacts | lift M g h | "
        "friction / work | elbow joint's / work |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in report["robots"]:
        for x in r["results"]:
            if "energy" not in x:
                continue
            t = energy_totals(x)
            lines.append(
                f"| {r['robot']} | {x['slope']:g} | {x['strides']} | {t['elbow']:.1f} | {t['tail']:.1f} | "
                f"{t['friction']:.1f} | {t['impact']:.1f} | {t['lift']:.1f} | {_percent(t['lost'])} | "
                f"{_percent(t['elbow_joint'])} |"
            )
    return "\n".join(lines) + "\n"


def _friction_note(report: dict) -> str:
    """A figure title's marks of a run without joint friction or with another tail law (empty for
    the paper's robot and the phase-locked law)."""
    law = report.get("tail_law", "phase-locked")
    return ("" if report.get("joint_friction", True) else "; no joint friction") + (
        "" if law == "phase-locked" else f"; {law} tail law"
    )


def write(report: dict, out: str) -> None:
    """``frontier.json``, ``frontier.md``, ``frontier.png`` and (with energies) ``energy.png`` in
    ``out`` (atomic writes)."""
    os.makedirs(out, exist_ok=True)
    jb.write_text(os.path.join(out, "frontier.json"), json.dumps(report, indent=1) + "\n")
    jb.write_text(os.path.join(out, "frontier.md"), table(report) + "\n" + energy_table(report))
    figure(report, os.path.join(out, "frontier.png"))
    if any("energy" in x for r in report["robots"] for x in r["results"]):
        energy_figure(report, os.path.join(out, "energy.png"))


def energy_figure(report: dict, path: str) -> None:
    """Per robot, at the lowest slope: the motors' work (elbow, tail) against where it went
    (friction, impacts) as bars, the lift ``M g h`` as a marker (J, the whole replayed rollout)."""
    import matplotlib  # noqa: PLC0415 (only when a figure is written)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    slope = min(report["slopes"])
    rows = [
        (r["robot"], energy_totals(x), x["strides"])
        for r in report["robots"]
        for x in r["results"]
        if x["slope"] == slope and "energy" in x
    ]
    fig, ax = plt.subplots(figsize=(8.0, 0.4 * len(rows) + 1.4))
    y = np.arange(len(rows))[::-1]
    t = {k: np.array([row[1][k] for row in rows]) for k in ENERGY}
    ax.barh(y, t["elbow"], color="#1f77b4", label="elbow work")
    ax.barh(y, t["tail"], left=t["elbow"], color="#2ca02c", label="tail work")
    ax.barh(y, t["friction"], color="#d62728", label="joint friction")
    ax.barh(y, t["impact"], left=t["friction"], color="#ff7f0e", label="grasp impacts")
    ax.plot(t["lift"], y, "kD", ms=5, label="lift M g h")
    ax.set_yticks(y, [f"{name} ({k} strides)" for name, _, k in rows], fontsize=7)
    ax.axvline(0, color="k", lw=0.8)
    ax.set_xlabel("J over the replayed rollout (work in, losses out)")
    ax.set_title(f"where the motors' work goes at {slope:g} rad{_friction_note(report)}", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(alpha=0.25, axis="x")
    fig.tight_layout()
    jb.save_figure(fig, path)


def figure(report: dict, path: str) -> None:
    """Frontier slope against tail mass, one line per tail length (dashed: equal total mass,
    dash-dotted: frictionless tail joint), the
    two-link robot's frontier as a horizontal line; a robot with no success sits below the axis."""
    import matplotlib  # noqa: PLC0415 (only when a figure is written)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    floor = min(report["slopes"]) - 0.1
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    groups: dict = {}
    for r in report["robots"]:
        if r["tail"] is None:
            y = floor if r["frontier"] is None else r["frontier"]
            ax.axhline(y, color="k", lw=1.2, label=f"two-link robot ({'none' if r['frontier'] is None else y})")
            continue
        key = (r["tail"]["length"], r["equal_mass"], r.get("tail_friction") is not None)
        groups.setdefault(key, []).append((r["tail"]["mass"], floor if r["frontier"] is None else r["frontier"]))
    markers = "o^sv"
    for j, ((length, equal, free), pts) in enumerate(sorted(groups.items())):
        pts.sort()
        # a small sideways shift per line, so that robots at the same point stay visible
        x = [m + 0.012 * (j - (len(groups) - 1) / 2) for m, _ in pts]
        ax.plot(
            x,
            [y for _, y in pts],
            ("--" if equal else "-." if free else "-") + markers[j % len(markers)],
            ms=7,
            label=f"tail {length:g} m"
            + (", equal total mass" if equal else "")
            + (", frictionless joint" if free else ""),
        )
    ax.axhline(floor, color="#999999", lw=0.8, ls=":")
    ax.set_xlabel("tail mass (kg)")
    ax.set_ylabel(f"steepest slope with {report['strides']} strides (rad)")
    ax.set_ylim(floor - 0.05, max(report["slopes"]) + 0.05)
    ax.set_title(
        f"tuned with the same budget (beam {report['beam']} x fan {report['fan']}); "
        f"dotted: none of {', '.join(f'{s:g}' for s in report['slopes'])} rad{_friction_note(report)}",
        fontsize=8,
    )
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.25)
    fig.tight_layout()
    jb.save_figure(fig, path)
