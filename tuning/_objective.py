"""The tuning objective: K single-swing strides from rest, scored so that failures have gradients.

A stride is single-swing when the gripper's polar angle makes at most one forward swing between
grasps (``SimConfig.max_swings = 1``: a back-swing, then one forward swing to the member); a
stride that begins a second forward swing fails with ``multi_swing``, so the tuner cannot pump.

Score ``J`` (to maximise) of one rollout that made ``n`` of ``K`` strides:

* success (``n = K`` grasps, no bar strike, within the horizon; ``|tau| <= u_max`` always
  holds, the motor limit clips it): ``J = K + 1 + r`` with, in ``"climb"`` mode, ``r`` the
  progress along the member per second (m/s; the last handhold's distance along the member
  over the time of the K-th grasp), and in ``"stride"`` mode ``r = 1 / (1 + mse / scale^2)``,
  ``mse`` the mean squared error (m^2) of the K stride lengths from the commanded one and
  ``scale`` :data:`STRIDE_SCALE`;
* failure: ``J = n + w exp(m / scale)``, ``m < 0`` the summary's ``best_margin`` (m): how close
  the failing stride came to a grasp, so its gradient pushes the gripper towards the member;
  ``w = 1/2`` after a timeout and ``1/4`` after a bar strike (the strike penalty).

So any success beats any failure, more strides beat fewer, and within a class ``J`` is smooth
almost everywhere. The margin's ``scale`` is :data:`MARGIN_SCALE`.

Robust tuning averages ``J`` over a fixed batch of perturbed rollouts (:func:`perturbations`:
initial state and the plant's link masses and inertias; the controller keeps the nominal model),
the same batch at every iteration (common random numbers), so the objective stays deterministic.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

import jaxbrach as jb

from ._space import Space

MARGIN_SCALE = 0.05  # m
STRIDE_SCALE = 0.005  # m
STRIKES = (jb.FAILURES.index("gripper_strike"), jb.FAILURES.index("elbow_strike"))


@dataclasses.dataclass(frozen=True)
class Task:
    """What is tuned for (static: one compile per task and space).

    Attributes:
        space: the tuned parameters and their bounds.
        strides: K, consecutive single-swing strides from the straight-down rest state.
        duration: s, time budget for the K strides (the rollout's horizon).
        u_max: N m, elbow torque limit.
        mode: ``"climb"`` (maximise progress along the member per second) or ``"stride"``
            (hold ``target`` m per stride).
        target: m, commanded stride length (``"stride"`` mode).
        dt: s, RK4 step.
        robust: number of perturbed rollouts averaged per evaluation (0: the nominal one only).
        smooth_limit: optimise with the smooth ``tanh`` torque limit (results are always
            re-evaluated with the hard limit that ``jaxbrach run`` uses).
        max_swings: forward swings allowed per stride (1: single-swing strides; ``None``: any).
    """

    space: Space
    strides: int = 5
    duration: float = 12.0
    u_max: float = 5.0
    mode: str = "climb"
    target: float = 0.5
    dt: float = 1e-3
    robust: int = 0
    smooth_limit: bool = False
    max_swings: int | None = 1

    def config(self, smooth: bool | None = None) -> jb.SimConfig:
        return jb.SimConfig(
            dt=self.dt,
            duration=self.duration,
            target_strides=self.strides,
            smooth_limit=self.smooth_limit if smooth is None else smooth,
            max_swings=self.max_swings,
        ).validate()

    def validate(self) -> "Task":
        if self.mode not in ("climb", "stride"):
            raise jb.InputError(f"mode={self.mode!r} is not one of: climb, stride")
        if int(self.strides) != self.strides or self.strides < 1:
            raise jb.InputError(f"strides={self.strides} must be an integer >= 1")
        if int(self.robust) != self.robust or self.robust < 0:
            raise jb.InputError(f"robust={self.robust} must be an integer >= 0")
        for name in ("u_max", "target", "duration", "dt"):
            value = getattr(self, name)
            if not (value > 0 and value < float("inf")):
                raise jb.InputError(f"{name}={value:g} must be a positive finite number")
        self.config()  # SimConfig's own rules: dt, duration, max_swings
        return self


def progress(summary: jb.Summary, slope) -> jax.Array:
    """Distance (m) along the member from the first handhold to the last grasp (0 if none)."""
    k = summary.strides
    points = jnp.where(jnp.isfinite(summary.grasp_points), summary.grasp_points, 0.0)
    last = jnp.where(k > 0, points[jnp.maximum(k - 1, 0)], 0.0)
    return jnp.cos(slope) * last[0] + jnp.sin(slope) * last[1]


def score(task: Task, summary: jb.Summary, slope) -> jax.Array:
    """``J`` of one rollout (see the module docstring); finite for every summary."""
    n = summary.strides.astype(summary.end_time.dtype)
    success = summary.success
    if task.mode == "climb":
        time = jnp.where(success, summary.end_time, 1.0)
        bonus = progress(summary, slope) / time
    else:
        err = jnp.where(jnp.isfinite(summary.stride_lengths), summary.stride_lengths - task.target, 0.0)
        bonus = 1.0 / (1.0 + jnp.mean(err * err) / STRIDE_SCALE**2)
    margin = jnp.where(jnp.isfinite(summary.best_margin), summary.best_margin, -10.0)
    margin = jnp.minimum(margin, 0.0)
    weight = jnp.where(jnp.isin(summary.failure, jnp.array(STRIKES)), 0.25, 0.5)
    failed = n + weight * jnp.exp(margin / MARGIN_SCALE)
    value = jnp.where(success, task.strides + 1.0 + bonus, failed)
    return jnp.where(jnp.isfinite(value), value, n)


class Perturbation(NamedTuple):
    """One perturbed rollout: offsets of the rest state and scale factors of the plant."""

    dq0: jax.Array  # (2,) rad, added to the rest configuration q0 = (0, 0)
    ddq0: jax.Array  # (2,) rad/s, initial velocity
    mass: jax.Array  # (2,) factor on each link's mass and inertia


def perturbations(count: int, seed: int = 0, q_std: float = 0.03, dq_std: float = 0.05,
                  mass_std: float = 0.05) -> Perturbation:
    """``count`` perturbations (leading axis), the first one nominal (no perturbation)."""
    kq, kd, km = jax.random.split(jax.random.PRNGKey(seed), 3)
    first = (jnp.arange(count) > 0)[:, None]
    return Perturbation(
        dq0=first * q_std * jax.random.normal(kq, (count, 2)),
        ddq0=first * dq_std * jax.random.normal(kd, (count, 2)),
        mass=1.0 + first * mass_std * jax.random.normal(km, (count, 2)),
    )


def _perturbed(params: jb.SimParams, p: Perturbation) -> jb.SimParams:
    links = tuple(
        dataclasses.replace(link, mass=link.mass * p.mass[i], inertia=link.inertia * p.mass[i])
        for i, link in enumerate(params.robot.links)
    )
    return dataclasses.replace(params, robot=dataclasses.replace(params.robot, links=links), model=params.robot)


def evaluate(task: Task, z, slope, pert: Perturbation | None = None, smooth: bool | None = None):
    """``(J, summary)`` at ``z`` (shape (dim,)) on the member at ``slope`` (rad), from rest.

    With ``pert`` (leading axis R) ``J`` is the mean over the perturbed rollouts and the
    summary has the leading axis R; without it, one nominal rollout. Pure: vmap and jacfwd it.
    """
    config = task.config(smooth)
    params = jb.cast(task.space.params(task.space.values(z), slope, task.u_max), z.dtype)
    q0 = jnp.zeros(2, z.dtype)
    if pert is None:
        summary = jb.rollout(config, params, q0)
        return score(task, summary, slope), summary

    pert = jb.cast(pert, z.dtype)

    def one(p):
        s = jb.rollout(config, _perturbed(params, p), q0 + p.dq0, p.ddq0)
        return score(task, s, slope), s

    values, summaries = jax.vmap(one)(pert)
    return jnp.mean(values), summaries
