"""Batched gradient tuning (optax Adam, forward-mode gradients) and the random-search baseline.

Both work on a flat batch of ``P`` independent problems (``P = slopes x restarts``): row ``p`` of
``z`` (shape (P, D)) is tuned on the member at ``slopes[p]``. One iteration simulates one
rollout per row (R perturbed ones when robust: ``pert`` then holds each row's own training batch,
leading axes ``(P, R)``, see :func:`per_row`) and its forward-mode derivative with respect to
the ``D`` coordinates (``jax.jacfwd``: cheap for a handful of parameters, memory independent of
the horizon). Python loops over *iterations* only, never over time steps or rollouts.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from . import _checkpoint
from ._objective import Task, evaluate
from ._progress import Progress


@dataclasses.dataclass(frozen=True)
class Settings:
    """Optimiser settings.

    Attributes:
        iterations: Adam steps at most (each simulates one rollout per problem).
        lr: peak learning rate in ``z`` space (cosine decay to ``lr / 10``).
        patience: stop a problem after this many iterations without a better ``J``; the run
            ends when every problem has stopped.
        checkpoint_every: iterations between checkpoints.
    """

    iterations: int = 60
    lr: float = 0.1
    patience: int = 20
    checkpoint_every: int = 5

    def optimizer(self) -> optax.GradientTransformation:
        schedule = optax.cosine_decay_schedule(self.lr, max(self.iterations, 1), alpha=0.1)
        return optax.adam(schedule)


_COMPILED: dict = {}


def _grad_fn(task: Task, robust: bool, free: tuple[int, ...] | None = None):
    """``grads(z, slopes, pert) -> (dJ/dz, J, success rate)`` over a batch, compiled once per task.

    With ``free`` (coordinate indices) only those columns of ``dJ/dz`` are computed (forward
    mode costs one tangent per column); the others are returned as 0.
    """
    key = ("grad", task, robust, free)
    if key not in _COMPILED:
        cols = jnp.arange(task.space.dim) if free is None else jnp.asarray(free)

        def objective(w, z, slope, pert):
            value, summary = evaluate(task, z.at[cols].set(w), slope, pert if robust else None)
            return value, (value, jnp.mean(summary.success.astype(value.dtype)))

        def one(z, slope, pert):
            g, aux = jax.jacfwd(objective, has_aux=True)(z[cols], z, slope, pert)
            return jnp.zeros_like(z).at[cols].set(g), aux

        grad = jax.vmap(one, in_axes=(0, 0, 0 if robust else None))

        def run(z, slopes, pert):
            g, (value, success) = grad(z, slopes, pert)
            return jnp.where(jnp.isfinite(g), g, 0.0), value, success

        _COMPILED[key] = jax.jit(run)
    return _COMPILED[key]


def gradients(task: Task, z, slopes, *, pert=None):
    """``(dJ/dz, J, success rate)`` of each row of ``z`` (P, D) on ``slopes`` (P,), forward mode.

    Non-finite gradient entries are set to 0 (a rollout that blew up gives no direction).
    """
    fn = _grad_fn(task, pert is not None)
    out = fn(jnp.asarray(z, jnp.float32), jnp.asarray(slopes, jnp.float32), _none_pert() if pert is None else pert)
    return tuple(np.asarray(x) for x in out)


def _adam_fn(settings: Settings):
    key = ("adam", settings)
    if key not in _COMPILED:
        opt = settings.optimizer()
        _COMPILED[key] = jax.jit(lambda g, state, z: opt.update(-g, state, z))  # maximise J
    return _COMPILED[key]


def _value_fn(task: Task, robust: bool, smooth: bool | None = None):
    """``values(z, slopes, pert) -> (J, success rate)`` over a batch, compiled once."""
    key = ("value", task, robust, smooth)
    if key not in _COMPILED:

        def one(z, slope, pert):
            value, summary = evaluate(task, z, slope, pert if robust else None, smooth=smooth)
            return value, jnp.mean(summary.success.astype(value.dtype))

        _COMPILED[key] = jax.jit(jax.vmap(one, in_axes=(0, 0, 0 if robust else None)))
    return _COMPILED[key]


def _none_pert():
    return jnp.zeros(())


def per_row(pert, repeats: int):
    """Each slope's training batch (leading axes ``(S, R)``) repeated for ``repeats`` consecutive
    rows per slope: leading axes ``(S * repeats, R)`` (``None`` stays ``None``)."""
    return None if pert is None else jax.tree.map(lambda x: jnp.repeat(x, repeats, axis=0), pert)


def samples_of(pert) -> int:
    """R, the perturbed rollouts per row of a per-row batch (1 for ``None``)."""
    return 1 if pert is None else int(jax.tree.leaves(pert)[0].shape[1])


def gradient_tune(
    task: Task,
    slopes,
    z0,
    settings: Settings,
    *,
    pert=None,
    checkpoint: str | None = None,
    fingerprint: str = "",
    progress: bool = True,
    stop_after: int | None = None,
    label: str = "adam",
    free: tuple[int, ...] | None = None,
) -> dict:
    """Tune every row of ``z0`` (shape (P, D)) on its slope (``slopes`` shape (P,), rad).

    Adam on ``-J`` with a cosine schedule, safeguarded by backtracking: each iteration evaluates
    ``J`` and its gradient at the current point; a point better than the best so far becomes
    the best and Adam's update from it is the next trial step (at twice the previous step
    scale, at most 1); a worse point is rejected and the next trial is the best point plus half
    the previous step along the best point's Adam direction. So the best ``J`` never decreases,
    which matters because ``J`` jumps where a stride is gained or lost. A problem whose best has
    not improved for ``settings.patience`` iterations stops (early stopping); the run ends when
    all have stopped or after ``settings.iterations``.

    With ``checkpoint`` (a ``.npz`` path) the optimiser state is saved every
    ``settings.checkpoint_every`` iterations and at the end, and a run finding that file
    resumes from it (same ``fingerprint`` required) and gives the same result as one that was
    never interrupted. ``stop_after`` stops after that many iterations in this call (as an
    interruption would). ``free``: tune only these coordinates (indices into ``z``'s columns).

    Returns a dict: ``best_z`` (P, D), ``best_value`` (P,) the best ``J`` seen, ``best_success``
    (P,), ``history`` (iterations, P) of ``J``, ``iterations`` run, ``rollouts`` per row, ``wall`` s.
    """
    slopes = jnp.asarray(slopes, jnp.float32)
    z = np.asarray(z0, np.float32)
    p = z.shape[0]
    opt_state = settings.optimizer().init(jnp.asarray(z))
    robust = pert is not None
    pert = _none_pert() if pert is None else pert
    best_z, best_value = z.copy(), np.full(p, -np.inf, np.float32)
    best_success, best_dir = np.zeros(p, np.float32), np.zeros_like(z)
    scale, stall, start = np.ones(p, np.float32), np.zeros(p, np.int32), 0
    history = np.full((settings.iterations, p), np.nan, np.float32)
    wall = 0.0
    if checkpoint is not None and os.path.exists(checkpoint):
        arrays, trees = _checkpoint.load(checkpoint, fingerprint, {"opt": opt_state})
        opt_state = trees["opt"]
        z, best_z, best_value, best_success, best_dir, scale, stall, history = (
            arrays[k] for k in ("z", "best_z", "best_value", "best_success", "best_dir", "scale", "stall", "history")
        )
        start, wall = int(arrays["iteration"]), float(arrays["wall"])
    grads, adam = _grad_fn(task, robust, None if free is None else tuple(int(i) for i in free)), _adam_fn(settings)
    bar = Progress(settings.iterations, label, enabled=progress)
    it = start

    def save():
        if checkpoint is not None:
            _checkpoint.save(
                checkpoint,
                fingerprint,
                {
                    "z": z,
                    "best_z": best_z,
                    "best_value": best_value,
                    "best_success": best_success,
                    "best_dir": best_dir,
                    "scale": scale,
                    "stall": stall,
                    "iteration": it,
                    "history": history,
                    "wall": wall + time.perf_counter() - bar.start,
                },
                {"opt": opt_state},
            )

    while it < settings.iterations and np.any(stall < settings.patience):
        if stop_after is not None and it - start >= stop_after:
            break
        g, value, success = grads(jnp.asarray(z), slopes, pert)
        updates, new_state = adam(g, opt_state, jnp.asarray(z))
        value, success, updates = np.asarray(value), np.asarray(success), np.asarray(updates)
        better = value > best_value + 1e-6
        active = (stall < settings.patience) | better
        best_z = np.where(better[:, None], z, best_z)
        best_dir = np.where(better[:, None], updates, best_dir)
        best_value = np.where(better, value, best_value)
        best_success = np.where(better, success, best_success)
        scale = np.where(better, np.minimum(1.0, 2.0 * scale), 0.5 * scale).astype(np.float32)
        stall = np.where(better, 0, stall + 1).astype(np.int32)
        # Adam's moments only learn from accepted points
        opt_state = jax.tree.map(
            lambda new, old: jnp.where(jnp.asarray(better)[:, None], new, old) if jnp.ndim(new) == 2 else new,
            new_state,
            opt_state,
        )
        z = np.where(active[:, None], best_z + scale[:, None] * best_dir, z).astype(np.float32)
        history[it] = value
        it += 1
        bar.update(it, f"best J {np.max(best_value):.3f}  median {np.median(best_value):.3f}")
        if it % settings.checkpoint_every == 0:
            save()
    save()
    wall += bar.close(f"best J median {np.median(best_value):.3f}")
    return {
        "best_z": best_z,
        "best_value": best_value,
        "best_success": best_success,
        "history": history,
        "iterations": it,
        "rollouts": it * samples_of(pert if robust else None),
        "wall": wall,
        "done": it >= settings.iterations or not np.any(stall < settings.patience),
    }


def random_search(
    task: Task,
    slopes,
    z_center,
    samples: int,
    batch: int,
    *,
    keep: int = 1,
    sigma: float = 1.0,
    seed: int = 0,
    include_center: bool = True,
    pert=None,
    progress: bool = True,
    label: str = "random",
) -> dict:
    """The ``keep`` best of ``samples`` random points per problem (rows of ``z_center``, (P, D)).

    ``pert``: each problem's training batch, leading axes ``(P, R)`` (robust tuning).

    Points are ``z_center + sigma N(0, I)`` in ``z`` space (with ``include_center`` the first
    one is the centre itself), evaluated ``batch`` per problem at a time (one compile).
    Returns ``top_z`` (P, keep, D) and ``top_value`` (P, keep) best first, ``top_success``,
    ``rollouts`` per problem and ``wall`` s.
    """
    slopes = np.asarray(slopes, np.float32)
    center = np.asarray(z_center, np.float32)
    p, d = center.shape
    rng = np.random.default_rng(seed)
    robust = pert is not None
    values_of = _value_fn(task, robust)
    pert = _none_pert() if pert is None else pert
    top_z = np.repeat(center[:, None], keep, axis=1)
    top_value, top_success = np.full((p, keep), -np.inf, np.float32), np.zeros((p, keep), np.float32)
    chunks = -(-samples // batch)
    bar = Progress(chunks, label, enabled=progress)
    for c in range(chunks):
        noise = sigma * rng.standard_normal((p, batch, d)).astype(np.float32)
        if c == 0 and include_center:
            noise[:, 0] = 0.0
        z = center[:, None, :] + noise
        value, success = values_of(
            jnp.asarray(z.reshape(p * batch, d)),
            jnp.asarray(np.repeat(slopes, batch)),
            per_row(pert, batch) if robust else pert,
        )
        all_z = np.concatenate([top_z, z], axis=1)
        all_value = np.concatenate([top_value, np.asarray(value).reshape(p, batch)], axis=1)
        all_success = np.concatenate([top_success, np.asarray(success).reshape(p, batch)], axis=1)
        order = np.argsort(-all_value, axis=1, kind="stable")[:, :keep]
        rows = np.arange(p)[:, None]
        top_z, top_value, top_success = all_z[rows, order], all_value[rows, order], all_success[rows, order]
        bar.update(c + 1, f"best J median {np.median(top_value[:, 0]):.3f}")
    wall = bar.close(f"best J median {np.median(top_value[:, 0]):.3f}")
    return {
        "top_z": top_z,
        "top_value": top_value,
        "top_success": top_success,
        "rollouts": chunks * batch,
        "wall": wall,
    }


def values(task: Task, z, slopes, *, pert=None, smooth: bool | None = None):
    """``(J, success rate)`` of each row of ``z`` (P, D) on ``slopes`` (P,), as numpy arrays."""
    robust = pert is not None
    fn = _value_fn(task, robust, smooth)
    value, success = fn(
        jnp.asarray(z, jnp.float32), jnp.asarray(slopes, jnp.float32), _none_pert() if pert is None else pert
    )
    return np.asarray(value), np.asarray(success)


def fingerprint(**items) -> str:
    """A stable description of a run (JSON with sorted keys) for checkpoint matching."""
    return json.dumps(items, sort_keys=True, default=str)
