"""Robust polish: an elitist evolution strategy on the robust objective, from a search's beam.

The curriculum (:mod:`._curriculum`) finds schedules that make all ``K`` strides nominally, but
its levels score a candidate on its first ``k`` strides only, so whether a schedule keeps its
strides under the perturbations is decided late, on few draws. The polish starts from the
curriculum's final beam and scores every candidate on the whole task over a large training
batch of ``R`` perturbed rollouts (the robust ``J``: the mean, or CVaR, of the per-draw ``J``;
common random numbers, the same batch every generation). A ``(mu + lambda)`` evolution
strategy: each generation draws ``population`` children per slope, each a random elite member
plus ``sigma N(0, I)`` in ``z`` space (``sigma`` decaying geometrically from ``sigma0`` to
``sigma1``; the stride feedback's gain coordinates move by :data:`GAIN_STEP` times that), and
keeps the ``keep`` best of elite and children. The best ``J`` per slope never decreases.

Why not Adam here: ``J`` over a batch is piecewise smooth, with a jump wherever one draw gains
or loses a stride, and a schedule that is robust sits where the jumps of many draws balance;
the forward-mode gradient sees only the smooth parts (measured at 0.1 rad: 30 Adam iterations
from the beam moved held-out success by < 1 point; this polish moved it from 87 % to 98-100 %).

Checkpointed every generation (``.npz``): an interrupted polish resumes and ends as an
uninterrupted one would (each generation draws from its own stream: seed, generation).
"""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np

from jaxbrach import InputError

from . import _checkpoint
from ._curriculum import _best
from ._objective import Task
from ._optimize import per_row, samples_of, values
from ._progress import Progress
from ._space import GAIN

GAIN_STEP = 0.25  # the feedback gain's mutation relative to sigma (gain 1 per unit z at gain 0)


@dataclasses.dataclass(frozen=True)
class Polish:
    """Sizes of the polish: ``generations`` of ``population`` children per slope, ``keep`` elite,
    mutation ``sigma0 -> sigma1`` in ``z`` space (``generations = 0``: no polish)."""

    generations: int = 16
    population: int = 32
    keep: int = 8
    sigma0: float = 0.3
    sigma1: float = 0.05

    def validate(self) -> Polish:
        for name in ("generations", "population", "keep"):
            value = getattr(self, name)
            if int(value) != value or value < (0 if name == "generations" else 1):
                raise InputError(f"{name}={value} must be an integer >= {0 if name == 'generations' else 1}")
        if not 0 < self.sigma1 <= self.sigma0:
            raise InputError(f"sigma0={self.sigma0:g}, sigma1={self.sigma1:g}: need 0 < sigma1 <= sigma0")
        return self

    def sigma(self, generation: int) -> float:
        frac = generation / max(self.generations - 1, 1)
        return float(self.sigma0 * (self.sigma1 / self.sigma0) ** frac)

    def rollouts(self, start: int, samples: int) -> int:
        """Rollouts per slope from ``start`` candidates (each of the R draws counts)."""
        return (start + self.generations * self.population) * samples


def polish(
    task: Task,
    slopes,
    start,
    sizes: Polish,
    pert,
    *,
    seed: int = 0,
    checkpoint: str | None = None,
    fingerprint: str = "",
    progress: bool = True,
    label: str = "polish",
    stop_after: int | None = None,
) -> dict:
    """Polish the candidates ``start`` (S, C, D) per slope on the robust objective of ``task``.

    ``pert``: the training batch, leading axes ``(S, R)``. Returns ``elite_z`` (S, keep, D) and
    ``elite_value`` (S, keep), best first, ``generations`` run, ``rollouts`` per slope, ``wall`` s.
    ``stop_after`` ends the call after that many generations (as an interruption would).
    """
    slopes = np.asarray(slopes, np.float32)
    start = np.asarray(start, np.float32)
    n, _, d = start.shape
    step = np.where(np.array([name == GAIN for name, _ in task.space.entries]), GAIN_STEP, 1.0).astype(np.float32)

    def score(z):
        m = z.shape[1]
        v, _ = values(task, z.reshape(n * m, d), np.repeat(slopes, m), pert=per_row(pert, m))
        return v.reshape(n, m)

    def best(z, v):
        return _best(z, v, n, sizes.keep)

    done, wall = 0, 0.0
    if checkpoint is not None and os.path.exists(checkpoint):
        arrays, _ = _checkpoint.load(checkpoint, fingerprint)
        elite, elite_value = arrays["elite_z"], arrays["elite_value"]
        done, wall = int(arrays["generation"]), float(arrays["wall"])
    else:
        t0 = time.perf_counter()
        elite, elite_value = best(start, score(start))
        wall = time.perf_counter() - t0
    bar = Progress(sizes.generations, label, enabled=progress)
    first = done
    for g in range(first, sizes.generations):
        if stop_after is not None and g - first >= stop_after:
            break
        t0 = time.perf_counter()
        rng = np.random.default_rng([seed, g])
        parents = elite[np.arange(n)[:, None], rng.integers(0, elite.shape[1], (n, sizes.population))]
        noise = rng.standard_normal(parents.shape).astype(np.float32)
        children = (parents + sizes.sigma(g) * step * noise).astype(np.float32)
        elite, elite_value = best(
            np.concatenate([elite, children], axis=1), np.concatenate([elite_value, score(children)], axis=1)
        )
        wall += time.perf_counter() - t0
        bar.update(g + 1, f"best J median {np.median(elite_value[:, 0]):.3f}")
        if checkpoint is not None:
            _checkpoint.save(
                checkpoint,
                fingerprint,
                {"elite_z": elite, "elite_value": elite_value, "generation": g + 1, "wall": wall},
            )
        done = g + 1
    bar.close(f"best J median {np.median(elite_value[:, 0]):.3f}")
    return {
        "elite_z": elite,
        "elite_value": elite_value,
        "generations": done,
        "rollouts": dataclasses.replace(sizes, generations=done).rollouts(start.shape[1], samples_of(pert)),
        "wall": wall,
    }
