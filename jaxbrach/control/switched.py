"""Trajectory tracking handed over to LQR at the goal: ``double_pendulum``'s ``CombinedController``
of a tracking controller and an ``LQRController`` (RealAIGym's acrobot entries)."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from ..core.errors import InputError, check_finite, check_positive
from ..core.numerics import wrap_angle
from .controllers import register_controller


@register_controller
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SwitchedTracking:
    """Elbow torque ``u(t) - K(t) (x - x_ref(t))`` until the measured state first enters the box
    ``|wrap(x) - goal| < switch_box`` (then LQR for good): ``-lqr_gain (x - goal)``, or 0 where
    the LQR cost-to-go ``(x - goal)' lqr_cost (x - goal)`` exceeds ``cost_cut``; every torque
    clipped to ``u_limit`` (N m), as their controllers clip their own output.

    ``reference`` (R, 4) rad, rad/s, ``torque`` (R,) N m and ``gain`` (R, 4) are sampled evenly
    over ``[0, duration]`` s of the clock (linearly interpolated, the last sample held beyond);
    angle errors are wrapped to (-pi, pi]. The mode is latched in the rollout's state
    (:meth:`switch`): the switch happens once, as in ``CombinedController`` whose second
    condition is never undone.
    """

    kind: ClassVar[str] = "switched-tracking"
    array_fields: ClassVar[dict] = {"reference": 2, "torque": 1, "gain": 2, "goal": 1, "switch_box": 1}
    uses_model: ClassVar[bool] = False
    drives_all_motors: ClassVar[bool] = True
    duration: jax.Array | float
    reference: jax.Array
    torque: jax.Array
    gain: jax.Array
    goal: jax.Array
    switch_box: jax.Array
    lqr_gain: jax.Array
    lqr_cost: jax.Array
    cost_cut: jax.Array | float
    u_limit: jax.Array | float

    def switch(self, mode, q, dq):
        """The latched mode after measuring ``(q, dq)``: 1 (LQR) once the box is entered."""
        error = jnp.concatenate([wrap_angle(q - self.goal[:2]), dq - self.goal[2:]])
        return jnp.where(jnp.all(jnp.abs(error) < self.switch_box), 1, mode).astype(mode.dtype)

    def motor_torques(self, q, dq, stride, clock, mode=0):
        rows = self.reference.shape[0]
        position = jnp.clip(clock / self.duration, 0.0, 1.0) * (rows - 1)
        i = jnp.clip(jnp.floor(position).astype(jnp.int32), 0, rows - 2)
        w = position - i

        def at(a):
            return (1.0 - w) * a[i] + w * a[i + 1]

        ref = at(self.reference)
        track = at(self.torque) - at(self.gain) @ jnp.concatenate([wrap_angle(q - ref[:2]), dq - ref[2:]])
        error = jnp.concatenate([wrap_angle(q - self.goal[:2]), dq - self.goal[2:]])
        lqr = jnp.where(error @ self.lqr_cost @ error > self.cost_cut, 0.0, -self.lqr_gain @ error)
        return jnp.clip(jnp.where(mode == 1, lqr, track), -self.u_limit, self.u_limit)[None]

    def stride_start(self, setting, q, dq):
        return setting

    def validate(self, name: str, body=None):
        rows = np.shape(self.reference)[0] if np.ndim(self.reference) == 2 else 0
        shapes = {f: np.shape(getattr(self, f)) for f in ("reference", "torque", "gain", "goal", "switch_box")}
        shapes.update(lqr_gain=np.shape(self.lqr_gain), lqr_cost=np.shape(self.lqr_cost))
        want = dict(
            reference=(rows, 4),
            torque=(rows,),
            gain=(rows, 4),
            goal=(4,),
            switch_box=(4,),
            lqr_gain=(4,),
            lqr_cost=(4, 4),
        )
        if rows < 2 or shapes != want:
            raise InputError(f"{name}: expected shapes {want} with R >= 2 samples, got {shapes}")
        if body is not None and (body.motors, body.coordinates) != (1, 2):
            raise InputError(f"{name}: tracks one motor over two coordinates; this robot has {body.motors} motor(s)")
        for field in ("reference", "torque", "gain", "goal", "lqr_gain", "lqr_cost"):
            check_finite(f"{name}.{field}", getattr(self, field))
        for field in ("duration", "switch_box", "cost_cut", "u_limit"):
            check_positive(f"{name}.{field}", getattr(self, field))
        return self
