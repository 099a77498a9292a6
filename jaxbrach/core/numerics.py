"""Numerical helpers for XLA's CPU backend: values stored once, ``sin``/``cos`` sharing a range
reduction, and angle wrapping without a per-element ``fmod`` call.

They carry no physics; the dynamics, controllers and worlds evaluate their terms with them.
"""

from __future__ import annotations

from decimal import Decimal

import jax
import jax.numpy as jnp
import numpy as np


def _stored_bits(x, axis=0):
    # the bits as integers plus a zero row, summed: exactly x; as an integer reduction it is
    # neither fused into consumers nor handed to the YNNPACK reduction kernels (dtype kept, so
    # x64 does not widen the bits)
    bits = jax.lax.bitcast_convert_type(x, jnp.dtype(f"int{8 * x.dtype.itemsize}"))
    bits = jnp.sum(jnp.stack([bits, jnp.zeros_like(bits)], axis=axis), axis=axis, dtype=bits.dtype)
    return jax.lax.bitcast_convert_type(bits, x.dtype)


@jax.custom_batching.custom_vmap
def _stored_batchable(x):
    return _stored_bits(x)


@_stored_batchable.def_vmap
def _stored_rule(axis_size, in_batched, x):
    # under vmap: batch axis last and the zero row first, so the reduction runs over the major
    # axis of contiguous rows and XLA vectorises it (with what it computes) along the batch
    if not in_batched[0]:
        return _stored_bits(x), False
    return jnp.moveaxis(_stored_bits(jnp.moveaxis(x, 0, -1), axis=0), -1, 0), True


@jax.custom_jvp
def _stored(x):
    return _stored_batchable(x)


# identity: tangents pass through (and custom_vmap, which has no reverse mode, is only ever
# evaluated on primals, so jvp, grad and their vmaps all work)
_stored.defjvp(lambda primals, tangents: (_stored(primals[0]), tangents[0]))


def materialise(*xs):
    """The values ``xs`` (same shape), computed once and stored, as a tuple.

    XLA's CPU backend fuses cheap elementwise producers into every consumer, so under ``vmap``
    a value read by several fused computations is recomputed in each (for ``sin``/``cos`` a
    scalar libm call per element every time). A reduction is not fused into its consumers, so
    the values go through one that returns them bit for bit."""
    return tuple(_stored(jnp.stack(xs)))


def _sincos_float32(x):
    """``sin x, cos x`` in float32 sharing one range reduction, as plain arithmetic that XLA
    vectorises (its ``sin``/``cos`` are scalar libm calls on CPU): Cody-Waite reduction by pi/2
    in three parts and Cephes' ``sinf``/``cosf`` kernels on [-pi/4, pi/4]. Absolute error below
    1e-7 (libm's float32: 6e-8) for |x| <= 1e4 rad and below 1e-6 up to 1e5 rad (the
    reduction's last part loses bits there); beyond, the result is ``nan`` (a rollout then ends
    as ``non_finite``) rather than wrong."""
    f = np.float32
    j = jnp.floor(x * f(2 / np.pi) + f(0.5))
    r = x - j * f(1.5703125) - j * f(4.837512969970703125e-4) - j * f(7.54978995489188216e-8)
    r = jnp.where(jnp.abs(x) <= f(1e5), r, f(np.nan))
    z = r * r
    s = r + r * z * (f(-1.6666654611e-1) + z * (f(8.3321608736e-3) + z * f(-1.9515295891e-4)))
    c = 1 - 0.5 * z + z * z * (f(4.166664568298827e-2) + z * (f(-1.388731625493765e-3) + z * f(2.443315711809948e-5)))
    quadrant = j.astype(jnp.int32)
    swap = (quadrant & 1) != 0
    sin, cos = jnp.where(swap, c, s), jnp.where(swap, s, c)
    return jnp.where((quadrant & 2) != 0, -sin, sin), jnp.where(((quadrant + 1) & 2) != 0, -cos, cos)


@jax.custom_jvp
def _sincos(x):
    if x.dtype == jnp.float32:
        return jnp.stack(materialise(*_sincos_float32(x)))
    return jnp.stack(materialise(jnp.sin(x), jnp.cos(x)))


@_sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    t = _sincos(x)
    return t, jnp.stack([t[1] * dx, -t[0] * dx])


def sincos(*angles):
    """``(sin a, ...), (cos a, ...)`` of the angles, computed once per state (see
    :func:`materialise`); the derivative rule reuses the same stored values."""
    t = _sincos(jnp.stack(angles))
    return tuple(t[0]), tuple(t[1])


# 2 pi as a sum of two floats per dtype (Cody-Waite), so that subtracting whole turns is exact
_TWO_PI = Decimal("6.283185307179586476925286766559005768394")


def _two_part_turn(dtype):
    hi = np.asarray(float(_TWO_PI), dtype)
    return hi, np.asarray(float(_TWO_PI - Decimal(float(hi))), dtype)


_TURN = {np.dtype(t): _two_part_turn(t) for t in (np.float32, np.float64)}


def wrap_angle(a):
    """Wrap to (-pi, pi].

    Whole turns are subtracted with ``floor`` and a two-part 2 pi rather than ``jnp.mod``:
    XLA's CPU backend evaluates ``mod`` as a scalar ``fmod`` call per element."""
    a = jnp.asarray(a)
    hi, lo = _TURN.get(a.dtype, _TURN[np.dtype(np.float64)])
    turns = jnp.floor((jnp.pi - a) * (1.0 / hi))
    # rounding can leave the result an ulp outside the interval; -pi and pi are the same angle
    wrapped = jnp.clip(a + turns * hi + turns * lo, -jnp.pi, jnp.pi)
    return jnp.where(wrapped == -jnp.pi, jnp.pi, wrapped).astype(a.dtype)
