"""The frontier: held-out success of the shipped climbs against slope, and what binds at the steep end.

Every climb is studied twice on the same held-out seed: under the robustness protocol
(:data:`PROTOCOL`: +-5 % mass, inertia and COM of each link, start within +-0.05 rad) and under
the protocol with the member's slope perturbed as well (``slope=s``: +-s rad uniform, the
controller not told). Failures are grouped by the limit they show (:data:`LIMITS`): the bar's
clearance (a strike), timing (a stride that needed a second swing, or the horizon ran out),
or a non-finite state; the share of rollouts whose peak elbow torque reached the motor limit
says how much of the torque the law already uses.
"""

from __future__ import annotations

import numpy as np

from ..control.controllers import controller_kind
from ..core.errors import InputError, check_integer
from ..io.scenarios import Scenario, scenario
from ..sim.config import FAILURES
from .montecarlo import Study, parse_axes, run_study, validate_study

PROTOCOL = "mass=0.05,inertia=0.05,com=0.05,q0=0.016"  # the robust tuning's held-out protocol
SLOPE_ERROR = 0.02  # rad, the slope's perturbation on top of the protocol
SEED = 424242  # a seed no shipped climb's tuner used (the sweep tunes on 0 and 1, holds out on 1000003)
LIMITS = {
    "clearance": ("gripper_strike", "elbow_strike", "tail_strike"),
    "timing": ("multi_swing", "timeout"),
    "non_finite": ("non_finite",),
}
# the shipped climbs, each with its robot and law (the figure's series)
SHIPPED = (
    *((f"climb-robust-{s}", "two links", "robust oscillator law") for s in ("0.1", "0.2", "0.3", "0.4", "0.5")),
    *(
        (f"climb-plan-robust-{s}", "two links", "tracked plan, tuned over perturbed robots")
        for s in ("0.5", "0.6", "0.8")
    ),
    ("climb-plan-grasp-0.6", "two links", "tracked plan with grasp margins"),
    (
        "climb-plan-biased-0.8",
        "two links",
        "tracked plan solved 0.005 rad steeper, tuned over perturbed slopes and a broad family",
    ),
    ("climb-plan-0.85625", "two links", "tracked plan (TVLQR)"),
    ("climb-tail-fl", "tail 0.3 kg x 0.5 m", "oscillator law, phase-locked tail"),
    ("climb-plan-tail-0.9875", "tail 1 kg x 0.5 m", "tracked plan (TVLQR)"),
    ("climb-plan-robust-tail-0.9", "tail 1 kg x 0.5 m", "tracked plan, tuned over perturbed robots"),
    ("climb-plan-grasp-tail-0.9", "tail 1 kg x 0.5 m", "tracked plan with grasp margins, tuned over a broad family"),
    (
        "climb-plan-biased-tail-0.9",
        "tail 1 kg x 0.5 m",
        "tracked plan solved 0.01 rad steeper, tuned over a broad family",
    ),
)


def frontier_studies(entries=SHIPPED, *, n: int = 1000, seed: int = SEED, slope_error: float = SLOPE_ERROR):
    """``[(entry, {"protocol": Study, "plus_slope": Study})]`` for ``entries`` ``(scenario, robot, law)``,
    validated before anything compiles (:class:`~jaxbrach.InputError` names the first bad value)."""
    check_integer("n", n, 1)
    check_integer("seed", seed, 0, 2**32 - 1)
    if not isinstance(slope_error, (int, float)) or not slope_error > 0:
        raise InputError(f"slope_error={slope_error!r} must be a number > 0 (rad)")
    out = []
    for name, robot, law in entries:
        sc = name if isinstance(name, Scenario) else scenario(name)
        kind = controller_kind(sc.controller)
        specs = {"protocol": PROTOCOL, "plus_slope": f"{PROTOCOL},slope={slope_error:g}"}
        studies = {
            label: Study(scenario=name, n=n, seed=seed, design="random", axes=parse_axes(spec), controllers=(kind,))
            for label, spec in specs.items()
        }
        for study in studies.values():
            validate_study(study)
        out.append(((sc, robot, law), studies))
    return out


def limit_shares(failures: dict, n: int) -> dict:
    """The share of all ``n`` rollouts failing by each of :data:`LIMITS` (``failures``: counts by reason)."""
    return {limit: sum(failures.get(r, 0) for r in reasons) / n for limit, reasons in LIMITS.items()}


def _row(result, kind: str, u_max: float) -> dict:
    tally = result.tallies[kind][0]
    stats = result.results()[kind]["random"]
    edges = tally.edges("peak_torque")
    at_limit = int(tally.torque_hist[edges[:-1] >= u_max * (1.0 - 1e-6)].sum())  # a clipped peak is u_max exactly
    failures = {k: v for k, v in stats["failures"].items() if v}
    return {
        "n": stats["n"],
        "successes": stats["successes"],
        "rate": stats["rate"],
        "ci_low": stats["ci_low"],
        "ci_high": stats["ci_high"],
        "failures": failures,
        "limits": limit_shares(failures, stats["n"]),
        "torque_limit_share": at_limit / stats["n"],
        "wall_s": result.run["wall_s"],
    }


def frontier(entries=SHIPPED, *, n: int = 1000, seed: int = SEED, slope_error: float = SLOPE_ERROR, devices=None):
    """Run :func:`frontier_studies`; the JSON-ready document ``{"settings", "rows"}``.

    Each row: the scenario, its robot, law and slope (rad), and per study (``protocol``,
    ``plus_slope``) the successes of ``n``, the rate with its Wilson interval, failures by reason,
    their shares by limit, the share of rollouts at the torque limit and the wall time (s).
    """
    planned = frontier_studies(entries, n=n, seed=seed, slope_error=slope_error)
    rows = []
    for (sc, robot, law), studies in planned:
        kind = controller_kind(sc.controller)
        row = {"scenario": sc.name, "robot": robot, "law": law, "slope": float(sc.world.slope)}
        for label, study in studies.items():
            row[label] = _row(run_study(study, devices=devices, progress=False), kind, float(sc.u_max))
        rows.append(row)
    settings = {"protocol": PROTOCOL, "slope_error": slope_error, "n": n, "seed": seed, "failures": list(FAILURES)}
    return {"settings": settings, "rows": rows}


def binding_limit(study_row: dict) -> str:
    """The limit most failures show (``"none"`` without failures)."""
    shares = study_row["limits"]
    worst = max(shares, key=shares.get)
    return worst if shares[worst] > 0 else "none"


def markdown(doc: dict) -> str:
    """The frontier as a Markdown table, one row per climb."""
    s = doc["settings"]
    lines = [
        f"| climb | robot | law | slope (rad) | protocol | + slope ±{s['slope_error']:g} rad | "
        "failures (+ slope) | binding | at torque limit |",
        "|---|---|---|---|---|---|---|---|---|",
    ]

    def pct(r):
        return f"{100 * r['rate']:.1f} % [{100 * r['ci_low']:.1f}, {100 * r['ci_high']:.1f}]"

    for row in doc["rows"]:
        p, q = row["protocol"], row["plus_slope"]
        failures = ", ".join(f"{k} {v}" for k, v in sorted(q["failures"].items(), key=lambda x: -x[1])) or "none"
        lines.append(
            f"| `{row['scenario']}` | {row['robot']} | {row['law']} | {row['slope']:g} | {pct(p)} | {pct(q)} | "
            f"{failures} | {binding_limit(q)} | {100 * q['torque_limit_share']:.0f} % |"
        )
    return "\n".join(lines)


def series(doc: dict) -> dict:
    """``{(robot, law): rows sorted by slope}`` (the figure's lines)."""
    out: dict = {}
    for row in doc["rows"]:
        out.setdefault((row["robot"], row["law"]), []).append(row)
    return {k: sorted(v, key=lambda r: r["slope"]) for k, v in out.items()}


def rates(rows, label: str) -> np.ndarray:
    """(3, len(rows)): rate, low and high of the study ``label`` of each row."""
    return np.array([[r[label][k] for r in rows] for k in ("rate", "ci_low", "ci_high")])
