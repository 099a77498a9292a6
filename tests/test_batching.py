"""The hot loop's batching helpers: stored values, float32 sin/cos and the batch-level branch.

These are the pieces that make the vmapped step fast on XLA:CPU; what they must not change is
the values and derivatives, which is what is checked here against plain JAX and NumPy.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxbrach.core import numerics as dyn  # materialise and sincos, tested for bitwise identity under vmap
from jaxbrach.core.masked import where_any  # the step's branch-skipping update, tested alone


def test_float32_sincos_is_accurate_and_nan_beyond_its_range():
    x = np.concatenate([np.linspace(-1e5, 1e5, 200_001), np.linspace(-10, 10, 20_001)]).astype(np.float32)
    (s,), (c,) = dyn.sincos(jnp.asarray(x))
    exact = x.astype(np.float64)
    for got, want in ((s, np.sin(exact)), (c, np.cos(exact))):
        error = np.abs(np.asarray(got, np.float64) - want)
        assert np.max(error[np.abs(x) <= 1e4]) < 1e-7  # as the docstring says
        assert np.max(error) < 1e-6
    (s,), (c,) = dyn.sincos(jnp.asarray([2e5, -1e6, np.inf], np.float32))
    assert np.all(np.isnan(np.asarray(s))) and np.all(np.isnan(np.asarray(c)))


def test_sincos_derivative_is_cos_and_minus_sin():
    x = jnp.linspace(-4.0, 4.0, 9, dtype=jnp.float32)
    ds = jax.vmap(jax.grad(lambda a: dyn.sincos(a)[0][0]))(x)
    dc = jax.vmap(jax.grad(lambda a: dyn.sincos(a)[1][0]))(x)
    np.testing.assert_allclose(ds, np.cos(np.asarray(x, float)), atol=2e-7)
    np.testing.assert_allclose(dc, -np.sin(np.asarray(x, float)), atol=2e-7)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.int32])
def test_materialise_returns_its_inputs_bit_for_bit(dtype):
    a = jnp.asarray(np.random.default_rng(0).normal(size=(5, 3)) * 1e3, dtype)
    b = -a
    for out, ref in zip(jax.vmap(lambda u, v: dyn.materialise(u, v))(a, b), (a, b)):
        np.testing.assert_array_equal(out, ref)
    if dtype == jnp.float32:
        x = jnp.float32(1.5)
        assert jax.grad(lambda u: dyn.materialise(u * u)[0])(x) == 3.0


def _reset_like(ops):
    """A stand-in for the grasp reset: nonlinear, with a division that is unsafe where unused."""
    x, k = ops["x"], ops["k"]
    return jnp.sin(x) * k, 1.0 / x


def _masked(pred, ops):
    return jax.tree.map(lambda v: jnp.where(pred, v, 0.0), _reset_like(ops))


def test_where_any_outside_vmap_is_a_cond():
    ops = dict(x=jnp.float32(0.5), k=jnp.float32(2.0))
    a, b = jax.jit(where_any, static_argnums=1)(jnp.bool_(True), _reset_like, ops)
    np.testing.assert_allclose([a, b], [2 * np.sin(0.5), 2.0], rtol=1e-6)
    a, b = jax.jit(where_any, static_argnums=1)(jnp.bool_(False), _reset_like, ops)
    assert a == 0 and b == 0


def _count_calls(ops):
    jax.debug.callback(lambda: CALLS.append(1))
    return _reset_like(ops)


CALLS: list = []


def test_where_any_under_vmap_runs_the_branch_only_when_some_rollout_needs_it():
    x = jnp.linspace(0.1, 1.0, 8, dtype=jnp.float32)
    ops = dict(x=x, k=jnp.float32(3.0))  # k shared (not batched)
    run = jax.jit(jax.vmap(lambda p, o: where_any(p, _count_calls, o), in_axes=(0, dict(x=0, k=None))))
    pred = jnp.arange(8) % 3 == 0
    CALLS.clear()
    out = run(pred, ops)
    jax.effects_barrier()
    assert CALLS, "the branch must run when some rollout needs it"
    for got, want in zip(out, _reset_like(ops)):
        np.testing.assert_allclose(np.asarray(got)[np.asarray(pred)], np.asarray(want)[np.asarray(pred)], rtol=1e-6)
    CALLS.clear()
    out = run(jnp.zeros(8, bool), ops)
    jax.effects_barrier()
    assert not CALLS, "no rollout needs the branch: it must not run"
    assert all(np.all(np.asarray(o) == 0) for o in out)


def test_where_any_differentiates_the_branch_everywhere():
    """jvp, jacfwd, grad and their vmaps see fn (as if unconditioned), so a caller's mask gives
    the same derivatives as the plain masked computation."""
    x = jnp.linspace(0.1, 1.0, 6, dtype=jnp.float32)
    pred = jnp.arange(6) % 2 == 0

    def loss(fn, xs):
        out = jax.vmap(lambda p, xx: fn(p, dict(x=xx, k=jnp.float32(2.0))))(pred, xs)
        return jnp.sum(jax.tree.map(lambda v: jnp.where(pred, v, 0.0), out)[0] ** 2 + out[1] * pred)

    fast = lambda p, o: where_any(p, _reset_like, o)  # noqa: E731
    np.testing.assert_allclose(jax.grad(loss, 1)(fast, x), jax.grad(loss, 1)(_masked, x), rtol=1e-6)
    np.testing.assert_allclose(jax.jacfwd(loss, 1)(fast, x), jax.jacfwd(loss, 1)(_masked, x), rtol=1e-6)


def test_where_any_under_nested_vmap():
    x = jnp.linspace(0.1, 1.2, 12, dtype=jnp.float32).reshape(3, 4)
    pred = (jnp.arange(12) % 5 == 0).reshape(3, 4)
    inner = jax.vmap(lambda p, xx: where_any(p, _reset_like, dict(x=xx, k=jnp.float32(1.0))))
    a, b = jax.jit(jax.vmap(inner))(pred, x)
    m = np.asarray(pred)
    np.testing.assert_allclose(np.asarray(a)[m], np.sin(np.asarray(x, float))[m], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(b)[m], 1 / np.asarray(x, float)[m], rtol=1e-6)


def test_where_any_in_a_scan_under_every_derivative_order():
    """Inside a scan body (as in the rollout), jacfwd of a vmap, vmap of a jacfwd and jacrev
    agree with the plain masked computation (jacfwd over vmap once mis-batched the result)."""

    def body_with(branch):
        def one(th, x0):
            def body(x, _):
                pred = x[0] > 0.5
                a, _ = branch(pred, dict(x=x, k=th[0]))
                return jnp.where(pred, a[:2] * th[2], x * th[1]), None

            return jax.lax.scan(body, x0, None, length=5)[0]

        return one

    fast = body_with(lambda p, o: where_any(p, _stacked, o))
    plain = body_with(lambda p, o: _stacked(o))
    th = jnp.array([0.3, 1.7, 0.9], jnp.float32)
    xs = jnp.linspace(0.1, 1.0, 8, dtype=jnp.float32).reshape(4, 2)
    want = jax.jacfwd(lambda t: jax.vmap(plain, (None, 0))(t, xs))(th)
    for got in (
        jax.jit(jax.jacfwd(lambda t: jax.vmap(fast, (None, 0))(t, xs)))(th),
        jax.vmap(jax.jacfwd(fast), (None, 0))(th, xs),
        jax.jacrev(lambda t: jax.vmap(fast, (None, 0))(t, xs))(th),
    ):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def _stacked(ops):
    x = ops["x"]
    return jnp.stack([jnp.sin(x[0]) + ops["k"], x[1] * x[0], x[1]]), 1.0 / x[0]


def test_where_any_derivatives_keep_the_batch_level_condition():
    """jacfwd of the vmapped branch (jaxbrach.jacobian's forward mode) and jacrev compute the
    branch's values and tangents only when some rollout needs it, with the derivatives of the
    plain masked computation."""
    x = jnp.linspace(0.1, 1.0, 8, dtype=jnp.float32)

    def f_with(branch):
        def f(th, pred):
            out = jax.vmap(lambda p, xx: branch(p, dict(x=xx * th, k=th)))(pred, x)
            return jnp.where(pred, out[0] + out[1], 0.0)

        return f

    fast = f_with(lambda p, o: where_any(p, _count_calls, o))
    plain = f_with(lambda p, o: _reset_like(o))
    th = jnp.float32(1.5)
    for pred, needed in ((jnp.zeros(8, bool), False), (jnp.arange(8) % 3 == 1, True)):
        for diff in (jax.jacfwd, jax.jacrev):
            CALLS.clear()
            got = jax.jit(diff(fast))(th, pred)
            jax.effects_barrier()
            assert bool(CALLS) == needed, (diff.__name__, needed)
            np.testing.assert_allclose(got, diff(plain)(th, pred), rtol=1e-6)
