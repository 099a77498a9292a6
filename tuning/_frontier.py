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

import json
import os
import time

import numpy as np

from jaxbrach import InputError

from ._sweep import _atomic_text, sweep

GYRATION = 0.05  # m, a tail's radius of gyration about its centre of mass (a compact tip mass)


def parse_tails(text: str) -> list[tuple[float, float]]:
    """``"0.3x0.5,0.6x0.5"`` -> ``[(0.3, 0.5), (0.6, 0.5)]`` (kg, m), each positive."""
    out = []
    for item in text.split(","):
        parts = item.strip().split("x")
        try:
            mass, length = (float(p) for p in parts)
        except ValueError:
            raise InputError(f"--tails item {item!r} must be MASSxLENGTH (kg x m), e.g. 0.6x0.5") from None
        if not (mass > 0 and length > 0):
            raise InputError(f"--tails item {item!r}: mass and length must be > 0")
        out.append((mass, length))
    return out


def tail_of(mass: float, length: float) -> tuple[float, float, float, float]:
    """``(mass, inertia, length, com)`` of a tip-mass tail."""
    return (mass, mass * GYRATION**2, length, length)


def _robots(tails, equal_mass):
    """``[(label, tail or None, equal_mass)]``: the two-link robot, each tail added, then each tail
    of ``equal_mass`` taken from the links."""
    robots = [("two-link", None, False)]
    robots += [(f"tail {m:g} kg x {l:g} m", tail_of(m, l), False) for m, l in tails]
    robots += [(f"tail {m:g} kg x {l:g} m, equal mass", tail_of(m, l), True) for m, l in equal_mass]
    return robots


def _folder(label: str) -> str:
    """``"tail 0.6 kg x 0.5 m, equal mass"`` -> ``"tail-0.6x0.5-equal"``."""
    return label.replace(", equal mass", "-equal").replace(" kg x ", "x").replace(" m", "").replace(" ", "-")


def frontier(slopes, tails, *, equal_mass=(), strides=5, u_max=5.0, beam=32, fan=128, seed=0, out=None,
             progress=True, **sweep_options) -> dict:
    """Tune every robot on every slope (rad) with the same nominal budget; the JSON-ready report.

    ``tails``: ``[(mass, length)]`` (kg, m), each added to the robot; ``equal_mass``: tails
    (the same form) also run with their mass taken from the links. Per robot: per slope the replayed strides, success and
    parameter file (``OUT/ROBOT/params/nominal-slope-X.json``), and ``frontier``: the steepest
    slope with a success (``None`` if none). Each robot's sweep resumes from its checkpoints.
    ``sweep_options`` (e.g. ``restarts``, ``iterations``, ``duration``) go to every robot's
    :func:`~tuning.sweep` alike.
    """
    out = os.path.join("out", "frontier") if out is None else out
    slopes = [float(s) for s in slopes]
    report = {"slopes": slopes, "strides": strides, "u_max": u_max, "beam": beam, "fan": fan, "seed": seed,
              "gyration": GYRATION, "robots": []}
    t0 = time.perf_counter()
    for label, tail, equal in _robots(tails, equal_mass):
        if progress:
            print(f"frontier: {label}", flush=True)
        r = sweep(slopes, u_max=u_max, strides=strides, robust="none", compare=False, holdout=0, seed=seed,
                  out=os.path.join(out, _folder(label)), beam=beam, fan=fan, progress=progress, tail=tail,
                  equal_mass=equal, **sweep_options)
        rows = [{"slope": x["slope"], "strides": x["strides"], "success": x["success"], "failure": x["failure"],
                 "max_abs_torque": x["max_abs_torque"], "max_abs_tail_torque": x.get("max_abs_tail_torque"),
                 "mean_stride": x["mean_stride"], "params_file": x["params_file"], "replay": x["replay"]}
                for x in r["results"]]
        made = [x["slope"] for x in rows if x["success"]]
        report["robots"].append({
            "robot": label, "tail": None if tail is None else dict(zip(("mass", "inertia", "length", "com"), tail)),
            "equal_mass": equal, "frontier": max(made) if made else None, "results": rows,
            "wall_s": r["wall_s"]["total"]})
        write(report, out)  # after every robot: an interruption keeps what is done
    report["wall_s"] = time.perf_counter() - t0
    write(report, out)
    return report


def table(report: dict) -> str:
    """Markdown: strides made per robot and slope, and each robot's frontier."""
    slopes = report["slopes"]
    k = report["strides"]
    lines = [f"| robot | " + " | ".join(f"{s:g} rad" for s in slopes) + " | steepest with "
             f"{k} strides |", "|---|" + "---|" * (len(slopes) + 1)]
    for r in report["robots"]:
        cells = [f"{x['strides']}" + ("" if x["success"] else f" ({x['failure'].replace('_', ' ')})")
                 for x in r["results"]]
        best = "none" if r["frontier"] is None else f"{r['frontier']:g} rad"
        lines.append(f"| {r['robot']} | " + " | ".join(cells) + f" | **{best}** |")
    return "\n".join(lines) + "\n"


def write(report: dict, out: str) -> None:
    """``frontier.json``, ``frontier.md`` and ``frontier.png`` in ``out`` (atomic writes)."""
    os.makedirs(out, exist_ok=True)
    _atomic_text(os.path.join(out, "frontier.json"), json.dumps(report, indent=1) + "\n")
    _atomic_text(os.path.join(out, "frontier.md"), table(report))
    figure(report, os.path.join(out, "frontier.png"))


def figure(report: dict, path: str) -> None:
    """Frontier slope against tail mass, one line per tail length (dashed: equal total mass), the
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
        key = (r["tail"]["length"], r["equal_mass"])
        groups.setdefault(key, []).append((r["tail"]["mass"], floor if r["frontier"] is None else r["frontier"]))
    markers = "o^sv"
    for j, ((length, equal), pts) in enumerate(sorted(groups.items())):
        pts.sort()
        # a small sideways shift per line, so that robots at the same point stay visible
        x = [m + 0.012 * (j - (len(groups) - 1) / 2) for m, _ in pts]
        ax.plot(x, [y for _, y in pts], ("--" if equal else "-") + markers[j % len(markers)], ms=7,
                label=f"tail {length:g} m" + (", equal total mass" if equal else ""))
    ax.axhline(floor, color="#999999", lw=0.8, ls=":")
    ax.set_xlabel("tail mass (kg)")
    ax.set_ylabel(f"steepest slope with {report['strides']} strides (rad)")
    ax.set_ylim(floor - 0.05, max(report["slopes"]) + 0.05)
    ax.set_title(f"tuned with the same budget (beam {report['beam']} x fan {report['fan']}); "
                 f"dotted: none of {', '.join(f'{s:g}' for s in report['slopes'])} rad", fontsize=8)
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.25)
    fig.tight_layout()
    tmp = f"{path}.tmp{os.getpid()}.png"
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)
