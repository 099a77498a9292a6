"""Stride-by-stride tuning: a beam search over per-stride oscillator settings, refined by Adam.

Single-swing strides cannot be pumped up, so each stride needs its own oscillator setting
(``alpha0, nu0, omega``), and the state a stride ends in decides whether the next one can be
made at all. A curriculum over the strides handles this: with a per-stride schedule of ``K``
entries, level ``k = 1 .. K`` scores candidates on the first ``k`` strides only (the task with
``K = k`` and ``k / K`` of the time budget) and changes only stride ``k``'s entry (at level 1
also the controller gains; earlier entries stay as the beam member has them):

1. **explore**: each of the ``B`` beam members x ``F`` random draws of stride ``k``'s entry
   (``N(0, sigma)`` in ``z`` space: wide, the box's middle at 0);
2. **refine**: the gradient arm runs Adam (forward-mode gradients of stride ``k``'s coordinates,
   :func:`gradient_tune`) from the ``R`` best of the pool for ``N`` iterations; the random arm
   instead draws ``R N`` more random entries: the same number of rollouts;
3. **check**: the ``2 B`` best of everything are rerun from :data:`CHECKS` slightly perturbed
   initial states (:data:`NUDGE`) and ranked by the mean of their ``J`` and the perturbed mean
   ``J``, so a grasp that only grazes the capture band (and is lost to rounding in a rollout
   compiled another way) ranks below robust ones; the ``B`` best become the beam.

A failed stride still ranks by how close it came (``best_margin`` in ``J``), which is what Adam
pushes on. Every level of each arm is checkpointed (``.npz``), so an interrupted run resumes at
the level it was in (and Adam inside it, from its own checkpoint).
"""

from __future__ import annotations

import dataclasses
import os
import time

import jax
import numpy as np

from jaxbrach import InputError

from . import _checkpoint
from ._objective import Task, perturbations
from ._optimize import Settings, gradient_tune, values

SIGMA = 1.6  # z-space spread of the random draws: covers most of each box
CHECKS = 2  # perturbed rollouts per finalist
NUDGE = 1e-3  # rad and rad/s, spread of the finalists' perturbed initial states


@dataclasses.dataclass(frozen=True)
class Beam:
    """Beam-search sizes per level: ``beam`` members x ``fan`` draws, ``refine`` Adam starts."""

    beam: int = 16
    fan: int = 64
    refine: int = 4

    def validate(self) -> "Beam":
        for name in ("beam", "fan", "refine"):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise InputError(f"{name}={value} must be an integer >= 1")
        return self

    def rollouts(self, settings: Settings) -> int:
        """Rollouts per slope and level (either arm)."""
        return self.beam * self.fan + self.refine * settings.iterations + 2 * self.beam * CHECKS


def level_task(task: Task, k: int) -> Task:
    """The task of the first ``k`` strides, with ``k / K`` of the time budget."""
    return dataclasses.replace(task, strides=k, duration=task.duration * k / task.strides)


def stride_columns(task: Task, k: int) -> np.ndarray:
    """Columns of ``z`` that level ``k`` changes: stride ``k``'s schedule entries (and the gains at level 1)."""
    sp = task.space
    return np.array([j for j, (name, i) in enumerate(sp.entries)
                     if (name in sp.gains and k == 1) or (name not in sp.gains and i == k - 1)])


def _cycle(pop, m):
    """``m`` rows per slope from the beam ``pop`` (S, B, D), each member ``m / B`` times."""
    return np.repeat(pop, -(-m // pop.shape[1]), axis=1)[:, :m]


def _best(z, value, slopes_n, keep):
    """The ``keep`` best rows per slope of ``z`` (S, M, D) by ``value`` (S, M)."""
    order = np.argsort(-value, axis=1, kind="stable")[:, :keep]
    rows = np.arange(slopes_n)[:, None]
    return z[rows, order], value[rows, order]


def curriculum(task: Task, slopes, center, beam: Beam, settings: Settings, *, arm: str = "gradient",
               seed: int = 0, pert=None, folder: str | None = None, fingerprint: str = "",
               progress: bool = True, stop_after: int | None = None) -> dict:
    """Tune a per-stride schedule stride by stride for every slope (``slopes`` (S,), rad).

    ``center`` (D,) is the starting point in ``z`` space (its schedule entries are redrawn at
    every level). ``arm`` is ``"gradient"`` (Adam refines) or ``"random"`` (more draws instead).
    Returns ``beam_z`` (S, B, D) and ``beam_value`` (S, B), best first, scored on all ``K``
    strides, ``levels`` reached, ``rollouts`` per slope and ``wall`` s. Each level draws from its
    own random stream (``seed``, ``arm``, level), so a resumed run equals an uninterrupted one;
    ``stop_after`` stops after that many levels in this call (as an interruption would).
    """
    if pert is not None:
        raise InputError("the curriculum search does not do robust tuning; use --search global with --robust")
    if task.space.stages != task.strides:
        raise ValueError("the curriculum needs one schedule entry per stride (stages == strides)")
    slopes = np.asarray(slopes, np.float32)
    n, d = len(slopes), task.space.dim
    pop = np.tile(np.asarray(center, np.float32), (n, 1, 1))
    pop_value = np.full((n, 1), -np.inf, np.float32)
    start, wall, rollouts = 1, 0.0, 0
    path = None if folder is None else os.path.join(folder, f"{arm}.npz")
    checks = jax.tree.map(lambda x: x[1:], perturbations(1 + CHECKS, seed, q_std=NUDGE, dq_std=NUDGE, mass_std=0.0))
    if path is not None and os.path.exists(path):
        arrays, _ = _checkpoint.load(path, fingerprint)
        pop, pop_value = arrays["beam_z"], arrays["beam_value"]
        start, wall, rollouts = int(arrays["level"]) + 1, float(arrays["wall"]), int(arrays["rollouts"])
    for k in range(start, task.strides + 1):
        if stop_after is not None and k - start >= stop_after:
            return {"beam_z": pop, "beam_value": pop_value, "levels": k - 1, "rollouts": rollouts, "wall": wall}
        t0 = time.perf_counter()
        rng = np.random.default_rng([seed, ("gradient", "random").index(arm), k])
        sub = level_task(task, k)
        cols = stride_columns(task, k)
        parents = _cycle(pop, beam.beam * beam.fan)

        def draws(base):
            z = base.copy()
            z[:, :, cols] = SIGMA * rng.standard_normal((n, base.shape[1], len(cols))).astype(np.float32)
            return z

        def score(z, perturbed=pert):
            flat = z.reshape(-1, d)
            v, _ = values(sub, flat, np.repeat(slopes, z.shape[1]), pert=perturbed)
            return v.reshape(n, z.shape[1])

        z = draws(parents)
        value = score(z)
        if arm == "gradient":
            top, _ = _best(z, value, n, beam.refine)
            adam = gradient_tune(sub, np.repeat(slopes, beam.refine), top.reshape(-1, d), settings, pert=pert,
                                 checkpoint=None if folder is None else os.path.join(folder, f"adam-{k}.npz"),
                                 fingerprint=fingerprint, progress=progress, label=f"stride {k} adam", free=cols)
            extra_z = adam["best_z"].reshape(n, beam.refine, d)
            extra_value = adam["best_value"].reshape(n, beam.refine)
        else:
            extra_z = draws(_cycle(pop, beam.refine * settings.iterations))
            extra_value = score(extra_z)
        finalists, final_value = _best(np.concatenate([z, extra_z], axis=1),
                                       np.concatenate([value, extra_value], axis=1), n, 2 * beam.beam)
        # A grasp that only grazes the capture band is lost to rounding (a rollout compiled
        # another way, e.g. the single replay, misses it): finalists are ranked by the mean of
        # their J and the mean J of CHECKS rollouts from slightly perturbed initial states, so
        # robust successes come first, then fragile ones, then near misses.
        final_value = 0.5 * (final_value + score(finalists, checks))
        pop, pop_value = _best(finalists, final_value, n, beam.beam)
        rollouts += beam.rollouts(settings)
        wall += time.perf_counter() - t0
        if progress:
            made = np.mean(pop_value[:, 0] > k + 1)
            print(f"{arm}: stride {k} of {task.strides}: best J median {np.median(pop_value[:, 0]):.3f}, "
                  f"{made:.0%} of slopes make {k} ({wall:.0f} s)", flush=True)
        if path is not None:
            _checkpoint.save(path, fingerprint, {"beam_z": pop, "beam_value": pop_value, "level": k,
                                                 "wall": wall, "rollouts": rollouts})
    return {"beam_z": pop, "beam_value": pop_value, "levels": task.strides, "rollouts": rollouts, "wall": wall}
