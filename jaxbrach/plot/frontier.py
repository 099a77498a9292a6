"""The frontier figure: held-out success against slope per robot and law, and what binds at the steep end."""

from __future__ import annotations

import numpy as np

from ..io.atomic import save_figure
from ..studies.frontier import LIMITS, rates, series
from .studies import _pyplot

_COLOURS = {"clearance": "tab:red", "timing": "tab:orange", "non_finite": "tab:gray"}


def frontier_figure(doc: dict, path: str) -> str:
    """Top: success (Wilson 95 %) against slope under the protocol (filled) and with the slope
    perturbed too (open); bottom: the failures of the slope-perturbed study by limit, stacked, and
    the share of rollouts whose peak torque reached the motor limit (black ticks). Footer: provenance."""
    plt = _pyplot()
    s = doc["settings"]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 7), sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    for i, ((robot, law), rows) in enumerate(series(doc).items()):
        x = np.array([r["slope"] for r in rows])
        colour = f"C{i}"
        for label, fill, style in (("protocol", colour, "-"), ("plus_slope", "white", "--")):
            rate, low, high = 100 * rates(rows, label)
            top.errorbar(
                x,
                rate,
                yerr=[rate - low, high - rate],
                color=colour,
                markerfacecolor=fill,
                marker="o",
                linestyle=style,
                capsize=3,
                label=f"{robot}, {law}" + ("" if label == "protocol" else f" (+ slope ±{s['slope_error']:g} rad)"),
            )
    top.set_ylabel("held-out success (%)")
    top.set_ylim(-2, 102)
    top.grid(alpha=0.3)
    # the climbs sit near 100 % at the shallow end and below 30 % at the steep end
    top.legend(fontsize=7, loc="lower left", framealpha=0.6)  # below the gentle slopes, where no series runs
    top.set_title(f"held out: n = {s['n']}, seed {s['seed']}, {s['protocol']}", fontsize=9)

    rows = doc["rows"]
    slopes = [r["slope"] for r in rows]
    # climbs on the same slope side by side, each a share of the bar's width
    same = [slopes.count(v) for v in slopes]
    place = [slopes[:i].count(v) for i, v in enumerate(slopes)]
    width = 0.02 / np.array(same)
    x = np.array(slopes) + width * (np.array(place) - (np.array(same) - 1) / 2)
    base = np.zeros(len(rows))
    for limit in LIMITS:
        share = 100 * np.array([r["plus_slope"]["limits"][limit] for r in rows])
        bottom.bar(x, share, width, bottom=base, color=_COLOURS[limit], label=f"failed: {limit}")
        base += share
    torque = 100 * np.array([r["plus_slope"]["torque_limit_share"] for r in rows])
    bottom.scatter(
        x, torque, marker="_", s=200 / np.array(same), color="black", zorder=3, label="peak elbow torque at the limit"
    )
    # names upright above the bars, those on one slope spread wider than their bars so they do not overlap
    spread = 0.014 * (np.array(place) - (np.array(same) - 1) / 2)
    for xi, row in zip(np.array(slopes) + spread, rows):
        label = row["scenario"].replace("climb-", "")
        bottom.annotate(label, (xi, 103), fontsize=6, ha="center", va="bottom", rotation=90)
    bottom.set_ylim(0, 150)
    bottom.set_xlabel("member slope (rad)")
    bottom.set_ylabel(f"% of rollouts (+ slope ±{s['slope_error']:g})")
    bottom.grid(alpha=0.3)
    bottom.legend(fontsize=7, loc="center left")  # over the gentle slopes, whose bars stay low
    prov = doc.get("provenance", {})
    fig.text(
        0.01,
        0.005,
        f"{prov.get('command', '')}  |  {prov.get('created', '')}  |  commit {prov.get('commit', '')[:12]}",
        fontsize=6,
    )
    fig.tight_layout(rect=(0, 0.02, 1, 1))
    save_figure(fig, path)
    return path
