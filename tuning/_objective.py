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

Robust tuning scores a candidate by the mean (or its lower tail, CVaR) of ``J + (K + 1) s``
over a fixed training batch of ``R`` perturbed rollouts (``s`` = 1 where a draw succeeds),
drawn with the Monte-Carlo protocol (:func:`jaxbrach.draw_batch`, axes as in ``jaxbrach
montecarlo --random``), the same batch at every iteration (common random numbers), so the
objective stays deterministic and its gradient runs through the whole batch. The controller
keeps the nominal model. The success bonus makes one more successful draw outweigh any partial
progress on another (a failed draw's ``J`` is below ``K``): with the plain mean, a schedule that
makes 4 of 5 strides on every draw outscored one that makes all 5 on a third of them (measured
at 0.5 rad, docs/tuning.md), and the goal is the success rate.

With stride feedback (``Task.feedback``) each candidate's reference start states are those of
its own nominal rollout (with the feedback off), so the nominal rollout is the open-loop one and
the gain only acts on deviations from it.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

import jaxbrach as jb

from ._space import CONTROLLERS, Space

MARGIN_SCALE = 0.05  # m
STRIDE_SCALE = 0.005  # m
STRIKES = tuple(jb.FAILURES.index(f) for f in ("gripper_strike", "elbow_strike", "tail_strike"))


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
        robust: Monte-Carlo axes of the training perturbations (``jaxbrach.parse_axes``
            output, e.g. ``(("mass", (0.05,)), ("q0", (0.016,)))``; ``()``: nominal tuning).
        samples: R, perturbed rollouts per evaluation when ``robust`` is set.
        cvar: fraction of the R rollouts, the worst ones, whose mean ``J`` is the objective
            (1: the plain mean; 0.25: CVaR of the worst quarter).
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
    robust: tuple = ()
    samples: int = 0
    cvar: float = 1.0
    smooth_limit: bool = False
    max_swings: int | None = 1

    def config(self, smooth: bool | None = None) -> jb.SimConfig:
        config = jb.SimConfig(
            dt=self.dt,
            duration=self.duration,
            target_strides=self.strides,
            smooth_limit=self.smooth_limit if smooth is None else smooth,
            max_swings=self.max_swings,
        ).validate()
        return jb.draw_config(config, self.robust)  # a robust delay axis needs its buffer

    @property
    def feedback(self) -> bool:
        """Whether the stride feedback is part of the tuned space."""
        return self.space.feedback

    def validate(self) -> Task:
        if self.mode not in ("climb", "stride"):
            raise jb.InputError(f"mode={self.mode!r} is not one of: climb, stride")
        if int(self.strides) != self.strides or self.strides < 1:
            raise jb.InputError(f"strides={self.strides} must be an integer >= 1")
        if int(self.samples) != self.samples or self.samples < 0 or (self.robust and self.samples < 1):
            raise jb.InputError(f"samples={self.samples} must be an integer >= 1 with robust axes (>= 0 without)")
        if not 0.0 < self.cvar <= 1.0:
            raise jb.InputError(f"cvar={self.cvar:g} must be in (0, 1] (1: the mean over the batch)")
        for name in ("u_max", "target", "duration", "dt"):
            value = getattr(self, name)
            if not (value > 0 and value < float("inf")):
                raise jb.InputError(f"{name}={value:g} must be a positive finite number")
        self.config()  # SimConfig's own rules: dt, duration, max_swings
        return self

    def scenario(self, slope: float) -> jb.Scenario:
        """The task on the member at ``slope`` (rad) as a scenario, for the perturbation draws:
        the space's robot (the paper's, or with a tail) from rest, the task's motor limit, horizon
        and strides (the tail law at its search centre: draws do not depend on it)."""
        base = jb.scenario(CONTROLLERS[self.space.controller][0])
        config = dataclasses.replace(
            base.config, dt=self.dt, duration=self.duration, target_strides=self.strides, max_swings=self.max_swings
        )
        sc = base.replace(
            world=jb.Member(slope=float(slope)),
            u_max=float(self.u_max),
            q0=(0.0,) * self.space.coordinates,
            config=config,
            robot=self.space.robot(),
        )
        if self.space.tail is not None:
            seed = self.space.law.seed
            sc = sc.replace(
                tail_controller=self.space.tail_controller(
                    {k: np.full((1,), v) if k in self.space.schedule else v for k, v in seed.items()}
                ),
                tail_u_max=float(self.u_max),
            )
        return sc


def progress(summary: jb.Summary, slope) -> jax.Array:
    """Distance (m) along the member from the first handhold to the last grasp (0 if none)."""
    k = summary.strides
    points = jnp.where(jnp.isfinite(summary.grasp_points), summary.grasp_points, 0.0)
    last = jnp.where(k > 0, points[jnp.maximum(k - 1, 0)], 0.0)
    return jnp.cos(slope) * last[0] + jnp.sin(slope) * last[1]


def score(task: Task, summary: jb.Summary, slope) -> jax.Array:
    """``J`` of one rollout (see the module docstring); finite for every summary."""
    if task.mode == "climb":
        return climb_score(summary, slope, task.strides)
    err = jnp.where(jnp.isfinite(summary.stride_lengths), summary.stride_lengths - task.target, 0.0)
    return _scored(summary, 1.0 / (1.0 + jnp.mean(err * err) / STRIDE_SCALE**2), task.strides)


def climb_score(summary: jb.Summary, slope, strides: int) -> jax.Array:
    """``J`` of one climbing rollout of ``strides`` strides on a member at ``slope`` (rad)."""
    time = jnp.where(summary.success, summary.end_time, 1.0)
    return _scored(summary, progress(summary, slope) / time, strides)


def _scored(summary: jb.Summary, bonus, strides: int) -> jax.Array:
    """``J``: ``strides + 1 + bonus`` on success, else the strides made plus the margin term."""
    n = summary.strides.astype(summary.end_time.dtype)
    success = summary.success
    margin = jnp.where(jnp.isfinite(summary.best_margin), summary.best_margin, -10.0)
    margin = jnp.minimum(margin, 0.0)
    weight = jnp.where(jnp.isin(summary.failure, jnp.array(STRIKES)), 0.25, 0.5)
    failed = n + weight * jnp.exp(margin / MARGIN_SCALE)
    value = jnp.where(success, strides + 1.0 + bonus, failed)
    return jnp.where(jnp.isfinite(value), value, n)


def perturbations(task: Task, slopes, seed: int, samples: int | None = None) -> jb.Draw:
    """The training batch: ``samples`` (default ``task.samples``) Monte-Carlo draws of
    ``task.robust`` per slope, leading axes ``(len(slopes), R)``; draw ``i`` at a slope is rollout
    ``i`` of ``jaxbrach montecarlo --random ... --seed seed`` on that task."""
    count = task.samples if samples is None else samples
    per_slope = [jb.draw_batch(task.scenario(float(s)), task.robust, count, seed) for s in np.asarray(slopes)]
    return jax.tree.map(lambda *x: jnp.stack(x), *per_slope)


def _tail_mean(values, fraction: float):
    """Mean of the ``ceil(fraction R)`` smallest of ``values`` (R,) (the plain mean at 1)."""
    if fraction >= 1.0:
        return jnp.mean(values)
    worst = max(1, math.ceil(fraction * values.shape[0]))
    return jnp.mean(jnp.sort(values)[:worst])


def candidate_params(task: Task, z, slope, smooth: bool | None = None):
    """``(params, nominal)``: the rollout parameters at ``z`` (shape (dim,)) on ``slope``, and
    with stride feedback the summary of the candidate's own nominal (open-loop) rollout, whose
    stride start states are the feedback's references (``None`` without feedback)."""
    values = task.space.values(z)
    params = jb.cast(task.space.params(values, slope, task.u_max), z.dtype)
    if not task.feedback:
        return params, None
    nominal = jb.rollout(
        dataclasses.replace(task.config(smooth), record_starts=True), params, jnp.zeros(task.space.coordinates, z.dtype)
    )
    reference = jb.feedback_reference(nominal, task.space.stages)
    return dataclasses.replace(params, feedback=jb.StrideFeedback(values["gain"], reference)), nominal


def evaluate(task: Task, z, slope, pert: jb.Draw | None = None, smooth: bool | None = None):
    """``(J, summary)`` at ``z`` (shape (dim,)) on the member at ``slope`` (rad), from rest.

    With ``pert`` (Monte-Carlo draws, leading axis R) ``J`` is the mean (or CVaR, ``task.cvar``)
    of ``J + (K + 1) success`` over the perturbed rollouts (the module docstring says why) and the
    summary has the leading axis R; without it, one nominal rollout. Pure: vmap and jacfwd it.
    """
    config = task.config(smooth)
    params, nominal = candidate_params(task, z, slope, smooth)
    if pert is None:  # the nominal rollout (with feedback: the one its references came from)
        summary = jb.rollout(config, params, jnp.zeros(task.space.coordinates, z.dtype)) if nominal is None else nominal
        return score(task, summary, slope), summary

    def one(d):
        s = jb.rollout(config, jb.apply_draw(params, d), d.q0)
        return score(task, s, d.world.slope), s

    values, summaries = jax.vmap(one)(jb.cast(pert, z.dtype))
    return robust_value(values, summaries.success, task.strides, task.cvar), summaries


def robust_value(values, success, strides: int, cvar: float = 1.0) -> jax.Array:
    """The robust ``J`` of a batch: the mean (or CVaR of the worst ``cvar``) of ``J + (K + 1)
    success`` over the per-draw ``values`` (R,) and ``success`` (R,) of ``strides`` = K strides."""
    return _tail_mean(values + (strides + 1.0) * success, cvar)
