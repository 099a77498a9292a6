"""Sensitivities of a rollout's stride lengths, grasp times, climb and peak torque.

The parameters are the controller's gains (``lam1, lam2`` for feedback linearization and target
dynamics; ``lam1, k0, c2, eps`` for sliding mode) and the oscillator's ``alpha0, nu0, omega``,
given as a dict ``{name: value}``. A gain is a scalar; an oscillator entry is a scalar (applied
to every stride) or a per-stride schedule of shape ``(S,)`` (entry ``k`` for stride ``k``, the
last repeating). :func:`sensitivity_function` turns such a dict into the differentiable
:class:`Quantities` of one rollout, so ``jax.jacfwd``, ``jax.jacrev`` and ``jax.grad`` apply;
:func:`jacobian` is the common case: the Jacobian with respect to a list of names, each
parameter shifted by the same amount on every stride.

Gradients are exact for the simulator as written: a grasp is located inside its step on the
guard's cubic Hermite interpolant and differentiated by the implicit function theorem, so the
event-time (saltation) term is included. ``SimConfig(event="step_end")`` drops that term and its
gradients are wrong (kept only for comparison).

Forward mode (``mode="forward"``, ``jax.jacfwd``) carries one tangent per parameter through the
scan: its memory does not grow with the horizon, and for a handful of parameters it is the
cheaper choice. Reverse mode (``jax.jacrev``/``jax.grad``) costs one backward pass per output but
stores the scan's residuals: memory grows with ``duration / dt``, or with ``duration / (dt
decimate)`` plus one chunk with ``SimConfig(checkpoint=True)``, which recomputes each chunk of
``decimate`` steps on the way back. See ``benchmarks/gradients.py`` for measured costs.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..control.oscillator import Oscillator
from ..core.errors import InputError, check_choice
from ..sim.config import SimConfig, SimParams, as_state_array, elbow_peak, validate
from ..sim.rollout import rollout

OSCILLATOR_FIELDS = tuple(f.name for f in dataclasses.fields(Oscillator))  # alpha0, nu0, omega
TAIL_PREFIX = (
    "tail_"  # a tail law's fields as parameters: tail_amplitude, ..., tail_kp (tail_pump, ... for energy pumping)
)


class Quantities(NamedTuple):
    """The differentiable part of a :class:`~jaxbrach.Summary` (one rollout).

    ``stride_lengths`` (m) and ``grasp_times`` (s) have ``K = config.slots`` entries, ``nan``
    beyond the strides made, where their derivatives are 0 (so a loss that masks those slots
    with ``jnp.where`` has a finite gradient); ``climb`` (m) and ``max_abs_torque`` (N m, the
    elbow motor's, with a tail too) are scalars. Batched or differentiated, each leaf gains leading (batch) or trailing
    (parameter) axes.
    """

    stride_lengths: jax.Array
    grasp_times: jax.Array
    climb: jax.Array
    max_abs_torque: jax.Array


class Sensitivity(NamedTuple):
    """Values and Jacobian of the :class:`Quantities` of one rollout (or a batch).

    ``jacobian`` holds, for each quantity, its derivative with respect to ``wrt[j]`` in a last
    axis of size ``len(wrt)``: ``jacobian.stride_lengths[k, j]`` is d(stride k's length)/d(wrt[j]),
    in m per unit of that parameter. ``strides`` counts the grasps made (rows beyond: values nan,
    derivatives 0).
    """

    wrt: tuple[str, ...]
    values: Quantities
    jacobian: Quantities
    strides: jax.Array


def _tail_names(params: SimParams) -> tuple[str, ...]:
    law = params.tail_controller
    return () if law is None else tuple(TAIL_PREFIX + f.name for f in dataclasses.fields(law))


def parameter_names(params: SimParams) -> tuple[str, ...]:
    """Names :func:`with_parameters` accepts: the controller's gains, the oscillator's, then a
    tail law's (prefixed ``tail_``; its per-stride fields, e.g. amplitude or pump, are schedules)."""
    return tuple(f.name for f in dataclasses.fields(params.controller)) + OSCILLATOR_FIELDS + _tail_names(params)


def check_names(params: SimParams, names, option: str = "wrt") -> tuple[str, ...]:
    """The names as a tuple, or :class:`InputError` for an unknown, repeated or empty list."""
    names = tuple(names)
    allowed = parameter_names(params)
    if not names:
        raise InputError(f"{option} is empty; choose from: {', '.join(allowed)}")
    for name in names:
        if name not in allowed:
            kind = type(params.controller).__name__
            raise InputError(f"{option}: {name!r} is not a parameter of {kind}; choose from: {', '.join(allowed)}")
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise InputError(f"{option}: {', '.join(repeated)} given more than once")
    return names


def get_parameters(params: SimParams, names=None) -> dict[str, jax.Array]:
    """Current values: gains as scalars, oscillator entries as their ``(S,)`` schedules."""
    names = parameter_names(params) if names is None else check_names(params, names)
    source = {n: params.oscillator for n in OSCILLATOR_FIELDS}
    source.update({n: params.tail_controller for n in _tail_names(params)})
    return {
        n: jnp.asarray(
            getattr(source.get(n, params.controller), n.removeprefix(TAIL_PREFIX) if n in _tail_names(params) else n)
        )
        for n in names
    }


def with_parameters(params: SimParams, theta: Mapping[str, jax.Array]) -> SimParams:
    """``params`` with the entries of ``theta`` replaced (traceable; names checked eagerly).

    Oscillator entries may be scalars (every stride) or schedules of any length; the three
    schedules are brought to a common length by repeating each one's last entry, which keeps
    the oscillator's meaning (stride ``k`` uses entry ``min(k, S - 1)``).
    """
    check_names(params, theta.keys(), "parameters")
    tail = {k.removeprefix(TAIL_PREFIX): v for k, v in theta.items() if k in _tail_names(params)}
    gains = {k: v for k, v in theta.items() if k not in OSCILLATOR_FIELDS and k not in _tail_names(params)}
    schedules = {k: jnp.atleast_1d(getattr(params.oscillator, k)) for k in OSCILLATOR_FIELDS}
    for k in OSCILLATOR_FIELDS:
        if k in theta:
            value = jnp.asarray(theta[k])
            if value.ndim > 1:
                raise InputError(f"parameters: {k} has shape {value.shape}; it must be a scalar or (S,)")
            schedules[k] = jnp.atleast_1d(value)
    length = max(x.shape[-1] for x in schedules.values())
    padded = {k: x[jnp.minimum(jnp.arange(length), x.shape[-1] - 1)] for k, x in schedules.items()}
    return dataclasses.replace(
        params,
        controller=dataclasses.replace(params.controller, **gains),
        oscillator=Oscillator(**padded),
        tail_controller=params.tail_controller if not tail else dataclasses.replace(params.tail_controller, **tail),
    )


def quantities(config: SimConfig, params: SimParams, q0, dq0=None) -> Quantities:
    """The differentiable :class:`Quantities` of one rollout (pure; see :func:`rollout`)."""
    return _quantities_and_strides(config, params, q0, dq0)[0]


def _quantities_and_strides(config, params, q0, dq0):
    s = rollout(dataclasses.replace(config, output="summary"), params, q0, dq0)
    return Quantities(s.stride_lengths, s.grasp_times, s.climb, elbow_peak(s.max_abs_torque)), s.strides


def sensitivity_function(
    config: SimConfig, params: SimParams, q0, dq0=None
) -> Callable[[Mapping[str, jax.Array]], Quantities]:
    """``f(theta) -> Quantities`` for one rollout, ready for ``jax.jacfwd``/``jacrev``/``grad``.

    ``theta`` maps some of :func:`parameter_names` to values (see :func:`with_parameters`);
    the rest stay as in ``params``. Inputs are validated now. Example::

        f = jb.sensitivity_function(config, params, q0)
        d = jax.jacfwd(f)({"lam1": 5.0, "omega": 3.5})   # d.grasp_times["omega"]: (K,)
    """
    validate(config, params, q0, dq0)
    return lambda theta: quantities(config, with_parameters(params, theta), q0, dq0)


@functools.partial(jax.jit, static_argnames=("config", "wrt", "mode", "batched"))
def _jacobian(config, params, q0, dq0, wrt, mode, batched):
    base = get_parameters(params, wrt)
    dtype = jnp.result_type(*base.values())

    def f(delta, q, dq):
        theta = {name: base[name] + delta[j] for j, name in enumerate(wrt)}
        out, strides = _quantities_and_strides(config, with_parameters(params, theta), q, dq)
        return out, (out, strides)

    zero = jnp.zeros(len(wrt), dtype)
    if not batched:
        diff = jax.jacfwd if mode == "forward" else jax.jacrev
        jac, (values, strides) = diff(f, has_aux=True)(zero, q0, dq0)
    elif mode == "forward":
        # one jacfwd of the batch (the batch inside the tangents' vmap): the rollouts' grasp
        # reset then runs only in steps where one of them grasps, and the Jacobian is the same
        batch_f = jax.vmap(f, in_axes=(None, 0, 0))
        jac, (values, strides) = jax.jacfwd(batch_f, has_aux=True)(zero, q0, dq0)
    else:  # reverse mode stays per rollout: one backward pass per output of that rollout
        jac, (values, strides) = jax.vmap(lambda q, dq: jax.jacrev(f, has_aux=True)(zero, q, dq))(q0, dq0)
    return values, jac, strides


def jacobian(config: SimConfig, params: SimParams, q0, wrt, dq0=None, *, mode: str = "forward") -> Sensitivity:
    """Values and Jacobian of the :class:`Quantities` with respect to the parameters ``wrt``.

    Each column is the derivative with respect to one parameter shifted by the same amount on
    every stride (for an oscillator schedule, the sum of its per-stride derivatives). ``q0`` of
    shape (n,) is one rollout (n = 2, or 3 with a tail), (B, n) a batch sharing ``params`` (leaves then gain a leading
    axis B). ``mode``: ``"forward"`` (``jax.jacfwd``, memory independent of the horizon) or
    ``"reverse"`` (``jax.jacrev``; pair it with ``SimConfig(checkpoint=True)`` on long horizons).
    Validated eagerly, compiled once per config, ``wrt``, mode and shape.
    """
    check_choice("mode", mode, ("forward", "reverse"))
    wrt = check_names(params, wrt)
    validate(config, params, q0, dq0)
    q0 = as_state_array(q0)
    if q0.ndim not in (1, 2):
        raise InputError(f"q0 has shape {q0.shape}; it must be (n,) or (B, n)")
    dq0 = jnp.zeros_like(q0) if dq0 is None else jnp.broadcast_to(jnp.asarray(dq0, q0.dtype), q0.shape)
    values, jac, strides = _jacobian(config, params, q0, dq0, wrt, mode, q0.ndim == 2)
    return Sensitivity(wrt, values, jac, strides)
