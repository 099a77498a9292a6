"""Stride-to-stride feedback: the next stride's oscillator setting corrected by the state it starts from.

The seed sets stride length through the oscillator's initial velocity; closing that into a loop,
stride ``k`` (``k = 0``: the swing from the start state; ``k >= 1``: the swing after grasp ``k``,
from the post-impact, role-swapped state) starts its oscillator from

    (alpha0, nu0, omega)_k = schedule_k + gain_j @ (x - reference_j),    j = min(k, S - 1)

where ``x = (theta1, theta2, theta1', theta2')`` is the state the stride starts from (rad,
rad/s; the angle differences wrapped to (-pi, pi]) and ``reference_j`` the nominal one (the
state a nominal rollout of the same schedule starts stride ``j`` from). With ``gain = 0`` the
rollout is exactly the open-loop schedule's. ``omega`` is kept >= :data:`OMEGA_FLOOR`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..core.errors import InputError, check_finite, is_concrete
from ..core.numerics import wrap_angle
from .oscillator import Oscillator, Stride, stride_setting

OMEGA_FLOOR = 0.5  # rad/s, smallest corrected oscillator frequency


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class StrideFeedback:
    """Gain and nominal start states of the stride-to-stride feedback (see the module docstring).

    Attributes:
        gain: shape ``(S, 3, 4)``; rows ``(alpha0, nu0, omega)`` (rad, rad/s, rad/s) per unit of
            ``(theta1, theta2, theta1', theta2')`` deviation (rad, rad, rad/s, rad/s).
        reference: shape ``(S, 4)``, the nominal start state of each schedule entry's stride.
    """

    gain: jax.Array
    reference: jax.Array


def _check_shape(name: str, value, shape: tuple[int, ...], stages: int) -> None:
    """``value``'s trailing axes are ``shape`` (leading axes: a batch) and it is finite."""
    got = np.shape(value)
    if len(got) < len(shape) or got[-len(shape) :] != shape:
        want = ", ".join(map(str, shape))
        raise InputError(f"{name} has shape {got}; it must be ({want}) for a schedule of {stages}")
    check_finite(name, value)


def validate_feedback(fb: StrideFeedback | None, stages: int, name: str = "feedback") -> StrideFeedback | None:
    """Shapes ``(S, 3, 4)`` and ``(S, 4)`` with ``S = stages`` (the oscillator schedule's length),
    after any batch axes, finite."""
    if fb is None or not all(is_concrete(x) for x in jax.tree_util.tree_leaves(fb)):
        return fb
    _check_shape(f"{name}.gain", fb.gain, (stages, 3, 4), stages)
    _check_shape(f"{name}.reference", fb.reference, (stages, 4), stages)
    return fb


def validate_gain(gain, stages: int, name: str = "gain") -> None:
    """A gain of shape ``(S, 3, 4)``, finite (see :class:`StrideFeedback`)."""
    if is_concrete(gain):
        _check_shape(name, gain, (stages, 3, 4), stages)


def stride_start_setting(osc: Oscillator, fb: StrideFeedback | None, k, q, dq) -> Stride:
    """The oscillator setting of stride ``k`` (traced int) started from ``q`` (rad, (2,)) and
    ``dq`` (rad/s, (2,)): the schedule's entry ``min(k, S - 1)``, corrected by the feedback.

    The correction is ``gain_j @ (x - reference_j)``, ``j = min(k, S - 1)``, with the angle
    differences wrapped to (-pi, pi]; the corrected ``omega`` is kept >= :data:`OMEGA_FLOOR`
    (a schedule entry already below it is not lowered further, so a zero gain changes nothing).
    ``fb = None``: the schedule's entry itself. The controller's ``stride_start`` applies after.
    """
    setting = stride_setting(osc, k)
    if fb is None:
        return setting
    j = jnp.minimum(k, fb.gain.shape[-3] - 1)
    gain, ref = jnp.asarray(fb.gain)[j], jnp.asarray(fb.reference)[j]  # numpy leaves too (a scenario built by hand)
    deviation = (*wrap_angle(q - ref[:2]), *(dq - ref[2:]))
    # written out: under vmap a matrix product is a separate kernel call on XLA's CPU backend
    d_alpha0, d_nu0, d_omega = (
        sum((row[i] * deviation[i] for i in range(1, 4)), row[0] * deviation[0]) for row in gain
    )
    omega = jnp.maximum(setting.omega + d_omega, jnp.minimum(setting.omega, OMEGA_FLOOR))
    return Stride(setting.alpha0 + d_alpha0, setting.nu0 + d_nu0, omega)


def feedback_reference(summary, stages: int):
    """Reference start states ``(..., S, 4)`` from a rollout's ``Summary.stride_starts``.

    Row ``j`` is the state ``(theta1, theta2, theta1', theta2')`` (rad, rad/s) stride ``j``
    started from in that rollout (row 0: its start state; row ``j >= 1``: the post-impact,
    role-swapped state after grasp ``j``); rows beyond the strides it made repeat the last
    start state it reached. Leading (batch) axes of the summary carry over. The summary must
    come from a rollout with ``SimConfig(record_starts=True)``.
    """
    if int(stages) != stages or stages < 1:
        raise InputError(f"stages={stages} must be an integer >= 1")
    if summary.stride_starts is None:
        raise InputError("summary.stride_starts is None; run the rollout with SimConfig(record_starts=True)")
    starts = jnp.asarray(summary.stride_starts)
    made = jnp.asarray(summary.strides)[..., None]
    rows = jnp.minimum(jnp.arange(int(stages)), made)
    return jnp.take_along_axis(starts, rows[..., None], axis=-2)
