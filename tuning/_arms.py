"""One arm of the sweep (nominal or robust, with or without feedback) tuned at every slope: the
shared nominal curriculum or the global search, the robust polish, and the pick of each slope's
candidate at the file's step."""

from __future__ import annotations

import dataclasses
import os
import sys

import jax
import numpy as np

from . import _checkpoint
from ._curriculum import Beam, curriculum, nudges
from ._objective import Task, perturbations
from ._optimize import fingerprint, gradient_tune, per_row, random_search, samples_of, values
from ._polish import polish
from ._space import open_loop, with_feedback

REACH = 0.1  # rad, how far down the slope a continuation looks for a starting point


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


def _spec(axes: tuple) -> str:
    """Axes back in ``--robust`` syntax (``none`` for none)."""
    return ",".join(f"{a}={'/'.join(f'{v:g}' for v in sizes)}" for a, sizes in axes) or "none"


def _tune(
    task,
    slopes,
    settings,
    *,
    search,
    searches,
    beam,
    fan,
    restarts,
    iterations,
    sigma,
    seed,
    init,
    folder,
    shared,
    polish_sizes,
    progress,
    label,
) -> dict:
    """Run one arm's searches; per slope the candidates (z rows) of each search, best first.

    The curriculum is always the nominal one, run once in ``shared`` for every arm (resumed
    from its checkpoints); a robust arm then polishes each search's beam (:mod:`._polish`)."""
    n_slopes, dim = len(slopes), task.space.dim
    seed_z = task.space.inverse(task.space.seed())
    pert = perturbations(task, slopes, seed) if task.robust else None
    check = perturbations(task, slopes, seed + 1) if task.robust else nudges(task, slopes, seed)
    if progress:
        print(
            f"{label}: tuning {n_slopes} slope(s), robust {_spec(task.robust)} x {max(task.samples, 1)}",
            file=sys.stderr,  # progress: stdout is the report (--json)
            flush=True,
        )
    if search == "curriculum":
        sizes = Beam(beam, fan, restarts).validate()
        nominal = dataclasses.replace(task, space=open_loop(task.space), robust=(), samples=0, cvar=1.0)
        key = fingerprint(
            slopes=slopes.tolist(), task=repr(nominal), settings=repr(settings), beam=repr(sizes), seed=seed
        )
        os.makedirs(shared, exist_ok=True)
        center = nominal.space.inverse(task.space.seed())
        found = {
            arm: curriculum(
                nominal,
                slopes,
                center,
                sizes,
                settings,
                arm=arm,
                seed=seed,
                folder=shared,
                fingerprint=key,
                progress=progress,
            )
            for arm in searches
        }
        out = {arm: found[arm]["beam_z"] for arm in searches}
        out["value"] = {arm: found[arm]["beam_value"][:, 0] for arm in searches}
        rollouts = int(found["gradient"]["rollouts"])
        out["wall"] = {arm: float(r["wall"]) for arm, r in found.items()}
        if task.robust:
            pkey = fingerprint(curriculum=key, task=repr(task), polish=repr(polish_sizes), seed=seed)
            for arm in searches:
                start = with_feedback(task.space, out[arm])
                res = polish(
                    task,
                    slopes,
                    start,
                    polish_sizes,
                    pert,
                    seed=seed,
                    checkpoint=os.path.join(folder, f"polish-{arm}.npz"),
                    fingerprint=pkey,
                    progress=progress,
                    label=f"{label} polish ({arm})",
                )
                out[arm] = res["elite_z"]
                out["wall"][f"{arm}_polish"] = float(res["wall"])
                out["value"][arm] = res["elite_value"][:, 0]
                if arm == "gradient":
                    rollouts += int(res["rollouts"])
        out["budget"] = {
            "rollouts_per_slope": rollouts,
            "beam": beam,
            "fan": fan,
            "restarts": restarts,
            "iterations": iterations,
            "robust_samples": task.samples,
            "polish_generations": polish_sizes.generations if task.robust else 0,
            "polish_population": polish_sizes.population if task.robust else 0,
        }
    else:
        center = centers(task.space, slopes, init, seed_z)
        key = fingerprint(
            slopes=slopes.tolist(),
            task=repr(task),
            settings=repr(settings),
            sigma=sigma,
            seed=seed,
            center=center.tolist(),
        )
        paths = {k: os.path.join(folder, f"{k}.npz") for k in ("explore", "extra", "adam")}

        def explore(name, rng_seed, include):
            def run():
                r = random_search(
                    task,
                    slopes,
                    center,
                    restarts * iterations,
                    restarts,
                    keep=restarts,
                    sigma=sigma,
                    seed=rng_seed,
                    include_center=include,
                    pert=pert,
                    progress=progress,
                    label=name,
                )
                return {k: np.asarray(v) for k, v in r.items()}

            return _cached_random(paths[name], key, run)

        first = explore("explore", seed, True)
        extra = explore("extra", seed + 1, False)
        z0 = first["top_z"].reshape(n_slopes * restarts, dim)
        adam = gradient_tune(
            task,
            np.repeat(slopes, restarts),
            z0,
            settings,
            pert=per_row(pert, restarts),
            checkpoint=paths["adam"],
            fingerprint=key,
            progress=progress,
        )
        # each method keeps 2R candidates per slope, the best of each half of its budget
        out = {
            "gradient": np.concatenate([adam["best_z"].reshape(n_slopes, restarts, dim), first["top_z"]], axis=1),
            "random": np.concatenate([first["top_z"], extra["top_z"]], axis=1),
            "value": {
                "gradient": adam["best_value"].reshape(n_slopes, restarts).max(axis=1),
                "random": np.maximum(first["top_value"], extra["top_value"]).max(axis=1),
            },
        }
        out["budget"] = {
            "rollouts_per_slope": int(2 * restarts * iterations * max(task.samples, 1)),
            "restarts": restarts,
            "iterations": iterations,
            "adam_iterations_run": int(adam["iterations"]),
            "robust_samples": task.samples,
        }
        out["wall"] = {
            "explore": float(first["wall"]),
            "random_extra": float(extra["wall"]),
            "adam": float(adam["wall"]),
        }
    out["task"], out["check"] = task, check
    return out


def _select(task: Task, candidates, slope: float, check, file_dt: float, row: int):
    """The candidate (row of ``candidates`` (C, D)) to keep and its score: the best mean of its
    nominal ``J`` and its check-batch ``J`` at the file's step ``file_dt``, so that a result tuned
    at a coarse step is chosen for how it does at the simulator's own."""
    at_file_dt = dataclasses.replace(task, dt=file_dt, samples=samples_of(check))
    n = len(candidates)
    nominal, _ = values(at_file_dt, candidates, np.full(n, slope, np.float32))
    checked, _ = values(
        at_file_dt,
        candidates,
        np.full(n, slope, np.float32),
        pert=per_row(jax.tree.map(lambda x: x[row : row + 1], check), n),
    )
    value = 0.5 * (nominal + checked)
    best = int(np.argmax(value))
    return candidates[best], float(value[best])
