"""The virtual oscillator ``alpha'' = -omega^2 alpha`` (seed eq. 2) and its per-stride schedule."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..core.errors import InputError, check_finite, check_positive, is_concrete
from ..core.numerics import sincos


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Oscillator:
    """Initial conditions of ``alpha`` per stride, reset (clock restarted) at every grasp.

    Each field has shape ``(S,)``: stride ``k`` (0 = the swing from the start state) uses entry
    ``min(k, S - 1)``, so ``S = 1`` repeats one setting, ``S = 2`` separates swing-up and
    climbing, longer arrays schedule stride by stride.

    Attributes:
        alpha0: rad, ``alpha(0)``.
        nu0: rad/s, ``alpha'(0)``.
        omega: rad/s, natural frequency (> 0).
    """

    alpha0: jax.Array
    nu0: jax.Array
    omega: jax.Array

    def at(self, stride, clock):
        """``(alpha, alpha', alpha'')`` (rad, rad/s, rad/s^2) ``clock`` s into stride ``stride``."""
        return evaluate(stride_setting(self, stride), clock)


def oscillator(alpha0, nu0, omega=3.0) -> Oscillator:
    """Build a schedule from scalars or per-stride sequences (broadcast to a common length)."""
    a, n, w = (jnp.atleast_1d(jnp.asarray(x, dtype=float)) for x in (alpha0, nu0, omega))
    length = max(a.shape[-1], n.shape[-1], w.shape[-1])
    return Oscillator(*(jnp.broadcast_to(x, x.shape[:-1] + (length,)) for x in (a, n, w)))


def validate_oscillator(osc: Oscillator, name: str = "oscillator") -> Oscillator:
    if not all(is_concrete(x) for x in jax.tree_util.tree_leaves(osc)):
        return osc
    shapes = {np.shape(x)[-1:] for x in (osc.alpha0, osc.nu0, osc.omega)}
    if len(shapes) != 1 or shapes == {()}:
        raise InputError(f"{name}: alpha0, nu0 and omega must be arrays of one length S >= 1")
    check_finite(f"{name}.alpha0", osc.alpha0)
    check_finite(f"{name}.nu0", osc.nu0)
    check_positive(f"{name}.omega", osc.omega)
    return osc


class Stride(NamedTuple):
    """The oscillator setting of the current stride (scalars)."""

    alpha0: jax.Array
    nu0: jax.Array
    omega: jax.Array


def stride_setting(osc: Oscillator, k) -> Stride:
    """Setting for stride ``k`` (traced int), clamped to the schedule's last entry."""
    idx = jnp.minimum(k, osc.alpha0.shape[-1] - 1)
    return Stride(osc.alpha0[idx], osc.nu0[idx], osc.omega[idx])


def evaluate(s: Stride, clock):
    """``(alpha, alpha', alpha'')`` at ``clock`` seconds after the last reset, closed form."""
    wt = s.omega * clock
    (sin_wt,), (cos_wt,) = sincos(wt)
    alpha = s.alpha0 * cos_wt + (s.nu0 / s.omega) * sin_wt
    dalpha = s.nu0 * cos_wt - s.alpha0 * s.omega * sin_wt
    return alpha, dalpha, -(s.omega**2) * alpha
