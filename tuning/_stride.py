"""Stride-length control: a per-stride ``nu0`` schedule that holds a commanded stride length.

The seed notes that the stride length can be adjusted through the oscillator's initial velocity
at each swing. Entry ``k`` of the schedule (``nu0``, rad/s, and by default ``alpha0``, rad) sets
stride ``k``; the gains and ``omega`` stay at the seed's hand-tuned values. Stride ``k``
depends only on entries ``0..k``, so the schedule is found stride by stride (shooting): with the
entries before ``k`` fixed, ``restarts`` candidates for entry ``k`` take Gauss-Newton steps
(minimum norm, one equation) on ``L_k(z_k) - target = 0`` with the exact Jacobian
``dL_k/dz_k`` (forward mode through the located grasps). The candidate kept is, among those
within half the tolerance, the one whose constant continuation makes the most later strides
(else the closest). ``z`` is the bounded coordinate of :mod:`._space`; steps are clipped to
``|dz| <= 0.5``.
"""

from __future__ import annotations

import json
import os

import jax
import jax.numpy as jnp
import numpy as np

import jaxbrach as jb

from ._objective import Task, evaluate
from ._progress import Progress
from ._replay import plain, record, rounded
from ._space import seed_values, space

_COMPILED: dict = {}
MAX_STEP = 0.5  # largest Newton step in z
RANGES = {"alpha0": (-2.4, -1.2), "nu0": (-2.0, 6.0), "omega": (2.5, 5.0)}  # rad, rad/s, rad/s: start spread
BUDGET_PER_STRIDE = 2.0  # s, the default time budget per stride


def check_tuned(tuned: tuple[str, ...], option: str = "tuned") -> tuple[str, ...]:
    """``tuned``, if every name can be set per stride (one of :data:`RANGES`); else :class:`InputError`."""
    for name in tuned:
        if name not in RANGES:
            raise jb.InputError(f"{option}: cannot set {name!r} per stride; choose from: {', '.join(RANGES)}")
    return tuned


def _length_fn(task: Task):
    """``f(z (B, D), slope, k) -> (L_k (B,), dL_k/dz_k (B, A), strides (B,))``, compiled once;
    ``z_k`` are the ``A`` coordinates of schedule entry ``k`` (one per tuned name)."""
    if task not in _COMPILED:
        names = len(task.space.tuned)  # z is name-major: coordinate j S + k is name j, entry k

        def one(z, slope, k):
            def length(zz):
                s = evaluate(task, zz, slope)[1]
                return s.stride_lengths[k], s.strides

            tangents = jnp.arange(z.shape[0])[None] == jnp.arange(names)[:, None] * task.space.stages + k
            tangents = tangents.astype(z.dtype)
            (value, strides), (grad, _) = jax.vmap(lambda t: jax.jvp(length, (z,), (t,)), out_axes=(None, 0))(tangents)
            return value, grad, strides

        _COMPILED[task] = jax.jit(jax.vmap(one, in_axes=(0, None, None)))
    return _COMPILED[task]


def stride_control(
    slope,
    target,
    *,
    strides=6,
    tol=0.02,
    controller="fl",
    u_max=5.0,
    duration=None,
    dt=2e-3,
    restarts=12,
    iterations=8,
    tuned=("alpha0", "nu0", "omega"),
    out="out/stride",
    max_swings=None,
    progress=True,
) -> dict:
    """A per-stride schedule making each of ``strides`` strides on ``slope`` (rad) ``target`` m.

    ``restarts`` Gauss-Newton candidates per stride start spread over :data:`RANGES` (a
    stratified design over the names in ``tuned``) and take ``iterations`` steps each. Returns the JSON-ready report: the replayed result
    (``stride_lengths``, ``max_error`` m, ``within_tol``), the schedule and its ``replay``
    command (``jaxbrach run --params``; the file is written in ``out/params``), the rollouts used
    and the wall time; the report is also written to ``out/stride.json``. ``max_swings``: forward swings allowed per
    stride (``None``: any number; 1: single-swing strides).
    """
    duration = float(BUDGET_PER_STRIDE * strides if duration is None else duration)
    check_tuned(tuned)
    sp = space(controller, stages=strides, tuned=tuned)
    task = Task(
        space=sp,
        strides=strides,
        duration=duration,
        u_max=u_max,
        mode="stride",
        target=target,
        dt=dt,
        max_swings=max_swings,
    ).validate()
    if int(restarts) != restarts or restarts < 1 or int(iterations) != iterations or iterations < 1:
        raise jb.InputError(f"restarts={restarts} and iterations={iterations} must be integers >= 1")
    base = seed_values(controller, strides)
    shape = (len(tuned), strides)  # z as (name, entry)
    z = sp.inverse(base).reshape(shape)
    rng = np.random.default_rng(0)
    grid = [
        np.linspace(lo, hi, restarts)[rng.permutation(restarts) if j else np.arange(restarts)]
        for j, (lo, hi) in enumerate(RANGES[n] for n in tuned)
    ]
    starts = np.stack(
        [sp.inverse({**base, **{n: np.full(strides, g[r]) for n, g in zip(tuned, grid)}}) for r in range(restarts)]
    ).reshape((restarts,) + shape)
    fn = _length_fn(task)
    bar = Progress(strides * iterations, "newton", enabled=progress)
    for k in range(strides):
        cand = np.repeat(z[None], restarts, axis=0)
        cand[:, :, k:] = starts[:, :, k:]
        best_err, best_made, best_zk = np.full(restarts, np.inf), np.zeros(restarts), cand[:, :, k].copy()
        for i in range(iterations):
            flat = jnp.asarray(cand.reshape(restarts, -1), jnp.float32)
            length, grad, made = (np.asarray(a) for a in fn(flat, jnp.float32(slope), k))
            err = np.where(made > k, length - target, np.inf)
            better = np.abs(err) < np.abs(best_err)
            best_err, best_made = np.where(better, err, best_err), np.where(better, made, best_made)
            best_zk = np.where(better[:, None], cand[:, :, k], best_zk)
            norm2 = np.sum(grad * grad, axis=1)
            ok = np.isfinite(err) & (norm2 > 1e-12)
            step = -np.where(ok, err / np.where(ok, norm2, 1.0), 0.0)[:, None] * grad  # minimum norm
            cand[:, :, k:] = (cand[:, :, k] + np.clip(step, -MAX_STEP, MAX_STEP))[:, :, None]
            bar.update(k * iterations + i + 1, f"stride {k + 1}: best error {np.min(np.abs(best_err)):.4f} m")
        close = np.abs(best_err) <= tol / 2
        pick = int(np.argmax(np.where(close, best_made, -1))) if close.any() else int(np.argmin(np.abs(best_err)))
        z[:, k:] = best_zk[pick][:, None]
    z = z.reshape(-1)
    wall = bar.close()
    folder = os.path.join(out, "params")
    os.makedirs(folder, exist_ok=True)
    rec = record(
        task,
        rounded(sp, z),
        float(slope),
        os.path.join(folder, f"stride-slope-{float(slope):.2f}.json"),
        file_dt=dt,
        provenance=jb.provenance_now("python -m tuning stride", target=target),
    )
    seed_rec = record(task, plain(sp, base), float(slope), os.path.join(folder, "seed-values.json"), file_dt=dt)
    errors = [abs(v - target) for v in rec["stride_lengths"]]
    rec.update(
        {
            "target": target,
            "tol": tol,
            "max_error": max(errors) if rec["success"] else None,
            "within_tol": bool(rec["success"] and max(errors) <= tol),
            "seed_stride_lengths": seed_rec["stride_lengths"],
            "budget": {
                "rollouts": int(strides * iterations * restarts),
                "restarts": restarts,
                "iterations": iterations,
            },
            "wall_s": wall,
        }
    )
    jb.write_text(os.path.join(out, "stride.json"), json.dumps(rec, indent=1) + "\n")
    return rec


def stride_table(rec: dict) -> str:
    """Plain-text report of :func:`stride_control`."""
    lines = [
        f"stride control on {rec['slope']:g} rad: target {rec['target']:g} m +- {rec['tol']:g} m, "
        f"{rec['strides']} strides made ({'success' if rec['success'] else rec['failure']})",
        "  stride  length [m]  error [m]   seed's length [m]",
    ]
    for k, v in enumerate(rec["stride_lengths"]):
        s = rec["seed_stride_lengths"][k] if k < len(rec["seed_stride_lengths"]) else float("nan")
        lines.append(f"  {k + 1:>6}  {v:>10.4f}  {v - rec['target']:>+9.4f}   {s:>10.4f}")
    verdict = "holds" if rec["within_tol"] else "does NOT hold"
    lines += [
        f"  max error {rec['max_error']} m: {verdict} the tolerance",
        f"  nu0 schedule (rad/s): {', '.join(f'{v:g}' for v in rec['params']['nu0'])}",
        f"  replay: {rec['replay']}  ({rec['budget']['rollouts']} rollouts, {rec['wall_s']:.0f} s)",
    ]
    return "\n".join(lines)
