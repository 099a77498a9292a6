"""Hybrid rollouts: the step of :mod:`jaxbrach.sim.stages` in ``lax.scan``, one rollout or a
batch of them.

One rollout is a pure function ``rollout(config, params, q0, dq0)``; ``jax.vmap`` it over any
leaves of ``params`` and the initial state and each rollout resets on its own. Nothing loops in
Python over time steps or rollouts.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..control.feedback import StrideFeedback, feedback_reference, validate_gain
from ..control.oscillator import evaluate
from ..core.errors import InputError
from .config import SimConfig, SimParams, State, Trace, as_state_array, validate
from .stages import initial_state, step, summarize


def rollout(config: SimConfig, params: SimParams, q0, dq0=None):
    """Simulate one rollout from ``q0`` (rad, shape (n,): (2,), or (3,) with a tail) and ``dq0``
    (rad/s, default rest).

    Pure and traceable: ``jax.jit``, ``jax.vmap`` and ``jax.grad`` apply. Inputs are *not*
    validated here (use :func:`simulate`, or :func:`validate` first).

    Returns:
        A :class:`Summary`, or ``(Summary, Trace)`` when ``config.output == "trace"``.
    """
    q0 = as_state_array(q0)
    dq0 = jnp.zeros_like(q0) if dq0 is None else jnp.asarray(dq0, dtype=q0.dtype)
    state = initial_state(config, params, q0, dq0)
    trace = config.output == "trace"

    def inner(s, _):
        return step(config, params, s), None

    def chunk(s, _):
        s, _ = jax.lax.scan(inner, s, None, length=config.decimate)
        return s, (_trace_sample(config, s) if trace else None)

    if config.checkpoint:
        chunk = jax.checkpoint(chunk)
    final, samples = jax.lax.scan(chunk, state, None, length=config.n_chunks)
    summary = summarize(config, params, final)
    return (summary, samples) if trace else summary


def _trace_sample(config: SimConfig, s: State) -> Trace:
    dt = config.dt
    clock = (s.step - s.reset_step).astype(s.lag.dtype) * dt + s.reset_lag - s.lag
    alpha, _, _ = evaluate(s.setting, clock)
    return Trace(
        t=s.step.astype(s.lag.dtype) * dt - s.lag,
        q=s.q,
        dq=s.dq,
        theta=s.q[0] + 0.5 * s.q[1],
        alpha=alpha,
        tau=s.tau,
        support=s.support,
        handhold=s.handhold,
        stride=s.stride,
        status=s.status,
    )


# rollouts vmapped at once by rollout_batch: every fused computation of a step then works on
# arrays that stay in cache (at 2048 lanes per device climb-fl ran 1.7x faster than at 32768)
BLOCK = 2048


def rollout_batch(
    config: SimConfig, params: SimParams, q0, dq0=None, *, params_batched: bool = False, block: int = BLOCK
):
    """``B`` rollouts from ``q0`` (rad, shape (B, n)) and ``dq0`` (rad/s, default rest).

    ``vmap`` of :func:`rollout` over blocks of at most ``block`` rollouts, the blocks one after
    another (``lax.map``), so that each step's arrays stay in cache; the result is that of
    ``jax.vmap(rollout)``, leaves with a leading axis B. Trace output is one ``vmap`` (its
    samples dominate the memory, which blocks would copy once more). ``params`` are shared unless
    ``params_batched`` (every leaf then has a leading axis B). Pure and traceable, like
    :func:`rollout`; inputs are not validated here (see :func:`simulate`).
    """
    if int(block) != block or block < 1:
        raise InputError(f"block={block} must be an integer >= 1")
    q0 = as_state_array(q0)
    dq0 = jnp.zeros_like(q0) if dq0 is None else jnp.broadcast_to(jnp.asarray(dq0, q0.dtype), q0.shape)
    batch = q0.shape[0]
    p_axis = 0 if params_batched else None
    one_block = jax.vmap(lambda p, q, dq: rollout(config, p, q, dq), in_axes=(p_axis, 0, 0))
    if batch <= block or config.output == "trace":
        return one_block(params, q0, dq0)
    n = -(-batch // block)

    def blocks(x):  # (B, ...) -> (n, block, ...), the last block padded with the last rollout
        x = jnp.concatenate([x, jnp.repeat(x[-1:], n * block - batch, axis=0)])
        return x.reshape((n, block) + x.shape[1:])

    batched = (jax.tree.map(blocks, params) if params_batched else None, blocks(q0), blocks(dq0))
    out = jax.lax.map(lambda a: one_block(params if a[0] is None else a[0], a[1], a[2]), batched)
    return jax.tree.map(lambda x: x.reshape((n * block,) + x.shape[2:])[:batch], out)


def simulate(config: SimConfig, params: SimParams, q0, dq0=None, *, params_batched: bool = False):
    """Validate, then run one rollout or a batch, compiled once per config and shape.

    ``q0`` (and ``dq0``) of shape (n,) run one rollout (``n`` = 2, or 3 with a tail); shape (B, n) run B rollouts with
    ``vmap``, sharing ``params`` unless ``params_batched`` (every leaf of ``params`` then has a
    leading axis B). For other mixes, ``jax.vmap`` :func:`rollout` with your own ``in_axes``.
    """
    validate(config, params, q0, dq0)
    q0 = as_state_array(q0)
    dq0 = jnp.zeros_like(q0) if dq0 is None else jnp.asarray(dq0, dtype=q0.dtype)
    if q0.ndim == 1:
        return _compiled(config, False, False)(params, q0, dq0)
    if q0.ndim != 2:
        raise InputError(f"q0 has shape {q0.shape}; it must be (n,) or (B, n)")
    return _compiled(config, True, params_batched)(params, q0, jnp.broadcast_to(dq0, q0.shape))


def nominal_feedback(config: SimConfig, params: SimParams, q0, gain, dq0=None) -> StrideFeedback:
    """``StrideFeedback(gain, reference)`` with the references of ``params``'s nominal rollout.

    Runs one rollout of ``params`` with the feedback off from ``q0`` (rad, (2,)) and ``dq0``
    (rad/s, default rest) under ``config`` (with ``record_starts``) and takes
    ``reference = feedback_reference(summary, S)``: row ``j`` the state stride ``j`` starts from
    (rows beyond the strides that rollout makes repeat its last start state). ``gain``: shape
    ``(S, 3, 4)``, ``S`` the oscillator schedule's length. Validated eagerly; not traceable.
    """
    params = dataclasses.replace(params, feedback=None)
    validate(config, params, q0, dq0)
    stages = np.shape(params.oscillator.alpha0)[-1]
    validate_gain(gain, stages)
    if np.ndim(q0) != 1:
        raise InputError(f"q0 has shape {np.shape(q0)}; nominal_feedback runs one rollout, from q0 of shape (2,)")
    summary = simulate(dataclasses.replace(config, record_starts=True, output="summary"), params, q0, dq0)
    reference = feedback_reference(summary, stages)
    return StrideFeedback(jnp.asarray(gain, reference.dtype), reference)


_CACHE: dict = {}


def _compiled(config: SimConfig, batched: bool, params_batched: bool):
    key = (config, batched, params_batched)
    if key not in _CACHE:
        if batched:
            fn = functools.partial(rollout_batch, config, params_batched=params_batched)
        else:
            fn = functools.partial(rollout, config)
        _CACHE[key] = jax.jit(fn)
    return _CACHE[key]
