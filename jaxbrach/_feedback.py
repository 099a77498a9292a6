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
import numpy as np

from ._errors import InputError, check_finite, is_concrete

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


def validate_feedback(fb: StrideFeedback | None, stages: int, name: str = "feedback") -> StrideFeedback | None:
    """Shapes ``(S, 3, 4)`` and ``(S, 4)`` with ``S = stages`` (the oscillator schedule's length), finite."""
    if fb is None or not all(is_concrete(x) for x in jax.tree_util.tree_leaves(fb)):
        return fb
    gain, ref = np.shape(fb.gain), np.shape(fb.reference)
    if gain != (stages, 3, 4):
        raise InputError(f"{name}.gain has shape {gain}; it must be ({stages}, 3, 4) for a schedule of {stages}")
    if ref != (stages, 4):
        raise InputError(f"{name}.reference has shape {ref}; it must be ({stages}, 4) for a schedule of {stages}")
    check_finite(f"{name}.gain", fb.gain)
    check_finite(f"{name}.reference", fb.reference)
    return fb
