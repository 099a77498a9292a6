"""The law-free walk's steps: a plan fitted to a traced climb (:func:`from_trace`), turned with
the member (:func:`tilt`), walked up the slope (:func:`steepest`), confirmed at a finer step
(:func:`verify`), saved (:func:`save_plan`) and described stride by stride (:func:`describe`).
:func:`tuning.plan.bound` strings them together (module :mod:`tuning.plan.law_free`)."""

from __future__ import annotations

import dataclasses
import hashlib
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

import jaxbrach as jb

from .. import _checkpoint
from .problem import (
    DEFAULT_MARGINS,
    FEASIBLE,
    MIN_DURATION,
    Plan,
    Problem,
    body_and_size,
    pack,
    rules,
    stride_columns,
    stride_path,
    unpack,
)
from .solve import compiled_residual, levenberg_marquardt

MAX_MARGIN = 0.2  # rad: a plan turned down further is a start, not a confirmation


def _fit_knots(knots, frac, values):
    """The piecewise linear history through ``knots`` evenly spaced values closest (least squares)
    to ``values`` (samples, motors) at ``frac`` (samples,) of the stride."""
    hat = np.maximum(0.0, 1.0 - np.abs(frac[:, None] * (knots - 1) - np.arange(knots)[None]))
    return np.linalg.lstsq(hat, values, rcond=None)[0]


def from_trace(problem: Problem, trace) -> np.ndarray:
    """An initial plan from a simulated rollout's trace (``output="trace"``, ``decimate=1``) that
    makes ``problem.strides`` strides: each stride's torque sampled at the knots, its duration,
    and the post-impact states it starts from."""
    _, n, m = body_and_size(problem)
    t = np.asarray(trace.t)
    stride = np.asarray(trace.stride)
    tau = np.asarray(trace.tau).reshape(len(t), -1)[:, :m]
    y = np.concatenate([np.asarray(trace.q), np.asarray(trace.dq)], axis=1)
    u, t_raw, x = [], [], []
    for k in range(problem.strides):
        idx = np.flatnonzero(stride == k)
        if idx.size < 2:
            raise ValueError(f"the trace makes {int(stride.max())} strides; {problem.strides} are needed")
        t0, t1 = t[idx[0]] if k == 0 else t[idx[0] - 1], t[idx[-1]]
        u.append(_fit_knots(problem.knots, (t[idx] - t0) / (t1 - t0), tau[idx]))
        duration = max(t1 - t0, MIN_DURATION + 1e-3)
        t_raw.append(np.log(np.expm1(duration - MIN_DURATION)))
        for j in range(problem.segments):
            if k > 0 or j > 0:
                at = t0 + (t1 - t0) * j / problem.segments
                x.append(y[idx[0]] if j == 0 else np.array([np.interp(at, t[idx], col) for col in y[idx].T]))
    return np.asarray(
        pack(
            Plan(
                np.clip(np.asarray(u), -problem.u_max, problem.u_max),
                np.asarray(t_raw),
                np.asarray(x).reshape(-1, 2 * n),
            )
        )
    )


def tilt(problem: Problem, z, delta) -> np.ndarray:
    """Plan ``z`` turned with a member ``delta`` rad steeper, as a warm start: every segment start
    rotated about the handhold (``theta1 + delta``), the first stride's by the share of the
    stride it starts at (that stride starts from rest)."""
    _, n, _ = body_and_size(problem)
    plan = unpack(problem, jnp.asarray(z))
    g = problem.segments
    share = np.array([min(1.0, r / g) for r in range(1, problem.strides * g)])
    return np.asarray(pack(plan._replace(x=plan.x.at[:, 0].add(delta * share))))


class Frontier(NamedTuple):
    """The slope walk: the steepest slope (rad) solved, its plan, and every solve as
    ``(slope, largest residual, iterations, seconds)``."""

    slope: float
    z: np.ndarray
    solves: list


def steepest(
    problem: Problem,
    z,
    slope,
    *,
    step=0.025,
    min_step=0.00625,
    stop=1.5,
    iters=800,
    solves=(),
    progress=None,
    checkpoint=None,
) -> Frontier:
    """Walk the slope up from ``slope`` (rad), where plan ``z`` solves: try ``slope + step``
    warm-started from the last solution tilted by ``step`` (:func:`tilt`), halve ``step`` where a solve fails, stop when ``step``
    falls below ``min_step`` or the next slope is past ``stop``. ``solves`` continues an earlier
    walk's log; ``progress(slope, solve, ok)`` and ``checkpoint(frontier, step)`` are called after
    each solve (the latter to resume from: :func:`bound` passes ``step`` back in)."""
    solves = list(solves)
    best_slope, best = float(slope), np.asarray(z)
    while step >= min_step - 1e-12 and best_slope + step <= stop + 1e-12:
        trial = round(best_slope + step, 6)
        s = levenberg_marquardt(problem, tilt(problem, best, trial - best_slope), trial, iters=iters)
        ok = s.worst < FEASIBLE
        solves.append((trial, s.worst, s.iterations, s.seconds))
        if ok:
            best_slope, best = trial, s.z
        else:
            step /= 2.0
        if progress is not None:
            progress(trial, s, ok)
        if checkpoint is not None:
            checkpoint(Frontier(best_slope, best, solves), step)
    return Frontier(best_slope, best, solves)


class Refined(NamedTuple):
    """A plan solved again at ``refine`` times the steps: the largest residual of the original plan
    there, after the re-solve, its iterations, how far its torque knots moved (N m), and the slope
    (rad) it was solved at (below the walk's where the re-solve there failed and it was turned down)."""

    refine: int
    residual_before: float
    residual_after: float
    iterations: int
    torque_change: float
    slope: float


def verify(
    problem: Problem,
    z,
    slope,
    refine=4,
    iters=800,
    save: str | None = None,
    source: str = "",
    descend=0,
    down_step=0.00625,
    margin=0.0,
) -> Refined:
    """Integrate plan ``z`` at ``slope`` with ``refine`` times the steps and solve it again from
    there: a solution that is not an artefact of the step size solves again in a few iterations
    with its torques nearly unchanged. Where it does not, ``descend`` more tries turn the plan down
    ``down_step`` rad at a time (:func:`tilt`) and solve it there at the finer step, so the slope
    reported is the steepest one the finer step confirms. ``margin`` (rad): start the re-solves
    that much below ``slope``, the plan turned down first, so the confirmed plan keeps the
    clearance a steeper member needed. ``save``: write the re-solved plan there
    (:func:`save_plan`, ``source``: :func:`source_of` the parameter file it came from)."""
    finer = dataclasses.replace(problem, steps=problem.steps * refine)
    z = jnp.asarray(z)
    top = round(float(slope) - margin, 6)
    start = jnp.asarray(tilt(finer, z, top - float(slope))) if margin else z
    before = float(jnp.max(jnp.abs(compiled_residual(start, jnp.asarray(top, z.dtype), finer))))
    at, s = top, levenberg_marquardt(finer, start, top, iters=iters)
    for k in range(1, descend + 1):
        if s.worst < FEASIBLE:
            break
        at = round(top - k * down_step, 6)
        s = levenberg_marquardt(finer, tilt(finer, z, at - float(slope)), at, iters=iters)
    change = float(jnp.max(jnp.abs(unpack(problem, jnp.asarray(s.z)).u - unpack(problem, z).u)))
    if save:
        save_plan(save, finer, s.z, at, s.worst, source)
    return Refined(refine, before, s.worst, s.iterations, change, at)


def source_of(sc: jb.Scenario) -> str:
    """The sha256 of a scenario's canonical JSON, its provenance left out (:func:`jaxbrach.canonical`):
    what a plan records of the file it was solved from, unchanged when a resumed run rewrites
    the file with a new date."""
    return hashlib.sha256(jb.canonical(sc).encode()).hexdigest()


def save_plan(path: str, problem: Problem, z, slope, worst, source: str) -> None:
    """A solved plan as ``.npz`` (atomic; what ``python -m tuning track`` replays): ``z``, the
    slope (rad), its largest residual, the problem's knots, segments and steps, its tail
    (mass, inertia, length, com; empty without) and motor limits, and ``source`` (:func:`source_of`) of
    the parameter file whose robot, start and rules the problem took."""
    tail = problem.robot.tail
    _checkpoint.save(
        path,
        source,
        dict(
            z=z,
            slope=slope,
            largest_residual=worst,
            knots=problem.knots,
            segments=problem.segments,
            steps=problem.steps,
            tail=[] if tail is None else [float(getattr(tail, f.name)) for f in dataclasses.fields(tail)],
            u_max=problem.u_max,
        ),
    )


def problem_of(sc: jb.Scenario, *, knots=40, segments=4, steps=300, margins=DEFAULT_MARGINS) -> Problem:
    """The bound's problem for a scenario's robot, start, motors, member and time budget, kept
    ``margins`` inside the rollout's rules."""
    if getattr(sc.world, "kind", None) != "member":
        raise jb.InputError(f"the bound reads a sloped member's frame; this file's world is a {sc.world.kind}")
    if steps % segments or knots < 2 or segments < 1:
        raise jb.InputError(f"--steps={steps} must be a multiple of --segments={segments}, --knots={knots} >= 2")
    robot = jb.cast(sc.robot, jnp.float64)
    limits = [sc.u_max] + ([] if robot.tail is None else [sc.tail_u_max])
    if not np.all(np.isfinite(limits)):
        raise jb.InputError(f"the bound needs finite motor limits; this file has {limits} N m")
    return Problem(
        robot=robot,
        q0=jnp.asarray(sc.q0, jnp.float64),
        u_max=jnp.asarray(limits, jnp.float64),
        capture_tol=float(sc.world.capture_tol),
        min_stride=float(sc.world.min_stride),
        duration=float(sc.config.duration),
        margins=margins,
        strides=int(sc.config.target_strides),
        knots=knots,
        segments=segments,
        steps=steps,
    )


def describe(problem: Problem, z, slope) -> dict:
    """What a plan does: per stride its duration (s), stride length along the member (m), peak
    torque per motor (N m), the share of knots at the motor limit, and the least clearance of
    the elbow and other strikers below the member (m)."""
    body, n, m = body_and_size(problem)
    z = jnp.asarray(z)
    plan = unpack(problem, z)
    rows = []
    for k in range(problem.strides):
        c, duration, path, _ = stride_path(problem, k, z[stride_columns(problem, k)])
        r = rules(problem, body, c, path, jnp.asarray(slope), k)
        u = np.abs(np.asarray(plan.u[k]))
        rows.append(
            {
                "duration": round(float(duration), 4),
                "stride": round(float(r.along[-1]), 4),
                "peak_torque": [round(float(v), 3) for v in u.max(axis=0)],
                "at_limit": [round(float(v), 3) for v in np.mean(u >= 0.99 * np.asarray(problem.u_max), axis=0)],
                "clearance": round(float(-np.max(np.asarray(r.striker_heights))), 4),
            }
        )
    return {"per_stride": rows}
