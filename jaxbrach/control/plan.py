"""Plan tracking: a planned climb (feed-forward torques and states) flown with time-varying
state feedback."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from ..core.errors import InputError, check_finite, check_interval, check_positive
from ..core.numerics import wrap_angle
from .controllers import register_controller
from .oscillator import Stride

# rad, rad/s: the angle and rate errors of equal cost. The TVLQR gains of ``python -m tuning
# track`` weigh errors by them (its defaults), and a retimed law measures its distance from the
# plan in them.
ANGLE, RATE = 0.02, 0.2
MAX_SHIFT = 0.1  # a retimed law reads the plan at most this share of a stride off its clock


def check_retime(name: str, value) -> None:
    """Refuse a ``retime`` that is not a finite number in [0, 1] (:class:`InputError` naming ``name``)."""
    check_interval(name, value, 0.0, 1.0, text="a finite number in [0, 1]", closed_low=True, closed_high=True)


def knot_torque(knots, frac):
    """The piecewise linear torque, shape ``(motors,)`` (N m), at ``frac`` (0...1) of a stride
    through ``knots`` (N m, shape ``(K, motors)``, evenly spaced from 0 to 1)."""
    grid = jnp.linspace(0.0, 1.0, knots.shape[0], dtype=knots.dtype)
    return jax.vmap(lambda col: jnp.interp(frac, grid, col), in_axes=1)(knots)


def _row_at(rows, frac):
    """``rows`` (R, ...) sampled evenly over 0...1, linearly interpolated at ``frac`` (clipped), and
    the interpolant's derivative in ``frac`` there (the slope of the segment holding it)."""
    position = jnp.clip(frac, 0.0, 1.0) * (rows.shape[0] - 1)
    i = jnp.clip(jnp.floor(position).astype(jnp.int32), 0, rows.shape[0] - 2)
    w = position - i
    return (1.0 - w) * rows[i] + w * rows[i + 1], (rows[i + 1] - rows[i]) * (rows.shape[0] - 1)


def error_weights(n: int, angle: float = ANGLE, rate: float = RATE, dtype=None):
    """``(angle^-2, ... , rate^-2, ...)`` (shape ``(2n,)``): the weights of a state error's ``n``
    angles (rad) and ``n`` rates (rad/s) when ``angle`` and ``rate`` cost the same (Bryson's rule)."""
    return jnp.concatenate([jnp.full(n, angle**-2.0, dtype), jnp.full(n, rate**-2.0, dtype)])


def _error(q, dq, planned):
    """The state error ``x - planned`` (2n,), angles wrapped to (-pi, pi]."""
    n = q.shape[-1]
    return jnp.concatenate([wrap_angle(q - planned[:n]), dq - planned[n:]])


def _retimed(reference, frac0, q, dq, retime):
    """The share of the stride (``frac0`` moved by one Gauss-Newton step, ``retime`` of it, at most
    :data:`MAX_SHIFT`) at which the planned states ``reference`` (R, 2n) come nearest the state
    ``(q, dq)`` in the metric :func:`error_weights`."""
    planned, along = _row_at(reference, frac0)
    weighted = error_weights(q.shape[-1], dtype=q.dtype) * along
    speed = weighted @ along
    # a sample at rest gives no direction along the plan: no shift (and no 1/0 in the gradient)
    moving = speed > jnp.finfo(q.dtype).eps
    step = jnp.where(moving, (weighted @ _error(q, dq, planned)) / jnp.where(moving, speed, 1.0), 0.0)
    return jnp.clip(frac0 + jnp.clip(retime * step, -MAX_SHIFT, MAX_SHIFT), 0.0, 1.0)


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

    ``retime`` (0...1, default 0) re-times the law by the state: the plan is read at ``frac =
    t / duration_k + delta`` (clipped to 0...1), ``delta = retime <e, v> / <v, v>`` (clipped to
    ``+-MAX_SHIFT``), one Gauss-Newton step of the nearest planned state to ``x``: ``e`` the
    state error at ``t / duration_k``, ``v`` the planned states' rate in ``frac`` there, ``<,>``
    weighing angles by ``ANGLE^-2`` and rates by ``RATE^-2``. A robot early or late against the
    plan is then compared with the plan's state it is at, not the one its clock names; reference,
    gains and feed-forward are all read at ``frac``. With 0 the clock alone (the law as
    ``python -m tuning track`` writes it by default); the law keeps no state.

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
    retime: jax.Array | float = 0.0

    def motor_torques(self, q, dq, stride, clock):
        """Every motor's torque (N m, shape (motors,)) at ``clock`` s into stride ``stride``."""
        k = jnp.minimum(stride, jnp.shape(self.duration)[-1] - 1)
        frac = _retimed(self.reference[k], jnp.clip(clock / self.duration[k], 0.0, 1.0), q, dq, self.retime)
        error = _error(q, dq, _row_at(self.reference[k], frac)[0])
        return knot_torque(self.torque[k], frac) - _row_at(self.gain[k], frac)[0] @ error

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
        check_retime(f"{name}.retime", self.retime)
        return self
