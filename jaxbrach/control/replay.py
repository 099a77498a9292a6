"""Torque replay: a logged torque sequence drives the robot, held between its time stamps."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from ..core.errors import InputError, check_finite
from .controllers import register_controller
from .oscillator import Stride


def held(times, values, t):
    """``values[i]`` for the last ``times[i] <= t`` (zero-order hold; before ``times[0]``: ``values[0]``)."""
    i = jnp.clip(jnp.searchsorted(times, t, side="right") - 1, 0, times.shape[0] - 1)
    return values[i]


@register_controller
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class TorqueReplay:
    """Every motor's torque from a log: ``torque[i]`` (N m, shape (T, motors)) from ``time[i]``
    (s, shape (T,), non-decreasing, on the stride's clock: s since the stride's start) until the
    next time stamp; past the last one the last torque holds. Open loop: it reads neither the
    state nor the model, and restarts with every stride's clock (a replay is one stride's)."""

    kind: ClassVar[str] = "replay"
    array_fields: ClassVar[dict] = {"time": 1, "torque": 2}
    uses_model: ClassVar[bool] = False
    drives_all_motors: ClassVar[bool] = True
    time: jax.Array
    torque: jax.Array

    def motor_torques(self, q, dq, stride, clock):
        return held(self.time, self.torque, clock)

    def stride_start(self, setting: Stride, q, dq) -> Stride:
        return setting

    def validate(self, name: str, body=None):
        time, torque = np.asarray(self.time, float), np.asarray(self.torque, float)
        if time.ndim != 1 or torque.ndim != 2 or torque.shape[0] != time.shape[0] or time.shape[0] < 1:
            raise InputError(f"{name}: time (T,) and torque (T, motors) with T >= 1; got {time.shape}, {torque.shape}")
        if body is not None and torque.shape[1] != body.motors:
            raise InputError(f"{name}: torque has {torque.shape[1]} motor(s); this robot has {body.motors}")
        check_finite(f"{name}.time", time)
        check_finite(f"{name}.torque", torque)
        if np.any(np.diff(time) < 0):
            raise InputError(f"{name}.time must be non-decreasing (s)")
        return self
