"""Work that only some rollouts of a batch need, skipped when none of them does.

Under ``vmap`` a ``lax.cond`` on a batched predicate evaluates both branches for every rollout.
A grasp reset (event location, impact map, new oscillator setting) is needed by a rollout once
every few hundred steps, so :func:`where_any` keeps the condition at the level of the batch: the
branch runs, for the whole batch, in the steps where at least one rollout needs it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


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


def where_any(pred, fn, operands):
    """``fn(operands)`` where ``pred`` holds; elsewhere unspecified (zeros, or ``fn``'s values).

    ``pred``: bool scalar per rollout; ``operands``: a pytree holding every traced value ``fn``
    reads (it must not close over traced values). The caller must ignore the result where
    ``pred`` is false. Under ``vmap`` the branch runs for the whole batch when any rollout's
    ``pred`` holds and not at all otherwise; outside ``vmap`` it is an ordinary ``lax.cond``.
    Derivatives (``jvp``, ``grad`` and their ``vmap``) differentiate ``fn`` everywhere, as if
    there were no condition, which is what a caller that masks the result needs.
    """

    @jax.custom_batching.custom_vmap
    def branch(pred, operands):
        return jax.lax.cond(pred, fn, _skipped(fn), operands)

    @branch.def_vmap
    def _rule(axis_size, in_batched, pred, operands):
        pred_batched, ops_batched = in_batched
        in_axes = jax.tree.map(lambda b: 0 if b else None, ops_batched)
        batched_fn = jax.vmap(fn, in_axes=(in_axes,), axis_size=axis_size)
        any_pred = jnp.any(pred) if pred_batched else pred
        out = jax.lax.cond(any_pred, batched_fn, _skipped(batched_fn), operands)
        return out, jax.tree.map(lambda _: True, out)

    @jax.custom_jvp
    def run(pred, operands):
        return branch(pred, operands)

    @run.defjvp
    def _jvp(primals, tangents):
        # the primal result from the branch itself, so that under vmap it is batched exactly as
        # run's own result (jvp of a scan body over vmap requires it); only tangents from jvp
        _, out_tangents = jax.jvp(fn, (primals[1],), (tangents[1],))
        return branch(*primals), out_tangents

    return run(pred, operands)
