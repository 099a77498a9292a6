"""Figures of studies: a Monte-Carlo study's plots and the robustness scorecard's panels, drawn
from the JSON documents the studies return (so a saved study can be drawn again)."""

from __future__ import annotations

import os

import numpy as np

from ..io.atomic import save_figure
from ..studies.robustness import CRITERIA, OPTIONAL, UNITS


def _pyplot():
    """pyplot on the Agg canvas, imported on first use (importing jaxbrach loads no backend)."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    return plt


def study_plots(doc: dict, folder: str) -> list[str]:
    """Success against size per axis, grasp-time and stride-length histograms, the start map."""
    plt = _pyplot()
    results = doc["results"]
    kinds = doc["study"]["controllers"]
    written = []

    os.makedirs(folder, exist_ok=True)

    def save(fig, name):
        path = os.path.join(folder, name)
        save_figure(fig, path)
        written.append(path)

    axes = [a for a in doc["study"]["axes"]] if doc["study"]["design"] == "grid" else []
    if axes:
        fig, grid = plt.subplots(1, len(axes), figsize=(4 * len(axes), 3.4), squeeze=False)
        for ax, axis in zip(grid[0], axes):
            for kind in kinds:
                pts = [r for r in results[kind].values() if r["axis"] in ("", axis)]
                x = np.array([r["size"] for r in pts])
                y = np.array([r["rate"] for r in pts])
                lo = np.array([r["ci_low"] for r in pts])
                hi = np.array([r["ci_high"] for r in pts])
                ax.errorbar(
                    x, y, yerr=[np.maximum(y - lo, 0), np.maximum(hi - y, 0)], marker="o", capsize=3, label=kind
                )
            ax.set_xlabel(f"{axis} size")
            ax.set_ylim(-0.03, 1.03)
            ax.grid(alpha=0.3)
        grid[0][0].set_ylabel("success rate (95 % Wilson CI)")
        grid[0][-1].legend()
        fig.suptitle(f"{doc['study']['scenario']}: success against perturbation size")
        fig.tight_layout()
        save(fig, "success_vs_size.png")

    for what, xlabel, name in (
        ("first_grasp_s", "time to first grasp (s)", "grasp_times.png"),
        ("stride_length_m", "stride length (m)", "stride_lengths.png"),
    ):
        fig, ax = plt.subplots(figsize=(5.5, 3.4))
        for kind in kinds:
            rs = list(results[kind].values())
            hist = np.sum([r[what]["hist"] for r in rs], axis=0)
            edges = np.asarray(rs[0][what]["edges"])
            ax.stairs(hist, edges, label=f"{kind} ({int(hist.sum())})")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("count (all points)")
        ax.legend()
        fig.tight_layout()
        save(fig, name)

    first = next(iter(results[kinds[0]].values()))
    if "q0_map" in first:
        fig, grid = plt.subplots(1, len(kinds), figsize=(4 * len(kinds), 3.6), squeeze=False)
        for ax, kind in zip(grid[0], kinds):
            rs = list(results[kind].values())
            tries = np.sum([r["q0_map"]["tries"] for r in rs], axis=0).astype(float)
            wins = np.sum([r["q0_map"]["successes"] for r in rs], axis=0)
            rate = np.where(tries > 0, wins / np.maximum(tries, 1), np.nan)
            e1, e2 = first["q0_map"]["theta1_edges"], first["q0_map"]["theta2_edges"]
            im = ax.pcolormesh(e1, e2, rate.T, vmin=0, vmax=1, cmap="viridis")
            ax.set_title(kind)
            ax.set_xlabel("theta1(0) (rad)")
        grid[0][0].set_ylabel("theta2(0) (rad)")
        fig.colorbar(im, ax=grid[0].tolist(), label="success rate")
        fig.suptitle("success over initial configurations (from rest)")
        save(fig, "q0_map.png")
    return written


def robustness_figure(doc: dict, path: str) -> str:
    """One panel per criterion: success fraction against level, controllers overlaid (PNG)."""
    plt = _pyplot()
    kinds = list(doc["scores"])
    names = [c for c in CRITERIA + OPTIONAL if c in doc["scores"][kinds[0]]["criteria"]]
    fig, axes = plt.subplots(1, len(names), figsize=(3.6 * len(names), 3.3), squeeze=False)
    for ax, name in zip(axes[0], names):
        for k in kinds:
            crit = doc["scores"][k]["criteria"][name]
            entries = crit["levels"]
            if name == "model":  # x: the factor; y: the fraction of parameters that succeed there
                xs = sorted({e["value"] for e in entries})
                ys = [np.mean([e["successes"] / e["runs"] for e in entries if e["value"] == x]) for x in xs]
            else:
                xs = [e["value"] for e in entries]
                ys = [e["successes"] / e["runs"] for e in entries]
            ax.plot(xs, ys, marker="o" if len(xs) > 1 else "s", ms=3, label=f"{k} ({crit['score']:.2f})")
        ax.set_title(name)
        ax.set_xlabel(UNITS[name])
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("success fraction")
    fig.suptitle(f"{doc['run']['scenario']}: robustness scorecard")
    fig.tight_layout()
    save_figure(fig, path)
    return path
