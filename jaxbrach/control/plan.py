"""Plan tracking: a planned climb (feed-forward torques and states) flown with time-varying
state feedback."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from ..core.errors import InputError, check_finite, check_positive
from ..core.numerics import wrap_angle
from .controllers import register_controller
from .oscillator import Stride


def knot_torque(knots, frac):
    """The piecewise linear torque, shape ``(motors,)`` (N m), at ``frac`` (0...1) of a stride
    through ``knots`` (N m, shape ``(K, motors)``, evenly spaced from 0 to 1)."""
    grid = jnp.linspace(0.0, 1.0, knots.shape[0], dtype=knots.dtype)
    return jax.vmap(lambda col: jnp.interp(frac, grid, col), in_axes=1)(knots)


def _row_at(rows, frac):
    """``rows`` (R, ...) sampled evenly over 0...1, linearly interpolated at ``frac`` (clipped)."""
    position = jnp.clip(frac, 0.0, 1.0) * (rows.shape[0] - 1)
    i = jnp.clip(jnp.floor(position).astype(jnp.int32), 0, rows.shape[0] - 2)
    w = position - i
    return (1.0 - w) * rows[i] + w * rows[i + 1]


@register_controller
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PlanTracking:
    """A planned climb replayed with time-varying state feedback (TVLQR): every motor's torque
    ``tau = u_k(t) - K_k(t) (x - x_k(t))`` in stride ``k``, ``t`` the stride's clock (s since
    its grasp, 0 at the start), ``x = (q, q')`` (angle errors wrapped to (-pi, pi]).

    Stride ``k`` uses entry ``min(k, S - 1)`` of: ``duration`` (s, shape (S,)), the planned
    stride's length in time; ``torque`` (N m, (S, K, motors)), feed-forward knots, piecewise
    linear and evenly spaced over ``[0, duration_k]``; ``reference`` (rad, rad/s, (S, R, 2n)),
    the planned states at ``R`` even samples of the same span; ``gain`` (N m/rad, N m s/rad,
    (S, R, motors, 2n)), the feedback gains at those samples (linearly interpolated between
    them). Past ``duration_k`` (a grasp later than planned) the last sample holds. ``n`` is
    the robot's coordinates (2, or 3 with a tail), ``motors`` its motors (1 or 2).

    Why this law: the climbs steeper than any oscillator law reaches are found as torque
    histories (``python -m tuning bound``), and a torque history alone diverges, since a swing
    from the member is unstable. Tracking the planned states with gains from the Riccati
    recursion of the plan's own linearisation (``python -m tuning track``) is how such plans
    are flown on hardware (AcroMonk, RicMonk: trajectory optimisation plus TVLQR). It reads
    the state, not the model terms; the oscillator is not used.
    """

    kind: ClassVar[str] = "plan"
    array_fields: ClassVar[dict] = {"duration": 1, "torque": 3, "reference": 3, "gain": 4}
    uses_model: ClassVar[bool] = False
    drives_all_motors: ClassVar[bool] = True
    duration: jax.Array
    torque: jax.Array
    reference: jax.Array
    gain: jax.Array

    def motor_torques(self, q, dq, stride, clock):
        """Every motor's torque (N m, shape (motors,)) at ``clock`` s into stride ``stride``."""
        k = jnp.minimum(stride, jnp.shape(self.duration)[-1] - 1)
        frac = jnp.clip(clock / self.duration[k], 0.0, 1.0)
        planned = _row_at(self.reference[k], frac)
        n = q.shape[-1]
        error = jnp.concatenate([wrap_angle(q - planned[:n]), dq - planned[n:]])
        return knot_torque(self.torque[k], frac) - _row_at(self.gain[k], frac) @ error

    def stride_start(self, setting: Stride, q, dq) -> Stride:
        return setting

    def validate(self, name: str, body=None):
        shapes = [np.shape(getattr(self, f)) for f in self.array_fields]
        dims = [len(s) for s in shapes]
        if dims != [1, 3, 3, 4] or len({s[0] for s in shapes}) != 1:
            raise InputError(
                f"{name}: duration (S,), torque (S, K, motors), reference (S, R, 2n) and gain "
                f"(S, R, motors, 2n) must share S; got shapes {', '.join(map(str, shapes))}"
            )
        (_,), (_, knots, motors), (_, samples, width), gain = shapes
        if knots < 2 or samples < 2 or gain[1:] != (samples, motors, width):
            raise InputError(
                f"{name}: expected K >= 2 torque knots, R >= 2 reference samples and gain of shape "
                f"(S, {samples}, {motors}, {width}); got torque {shapes[1]}, gain {gain}"
            )
        if body is not None and (motors, width) != (body.motors, 2 * body.coordinates):
            raise InputError(
                f"{name}: the plan has {motors} motor(s) and states of {width}; this robot has "
                f"{body.motors} motor(s) and states of {2 * body.coordinates}"
            )
        for field in self.array_fields:
            check_finite(f"{name}.{field}", getattr(self, field))
        check_positive(f"{name}.duration", self.duration)
        return self
