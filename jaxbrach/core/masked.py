"""Work that only some rollouts of a batch need, skipped when none of them does.

Under ``vmap`` a ``lax.cond`` on a batched predicate evaluates both branches for every rollout.
A grasp reset (event location, impact map, new oscillator setting) is needed by a rollout once
every few hundred steps, so :func:`where_any` keeps the condition at the level of the batch: the
branch runs, for the whole batch, in the steps where at least one rollout needs it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.dtypes import float0


def _skipped(fn):
    """A branch returning zeros shaped like ``fn``'s results (inside ``shard_map`` varying over
    the same mesh axes, as ``lax.cond`` demands)."""

    def zeros(ops):
        def like(shape):
            z = jnp.zeros(shape.shape, shape.dtype)
            axes = tuple(getattr(getattr(shape, "manual_axis_type", None), "varying", ()))
            return jax.lax.pcast(z, axes, to="varying") if axes else z

        return jax.tree.map(like, jax.eval_shape(fn, ops))

    return zeros


@jax.custom_batching.custom_vmap
def _any_of_batch(pred):
    return pred


@_any_of_batch.def_vmap
def _any_rule(axis_size, in_batched, pred):
    # the predicate of the whole batch, *unbatched*: a lax.cond on it stays a cond under vmap
    # (a cond on a batched predicate would become a select evaluating both branches)
    return jnp.any(pred), False


@jax.custom_jvp
def batch_any(pred):
    """``pred`` outside ``vmap``; under ``vmap`` the unbatched ``any`` of the batch's ``pred``
    (so a ``lax.cond`` on it runs its branch for the whole batch or not at all)."""
    return _any_of_batch(pred)


# a boolean has no tangent; the custom_jvp keeps jvp tracers (and so linearisation and
# transposition, which custom_vmap lacks) away from the custom_vmap: it only ever sees primals
batch_any.defjvp(lambda primals, tangents: (batch_any(primals[0]), np.zeros(np.shape(primals[0]), float0)))


def where_any(pred, fn, operands):
    """``fn(operands)`` where ``pred`` holds; elsewhere unspecified (zeros, or ``fn``'s values).

    ``pred``: bool scalar per rollout; ``operands``: a pytree holding every traced value ``fn``
    reads (it must not close over traced values). The caller must ignore the result where
    ``pred`` is false. Under ``vmap`` the branch runs for the whole batch when any rollout's
    ``pred`` holds and not at all otherwise; outside ``vmap`` it is an ordinary ``lax.cond``.

    It is a ``lax.cond`` on :func:`batch_any` of ``pred``, so JAX differentiates it as a cond:
    ``jvp`` (and ``jacfwd``, one tangent per parameter) runs ``fn``'s primal and tangents
    together, under the same condition, and ``grad`` transposes the taken branch. Where the
    branch runs, ``fn`` is differentiated for every rollout of the batch (the caller's mask
    then zeroes the derivatives of rollouts whose ``pred`` is false, so ``fn`` must keep its
    derivatives finite there); where it does not, the derivatives are zero.
    """
    return jax.lax.cond(batch_any(pred), fn, _skipped(fn), operands)
