"""Disturbances for robustness studies: sensing noise and delay, torque noise, one impulse,
a first-order actuator and Gaussian torque pulses on the elbow.

With a :class:`Disturbance` in :class:`~jaxbrach.SimParams` the controller becomes a sampled-data
controller, in the order of ``double_pendulum``'s ``Simulator.controller_step``: once per step it
reads a measurement (the true state ``delay_steps`` steps ago plus Gaussian noise), computes the
limited torque, passes it through the actuator (``response``), adds the torque noise, limits it
again and holds the result across the RK4 stages (zero-order hold at ``1/dt``); torque pulses
act on the plant beside it. Without
one, the controller is continuous-time and shares the plant's model evaluation at every stage.
Noise is drawn from ``jax.random.fold_in(key, step)``, so a rollout is reproducible whatever the
batch, chunk or device layout.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from ..core.errors import InputError, check_finite, check_interval, check_nonnegative, check_positive, is_concrete


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Pulses:
    """Gaussian torque pulses on the elbow, external to the motor (all leaves shape (P,)).

    Pulse ``j`` is ``amplitude[j] exp(-((t - center[j]) / width[j])**2 / 2)`` at every time, not
    truncated: the pulse of ``double_pendulum``'s ``get_gaussian_perturbation_array``.

    Attributes:
        center: s, when each pulse peaks.
        width: s, > 0, the Gaussian's standard deviation.
        amplitude: N m, signed peak torque.
    """

    center: jax.Array
    width: jax.Array
    amplitude: jax.Array


def pulse_torque(p: Pulses, t):
    """N m, the pulses' elbow torque at time ``t`` (s), evaluated once per step and held."""
    x = (t - p.center) / p.width
    return jnp.sum(p.amplitude * jnp.exp(-0.5 * x * x))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Disturbance:
    """Per-rollout disturbance parameters (all leaves may be batched).

    Attributes:
        key: PRNG key (``jax.random.key`` or legacy uint32[2]) for this rollout's noise.
        q_std: rad, standard deviation of the measurement noise on ``q`` (each joint).
        dq_std: rad/s, the same on ``dq``.
        tau_std: N m, standard deviation of additive torque noise (before the motor limit).
        delay_steps: int, sensing delay in steps (``<= SimConfig.max_delay_steps``).
        impulse_time: s, when a joint-velocity impulse hits (``inf``: never).
        impulse_dq: rad/s, shape (2,), the velocity jump added to ``dq`` then.
        response: first-order actuator gain k in (0, 2], per step: the applied torque becomes
            ``tau_previous + k (tau_commanded - tau_previous)``, then the torque noise, then the
            motor limit (``tau_previous`` the last step's applied torque, 0 at the start; the
            command is the controller's limited torque); ``None`` (or 1, the same torque bit
            for bit): the ideal actuator.
        pulses: :class:`Pulses` added to the elbow torque in the plant (the controller does
            not see them, the motor limit does not apply); ``None``: none.
    """

    key: jax.Array
    q_std: jax.Array | float = 0.0
    dq_std: jax.Array | float = 0.0
    tau_std: jax.Array | float = 0.0
    delay_steps: jax.Array | int = 0
    impulse_time: jax.Array | float = float("inf")
    impulse_dq: jax.Array = dataclasses.field(default_factory=lambda: jnp.zeros(2))
    response: jax.Array | float | None = None
    pulses: Pulses | None = None


def actuate(d: Disturbance, previous, commanded):
    """N m, the actuator's torque this step from its ``previous`` one and the ``commanded`` one."""
    if d.response is None:
        return commanded
    return previous + d.response * (commanded - previous)


def measure(d: Disturbance, step, q, dq, motors: int = 1):
    """Noisy measurement of ``(q, dq)`` (``n`` coordinates each) and the torque-noise sample for
    grid step ``step``: a scalar with one motor, shape ``(motors,)`` with several (one draw of
    ``2 n + motors`` normals, so the two-link robot's noise is what it always was)."""
    n = q.shape[-1]
    key = jax.random.fold_in(d.key, step)
    noise = jax.random.normal(key, (2 * n + motors,), q.dtype)
    tau = noise[2 * n] if motors == 1 else noise[2 * n :]
    return q + d.q_std * noise[:n], dq + d.dq_std * noise[n : 2 * n], d.tau_std * tau


def impulse(d: Disturbance, step, dt, dq):
    """``dq`` after the impulse, applied at the end of the step that contains ``impulse_time``
    (to the two links' joints; a tail's joint gets none)."""
    t0 = step.astype(dq.dtype) * dt
    hit = (t0 < d.impulse_time) & (d.impulse_time <= t0 + dt)
    jump = jnp.pad(d.impulse_dq, (0, dq.shape[-1] - d.impulse_dq.shape[-1]))
    return jnp.where(hit, dq + jump, dq)


def validate_disturbance(d: Disturbance | None, max_delay_steps: int, name: str = "disturbance"):
    if d is None:
        return d
    leaves = [d.q_std, d.dq_std, d.tau_std, d.delay_steps, d.impulse_time, d.impulse_dq]
    if not all(is_concrete(x) for x in leaves):
        return d
    for field in ("q_std", "dq_std", "tau_std", "delay_steps"):
        check_nonnegative(f"{name}.{field}", getattr(d, field))
    if jnp.any(jnp.asarray(d.delay_steps) > max_delay_steps):
        raise InputError(
            f"{name}.delay_steps={int(jnp.max(jnp.asarray(d.delay_steps)))} exceeds "
            f"SimConfig.max_delay_steps={max_delay_steps}; raise max_delay_steps"
        )
    check_finite(f"{name}.impulse_dq", d.impulse_dq)
    if d.response is not None and is_concrete(d.response):
        check_interval(
            f"{name}.response",
            d.response,
            0.0,
            2.0,
            closed_high=True,
            text="in (0, 2] (1: the ideal actuator; beyond 2 the actuator is unstable)",
        )
    if d.pulses is not None and all(is_concrete(x) for x in jax.tree.leaves(d.pulses)):
        for field in ("center", "amplitude"):
            check_finite(f"{name}.pulses.{field}", getattr(d.pulses, field))
        check_positive(f"{name}.pulses.width", d.pulses.width)
    if jnp.any(jnp.isnan(jnp.asarray(d.impulse_time))):
        raise InputError(f"{name}.impulse_time must be a time in s or inf, not NaN")
    return d
