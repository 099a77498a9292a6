"""Tune per slope, all slopes and restarts at once, and measure what the gradients buy.

Two searches, each against a random-search baseline at the same number of rollouts per slope:

* ``"curriculum"`` (default; :mod:`._curriculum`): a per-stride oscillator schedule tuned
  stride by stride, a beam search whose levels are refined by Adam (gradient arm) or by as many
  extra random draws (random arm), finalists rerun from perturbed starts;
  ``K (B F + R N + 4 B)`` rollouts per slope and arm.
* ``"global"``: all parameters at once with a short schedule (swing-up, climbing); ``2 R N``
  rollouts per slope: ``R N`` random points around the seed's hand-tuned parameters
  (exploration), then Adam from the best ``R`` of them for ``N`` iterations (gradient arm), or
  ``R N`` more random points (random arm).

Each arm's candidates per slope (curriculum: its final beam; global: its ``2 R`` best) are
replayed one by one through their
``jaxbrach run`` command (:mod:`._replay`) and its best replay is reported. (A gradient rollout
costs more compute than a plain one, by about the number of tuned coordinates in forward mode;
wall times are reported.)
"""

from __future__ import annotations

import csv
import io
import json
import os

import numpy as np

from . import _checkpoint
from jaxbrach import InputError

from ._curriculum import Beam, curriculum
from ._objective import Task, perturbations
from ._optimize import Settings, fingerprint, gradient_tune, random_search, values
from ._replay import plain, record, rounded
from ._space import seed_values, space

REACH = 0.1  # rad, how far down the slope a continuation looks for a starting point
FIELDS = ("slope", "strides", "success", "mean_stride", "climb_rate", "max_abs_torque", "objective",
          "random_objective", "seed_objective", "success_rate")


def _atomic_text(path: str, text: str) -> None:
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as fh:
        fh.write(text)
    os.replace(tmp, path)


def _cached_random(path, key, run):
    """Run ``run()`` unless ``path`` holds its result for the same ``key`` (resume)."""
    if os.path.exists(path):
        arrays, _ = _checkpoint.load(path, key)
        return arrays
    result = run()
    _checkpoint.save(path, key, result)
    return result


def centers(space, slopes, previous: dict | None, seed: np.ndarray) -> np.ndarray:
    """Exploration centres (S, D): the seed's parameters, or with a ``previous`` sweep report
    (continuation), per slope the previous result at a slope in ``[slope - reach, slope]``
    (``reach`` = :data:`REACH` rad) with the highest objective (the steepest on ties); the seed
    where there is none."""
    out = np.tile(seed, (len(slopes), 1))
    if previous is None:
        return out
    done = sorted(previous["results"], key=lambda r: (r["objective"], r["slope"]))
    for i, slope in enumerate(slopes):
        below = [r for r in done if slope - REACH - 1e-6 <= r["slope"] <= slope + 1e-6]
        if below:
            out[i] = space.inverse(below[-1]["params"])
    return out


def sweep(slopes, *, controller="fl", u_max=5.0, strides=5, duration=None, dt=4e-3, stages=None,
          restarts=4, iterations=25, lr=0.03, sigma=1.0, robust=0, seed=0, out=None, init=None,
          max_swings=1, search="curriculum", beam=16, fan=64, progress=True) -> dict:
    """Tune ``controller`` on every slope (rad) of ``slopes``; returns the JSON-ready report.

    ``duration`` (s) is the time budget for the ``strides`` strides (default ``1.5 s`` per
    stride, 2 s with the curriculum); ``max_swings`` forward swings are allowed per stride (1: single-swing strides,
    ``None``: any number). ``search`` is ``"curriculum"`` (a per-stride schedule tuned stride by
    stride: :mod:`._curriculum`, with ``beam`` members x ``fan`` draws per level and Adam from
    ``restarts`` of them for ``iterations``) or ``"global"`` (all parameters at once, with
    ``stages`` schedule entries, default 2: swing-up and climbing; ``init``: a previous sweep
    report (dict) to continue from, see :func:`centers`). With ``out`` (a folder), the
    optimiser state is checkpointed there and an interrupted sweep resumes; results are written
    as ``sweep.json``, ``sweep.csv``, ``sweep.md`` and ``sweep.png``.
    """
    if search not in ("curriculum", "global"):
        raise InputError(f"search={search!r} is not one of: curriculum, global")
    if search == "curriculum" and robust:
        raise InputError("--robust needs --search global (the curriculum does not do robust tuning)")
    slopes = np.asarray(slopes, np.float32)
    duration = float((2.0 if search == "curriculum" else 1.5) * strides if duration is None else duration)
    stages = strides if search == "curriculum" else (2 if stages is None else stages)
    task = Task(space=space(controller, stages), strides=strides, duration=duration, u_max=u_max, dt=dt,
                robust=robust, max_swings=max_swings).validate()
    settings = Settings(iterations=iterations, lr=lr)
    pert = perturbations(robust, seed) if robust else None
    n_slopes, dim = len(slopes), task.space.dim
    seed_z = task.space.inverse(seed_values(controller, stages))
    if out is not None:
        os.makedirs(out, exist_ok=True)
    if search == "curriculum":
        sizes = Beam(beam, fan, restarts).validate()
        key = fingerprint(slopes=slopes.tolist(), task=repr(task), settings=repr(settings), beam=repr(sizes),
                          seed=seed)
        arms = {arm: curriculum(task, slopes, seed_z, sizes, settings, arm=arm, seed=seed, pert=pert, folder=out,
                                fingerprint=key, progress=progress) for arm in ("gradient", "random")}
        # replay each arm's whole final beam
        grad_cand, rand_cand = (arms[a]["beam_z"] for a in ("gradient", "random"))
        budget = {"rollouts_per_slope": int(arms["gradient"]["rollouts"]), "beam": beam, "fan": fan,
                  "restarts": restarts, "iterations": iterations, "robust_samples": robust}
        wall = {arm: float(r["wall"]) for arm, r in arms.items()}
    else:
        center = centers(task.space, slopes, init, seed_z)
        key = fingerprint(slopes=slopes.tolist(), task=repr(task), settings=repr(settings), sigma=sigma, seed=seed,
                          center=center.tolist())
        paths = {k: None if out is None else os.path.join(out, f"{k}.npz") for k in ("explore", "extra", "adam")}

        def explore(label, rng_seed, include):
            def run():
                r = random_search(task, slopes, center, restarts * iterations, restarts, keep=restarts, sigma=sigma,
                                  seed=rng_seed, include_center=include, pert=pert, progress=progress, label=label)
                return {k: np.asarray(v) for k, v in r.items()}
            return run() if out is None else _cached_random(paths[label], key, run)

        first = explore("explore", seed, True)
        extra = explore("extra", seed + 1, False)
        z0 = first["top_z"].reshape(n_slopes * restarts, dim)
        adam = gradient_tune(task, np.repeat(slopes, restarts), z0, settings, pert=pert, checkpoint=paths["adam"],
                             fingerprint=key, progress=progress)
        # Each method replays 2R candidates per slope, the best of each half of its budget, and
        # reports its best replay: a batched and a single float32 rollout (and the eagerly computed
        # parameter values) can differ in the last bits, which flips marginal grasps.
        grad_cand = np.concatenate([adam["best_z"].reshape(n_slopes, restarts, dim), first["top_z"]], axis=1)
        rand_cand = np.concatenate([first["top_z"], extra["top_z"]], axis=1)
        budget = {"rollouts_per_slope": int(2 * restarts * iterations), "restarts": restarts,
                  "iterations": iterations, "adam_iterations_run": int(adam["iterations"]),
                  "robust_samples": robust}
        wall = {"explore": float(first["wall"]), "random_extra": float(extra["wall"]), "adam": float(adam["wall"])}

    def best_replay(cands, slope):
        recs = [record(task, rounded(task.space, z), slope) for z in cands]
        return max(recs, key=lambda r: r["objective"])

    results, baseline, grad_z = [], [], []
    for i, slope in enumerate(slopes):
        rec = best_replay(grad_cand[i], float(slope))
        rnd = best_replay(rand_cand[i], float(slope))
        ref = record(task, plain(task.space, seed_values(controller, stages)), float(slope))
        rec["random_objective"] = rnd["objective"]
        rec["seed_objective"] = ref["objective"]
        baseline.append({"slope": rnd["slope"], "strides": rnd["strides"], "objective": rnd["objective"],
                         "params": rnd["params"], "replay": rnd["replay"]})
        results.append(rec)
        grad_z.append(task.space.inverse(rec["params"]))
    if robust:
        rate = values(task, np.stack(grad_z), slopes, pert=pert, smooth=False)[1]
        for rec, r in zip(results, rate):
            rec["success_rate"] = float(r)
    reached = [r["slope"] for r in results if r["success"]]
    wins = sum(r["objective"] > r["random_objective"] for r in results)
    ties = sum(r["objective"] == r["random_objective"] for r in results)
    report = {
        "results": results,
        "random_search": baseline,
        "highest_slope": max(reached) if reached else None,
        "gradient_beats_random": {"wins": int(wins), "ties": int(ties), "slopes": n_slopes},
        "budget": budget,
        "wall_s": wall,
        "task": {"controller": controller, "u_max": u_max, "strides": strides, "duration": duration, "dt": dt,
                 "stages": stages, "max_swings": max_swings, "search": search, "objective": "climb: J = K + 1 + progress/s on success, else n + w exp(margin/0.05)"},
    }
    if out is not None:
        write(report, out)
    return report


def table(report: dict) -> str:
    """Markdown table of a sweep report."""
    k = report["task"]["strides"]
    lines = [f"| slope (rad) | strides (of {k}) | mean stride (m) | climb rate (m/s) | peak torque (N m) "
             "| J tuned | J random | J seed |", "|---|---|---|---|---|---|---|---|"]
    for r in report["results"]:
        lines.append(f"| {r['slope']:.3f} | {r['strides']} | {r['mean_stride']:.3f} | {r['climb_rate']:.3f} "
                     f"| {r['max_abs_torque']:.2f} | {r['objective']:.3f} | {r['random_objective']:.3f} "
                     f"| {r['seed_objective']:.3f} |")
    best = report["highest_slope"]
    g = report["gradient_beats_random"]
    swings = report["task"].get("max_swings")
    kind = "single-swing strides" if swings == 1 else "strides" if swings is None else f"strides of <= {swings} swings"
    lines += ["", f"Highest slope with {k} {kind}: {'none' if best is None else f'{best:.3f} rad'}. "
              f"Gradient tuning beats random search on {g['wins']} of {g['slopes']} slopes "
              f"({g['ties']} ties) at {report['budget']['rollouts_per_slope']} rollouts per slope."]
    return "\n".join(lines) + "\n"


def write(report: dict, out: str) -> None:
    """``sweep.json``, ``sweep.csv``, ``sweep.md`` and ``sweep.png`` in ``out`` (atomic writes)."""
    _atomic_text(os.path.join(out, "sweep.json"), json.dumps(report, indent=1) + "\n")
    buf = io.StringIO()
    names = list(FIELDS) + [f"param_{k}" for k in report["results"][0]["params"]] + ["replay"]
    w = csv.writer(buf)
    w.writerow(names)
    for r in report["results"]:
        row = [r.get(f, "") for f in FIELDS]
        row += [";".join(map(str, v)) if isinstance(v, list) else v for v in r["params"].values()]
        w.writerow(row + [r["replay"]])
    _atomic_text(os.path.join(out, "sweep.csv"), buf.getvalue())
    _atomic_text(os.path.join(out, "sweep.md"), table(report))
    figure(report, os.path.join(out, "sweep.png"))


def figure(report: dict, path: str) -> None:
    """Strides achieved and climb rate against slope; the highest reachable slope marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res, rnd = report["results"], report["random_search"]
    slopes = [r["slope"] for r in res]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    a.plot(slopes, [r["strides"] for r in res], "o-", label="gradient-tuned")
    a.plot(slopes, [r["strides"] for r in rnd], "s--", label="random search (same budget)")
    a.set_xlabel("slope (rad)")
    a.set_ylabel("strides achieved")
    b.plot(slopes, [r["climb_rate"] if r["success"] else np.nan for r in res], "o-")
    b.set_xlabel("slope (rad)")
    b.set_ylabel("climb rate (m/s), successes")
    best = report["highest_slope"]
    if best is not None:
        for ax in (a, b):
            ax.axvline(best, color="k", lw=0.8, ls=":")
        a.set_title(f"highest slope with {report['task']['strides']} strides: {best:.2f} rad")
    a.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    tmp = f"{path}.tmp{os.getpid()}.png"
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)
