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
3. **check**: the ``2 B`` best of everything are rerun on a check batch and ranked by the mean
   of their ``J`` and their check ``J``; the ``B`` best become the beam. Nominal tuning checks
   from :data:`CHECKS` slightly perturbed initial states (:data:`NUDGE`), so a grasp that only
   grazes the capture band (and is lost to rounding in a rollout compiled another way) ranks
   below robust ones; robust tuning checks on a second batch of the same protocol (validation
   draws the training batch never saw), so the beam does not fit the training draws alone.

With robust tuning every ``J`` above is the batch mean (or CVaR) over the training draws.
With stride feedback (``task.feedback``) the level's Adam also tunes stride ``k``'s feedback
gain (it starts at 0, the exploration draws keep the parent's gain), and the random arm's extra
draws draw that gain too (``N(0,`` :data:`GAIN_SIGMA` ``)`` in ``z``).

A failed stride still ranks by how close it came (``best_margin`` in ``J``), which is what Adam
pushes on. Every level of each arm is checkpointed (``.npz``), so an interrupted run resumes at
the level it was in (and Adam inside it, from its own checkpoint).
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time

import numpy as np

import jaxbrach as jb
from jaxbrach import InputError

from . import _checkpoint
from ._objective import Task, perturbations
from ._optimize import Settings, gradient_tune, per_row, samples_of, values
from ._space import GAIN

SIGMA = 1.6  # z-space spread of the random draws: covers most of each box
GAIN_SIGMA = 0.5  # z-space spread of the random arm's feedback-gain draws (gain ~ +-0.5 at 1 sigma)
CHECKS = 2  # perturbed rollouts per finalist (nominal tuning)
NUDGE = 1e-3  # rad, spread of the finalists' perturbed initial states (nominal tuning)


@dataclasses.dataclass(frozen=True)
class Beam:
    """Beam-search sizes per level: ``beam`` members x ``fan`` draws, ``refine`` Adam starts."""

    beam: int = 16
    fan: int = 64
    refine: int = 4

    def validate(self) -> Beam:
        for name in ("beam", "fan", "refine"):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise InputError(f"{name}={value} must be an integer >= 1")
        return self

    def rollouts(self, settings: Settings, samples: int = 0, checks: int = CHECKS) -> int:
        """Rollouts per slope and level (either arm); ``samples`` R per evaluation when robust,
        ``checks`` per finalist (the check batch's size)."""
        return (self.beam * self.fan + self.refine * settings.iterations) * max(samples, 1) + 2 * self.beam * checks


def level_task(task: Task, k: int) -> Task:
    """The task of the first ``k`` strides, with ``k / K`` of the time budget."""
    return dataclasses.replace(task, strides=k, duration=task.duration * k / task.strides)


def stride_columns(task: Task, k: int, names=None) -> np.ndarray:
    """Columns of ``z`` that level ``k`` changes: stride ``k``'s schedule entries and feedback
    gain (and the controller gains at level 1); ``names`` restricts them to those names."""
    sp = task.space
    return np.array(
        [
            j
            for j, (name, i) in enumerate(sp.entries)
            if (names is None or name in names)
            and ((name in sp.gains and k == 1) or (name not in sp.gains and i == k - 1))
        ],
        int,
    )


def nudges(task: Task, slopes, seed: int) -> jb.Draw:
    """The nominal tuning's check batch: :data:`CHECKS` starts within +-:data:`NUDGE` rad of
    rest per slope (the Monte-Carlo ``q0`` axis), leading axes ``(S, CHECKS)``."""
    nudge = dataclasses.replace(task, robust=(("q0", (NUDGE / np.pi,)),), samples=CHECKS)
    return perturbations(nudge, slopes, seed)


def _cycle(pop, m):
    """``m`` rows per slope from the beam ``pop`` (S, B, D), each member ``m / B`` times."""
    return np.repeat(pop, -(-m // pop.shape[1]), axis=1)[:, :m]


def _best(z, value, slopes_n, keep):
    """The ``keep`` best rows per slope of ``z`` (S, M, D) by ``value`` (S, M)."""
    order = np.argsort(-value, axis=1, kind="stable")[:, :keep]
    rows = np.arange(slopes_n)[:, None]
    return z[rows, order], value[rows, order]


def curriculum(
    task: Task,
    slopes,
    center,
    beam: Beam,
    settings: Settings,
    *,
    arm: str = "gradient",
    seed: int = 0,
    pert=None,
    check=None,
    folder: str | None = None,
    fingerprint: str = "",
    progress: bool = True,
    stop_after: int | None = None,
) -> dict:
    """Tune a per-stride schedule stride by stride for every slope (``slopes`` (S,), rad).

    ``center`` (D,) is the starting point in ``z`` space (its schedule entries are redrawn at
    every level). ``arm`` is ``"gradient"`` (Adam refines) or ``"random"`` (more draws instead).
    Returns ``beam_z`` (S, B, D) and ``beam_value`` (S, B), best first, scored on all ``K``
    strides, ``levels`` reached, ``rollouts`` per slope and ``wall`` s. Each level draws from its
    own random stream (``seed``, ``arm``, level), so a resumed run equals an uninterrupted one;
    ``stop_after`` stops after that many levels in this call (as an interruption would).
    ``pert``: the training batch per slope (leading axes ``(S, R)``, robust tuning; ``None``:
    nominal); ``check``: the check batch per slope (default: :func:`nudges`).
    """
    if task.space.stages != task.strides:
        raise ValueError("the curriculum needs one schedule entry per stride (stages == strides)")
    slopes = np.asarray(slopes, np.float32)
    n, d = len(slopes), task.space.dim
    pop = np.tile(np.asarray(center, np.float32), (n, 1, 1))
    pop_value = np.full((n, 1), -np.inf, np.float32)
    start, wall, rollouts = 1, 0.0, 0
    path = None if folder is None else os.path.join(folder, f"{arm}.npz")
    check = nudges(task, slopes, seed) if check is None else check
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
        setting_cols = stride_columns(task, k, names=[n for n in task.space.tuned if n != GAIN])
        gain_cols = stride_columns(task, k, names=[GAIN])
        parents = _cycle(pop, beam.beam * beam.fan)

        def draws(base, with_gain=False):
            z = base.copy()
            z[:, :, setting_cols] = SIGMA * rng.standard_normal((n, base.shape[1], len(setting_cols))).astype(
                np.float32
            )
            if with_gain:
                z[:, :, gain_cols] = GAIN_SIGMA * rng.standard_normal((n, base.shape[1], len(gain_cols))).astype(
                    np.float32
                )
            return z

        def score(z, batch=pert):
            flat = z.reshape(-1, d)
            v, _ = values(sub, flat, np.repeat(slopes, z.shape[1]), pert=per_row(batch, z.shape[1]))
            return v.reshape(n, z.shape[1])

        z = draws(parents)
        value = score(z)
        if arm == "gradient":
            top, _ = _best(z, value, n, beam.refine)
            adam = gradient_tune(
                sub,
                np.repeat(slopes, beam.refine),
                top.reshape(-1, d),
                settings,
                pert=per_row(pert, beam.refine),
                checkpoint=None if folder is None else os.path.join(folder, f"adam-{k}.npz"),
                fingerprint=fingerprint,
                progress=progress,
                label=f"stride {k} adam",
                free=cols,
            )
            extra_z = adam["best_z"].reshape(n, beam.refine, d)
            extra_value = adam["best_value"].reshape(n, beam.refine)
        else:
            extra_z = draws(_cycle(pop, beam.refine * settings.iterations), with_gain=task.feedback)
            extra_value = score(extra_z)
        finalists, final_value = _best(
            np.concatenate([z, extra_z], axis=1), np.concatenate([value, extra_value], axis=1), n, 2 * beam.beam
        )
        # A grasp that only grazes the capture band is lost to rounding (a rollout compiled
        # another way, e.g. the single replay, misses it), and a robust J can fit its training
        # draws: finalists are ranked by the mean of their J and their J on the check batch, so
        # robust successes come first, then fragile ones, then near misses.
        final_value = 0.5 * (final_value + score(finalists, check))
        pop, pop_value = _best(finalists, final_value, n, beam.beam)
        rollouts += beam.rollouts(settings, samples_of(pert), samples_of(check))
        wall += time.perf_counter() - t0
        if progress:
            made = np.mean(pop_value[:, 0] > k + 1)
            print(
                f"{arm}: stride {k} of {task.strides}: best J median {np.median(pop_value[:, 0]):.3f}, "
                f"{made:.0%} of slopes make {k} ({wall:.0f} s)",
                file=sys.stderr,  # progress: stdout is the report (--json)
                flush=True,
            )
        if path is not None:
            _checkpoint.save(
                path,
                fingerprint,
                {"beam_z": pop, "beam_value": pop_value, "level": k, "wall": wall, "rollouts": rollouts},
            )
    return {"beam_z": pop, "beam_value": pop_value, "levels": task.strides, "rollouts": rollouts, "wall": wall}
