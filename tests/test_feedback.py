"""Stride-to-stride feedback: the oscillator setting of each stride corrected by its start state.

Float64 (tests/conftest.py). Expected values come from the open-loop rollout (a zero gain or a
zero deviation must reproduce it), from the correction recomputed offline in numpy from the
start states a trace records, and from central finite differences of the forward rollout.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxbrach as jb
import jaxbrach.sim.rollout as rollout_module  # its compile cache: validation must not compile

CLIMB = jb.scenario("climb-fl")
S = 3  # schedule entries: stride 0, stride 1, stride 2 and beyond
# two strides of climb-fl (grasps near 2.6 and 3.3 s), each stride with its own schedule entry
CONFIG = dataclasses.replace(CLIMB.config, duration=3.6, target_strides=2)
Q0 = np.array([-0.1, 0.0])  # rad, a start off the nominal rest


def schedule(params):
    """climb-fl's oscillator as an S-entry schedule (the same entry repeated), float64."""
    osc = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x, jnp.float64), (S,)), params.oscillator)
    return dataclasses.replace(params, oscillator=osc)


PARAMS = schedule(CLIMB.params())


def gain(seed, scale=0.05):
    return scale * np.random.default_rng(seed).standard_normal((S, 3, 4))


def with_feedback(params, g, reference):
    return dataclasses.replace(
        params, feedback=jb.StrideFeedback(jnp.asarray(g, jnp.float64), jnp.asarray(reference, jnp.float64))
    )


def assert_identical(a, b, tol=0.0):
    """Summaries equal (floats to ``tol``, default bit for bit; NaN == NaN); a ``None`` field
    must be ``None`` in both."""
    for name, x, y in zip(a._fields, a, b):
        assert (x is None) == (y is None), name
        if x is not None:
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=tol, atol=tol, err_msg=name)


@pytest.mark.slow
def test_zero_gain_is_the_open_loop_rollout_bit_for_bit():
    """climb-fl's six strides: a zero gain (with any reference) changes nothing, and recording
    the stride starts changes nothing but the recorded field."""
    params = CLIMB.params()
    q0 = np.asarray(CLIMB.q0)
    open_loop = jb.simulate(CLIMB.config, params, q0)
    assert int(open_loop.strides) == 6 and open_loop.stride_starts is None
    reference = np.random.default_rng(0).uniform(-3, 3, (1, 4))
    closed = jb.simulate(CLIMB.config, with_feedback(params, np.zeros((1, 3, 4)), reference), q0)
    assert_identical(closed, open_loop)
    recorded = jb.simulate(dataclasses.replace(CLIMB.config, record_starts=True), params, q0)
    assert_identical(recorded._replace(stride_starts=None), open_loop)
    starts = np.asarray(recorded.stride_starts)
    assert starts.shape == (7, 4)
    np.testing.assert_array_equal(starts[0], 0.0)
    np.testing.assert_array_equal(starts[6], np.concatenate([open_loop.final_q, open_loop.final_dq]))
    assert np.all(np.isfinite(starts)) and len({tuple(r) for r in starts}) == 7


def test_feedback_reference_rows():
    """Row j is stride j's start; rows beyond the strides made repeat the last one reached."""
    starts = np.arange(12.0).reshape(3, 4)
    starts[2] = np.nan  # a stride not made
    summary = jb.Summary(*([None] * 13), stride_starts=starts)._replace(strides=np.int32(1))
    ref = np.asarray(jb.feedback_reference(summary, 4))
    np.testing.assert_array_equal(ref, starts[[0, 1, 1, 1]])
    # batched summaries: per rollout
    full = np.arange(12.0).reshape(3, 4) + 100  # every stride made
    batched = summary._replace(stride_starts=np.stack([starts, full]), strides=np.array([0, 2]))
    ref = np.asarray(jb.feedback_reference(batched, 4))
    np.testing.assert_array_equal(ref[0], starts[[0, 0, 0, 0]])
    np.testing.assert_array_equal(ref[1], full[[0, 1, 2, 2]])


@pytest.mark.slow
def test_nominal_reference_gives_the_open_loop_rollout_for_any_gain():
    """From the nominal start the deviation of every stride from the nominal rollout's own start
    states is zero, whatever the gain; from a perturbed start the same feedback acts."""
    open_loop = jb.simulate(CONFIG, PARAMS, Q0)
    assert int(open_loop.strides) == 2
    gains = [gain(1), gain(2, scale=0.5)]
    feedbacks = [jb.nominal_feedback(CONFIG, PARAMS, Q0, g) for g in gains]
    np.testing.assert_array_equal(feedbacks[0].reference, feedbacks[1].reference)
    np.testing.assert_array_equal(feedbacks[0].reference[0], np.concatenate([Q0, np.zeros(2)]))
    batch = jax.tree.map(lambda *xs: jnp.stack(xs), *[dataclasses.replace(PARAMS, feedback=f) for f in feedbacks])
    closed = jb.simulate(CONFIG, batch, np.stack([Q0, Q0]), params_batched=True)
    for i in range(2):  # batched against one rollout: equal to rounding (as in test_rollout)
        assert_identical(jax.tree.map(lambda x: x[i], closed), open_loop, tol=1e-12)
    # a start 0.05 rad away: the deviation is no longer zero and the strides change
    moved = Q0 + np.array([0.05, 0.0])
    perturbed = jb.simulate(CONFIG, batch, np.stack([moved, moved]), params_batched=True)
    free = jb.simulate(CONFIG, PARAMS, moved)
    for i in range(2):
        assert np.max(np.abs(np.asarray(perturbed.grasp_times[i]) - np.asarray(free.grasp_times))) > 1e-4


def _offline_setting(schedule_j, g, reference, x):
    """The corrected ``(alpha0, nu0, omega)`` in numpy, from the formula of the spec."""
    d = np.asarray(x, float) - np.asarray(reference, float)
    d[:2] = (d[:2] + math.pi) % (2 * math.pi) - math.pi  # wrapped angle differences
    corrected = np.asarray(schedule_j, float) + np.asarray(g) @ d
    corrected[2] = max(corrected[2], min(schedule_j[2], jb.OMEGA_FLOOR))
    return corrected


def test_each_strides_oscillator_starts_from_the_corrected_setting():
    """A step-by-step trace: the oscillator of stride 0 starts from schedule_0 + gain_0 @ (x0 -
    ref_0) and that of stride 1 (from the post-impact state the trace records at the grasp) from
    schedule_1 + gain_1 @ (x1 - ref_1); alpha then follows the closed form with that setting.
    The references sit whole turns away in angle (the wrap must remove them), and stride 1's
    frequency correction is pushed below the floor."""
    g = gain(3, scale=0.1)
    g[1, 2, :] = [20.0, 0.0, 0.0, 0.0]  # with stride 1's theta1 0.5 rad short of its reference:
    open_loop = jb.simulate(dataclasses.replace(CONFIG, record_starts=True), PARAMS, Q0)
    reference = np.asarray(jb.feedback_reference(open_loop, S)) + np.array([0.01, -0.01, 0.05, -0.05])
    reference[1, 0] += 0.5  # omega of stride 1 driven far below OMEGA_FLOOR
    reference[:, 0] += 2 * math.pi
    reference[:, 1] -= 4 * math.pi
    params = with_feedback(PARAMS, g, reference)
    config = dataclasses.replace(CONFIG, output="trace", decimate=1)
    summary, trace = jax.tree.map(np.asarray, jb.simulate(config, params, Q0))
    assert int(summary.strides) >= 1
    t1 = float(summary.grasp_times[0])
    osc = np.stack([np.asarray(getattr(PARAMS.oscillator, f)) for f in ("alpha0", "nu0", "omega")], axis=-1)
    first = np.flatnonzero(trace.stride == 1)[0]  # the post-impact state, at the grasp time
    assert float(trace.t[first]) == pytest.approx(t1, abs=1e-15)
    x = [np.concatenate([Q0, np.zeros(2)]), np.concatenate([trace.q[first], trace.dq[first]])]
    for k, origin in ((0, 0.0), (1, t1)):
        alpha0, nu0, omega = _offline_setting(osc[k], g[k], reference[k], x[k])
        if k == 1:
            assert omega == jb.OMEGA_FLOOR
        rows = trace.stride == k
        clock = trace.t[rows] - origin
        want = alpha0 * np.cos(omega * clock) + nu0 / omega * np.sin(omega * clock)
        np.testing.assert_allclose(trace.alpha[rows], want, atol=1e-12, err_msg=f"stride {k}")
        assert abs(alpha0 - osc[k, 0]) > 1e-3  # the correction is really there
    np.testing.assert_allclose(trace.alpha[first], _offline_setting(osc[1], g[1], reference[1], x[1])[0], atol=1e-15)


# directions of the derivative check: (name, how it moves params by e)
def _move_gain(p, e):
    return dataclasses.replace(p, feedback=dataclasses.replace(p.feedback, gain=p.feedback.gain.at[0, 0, 0].add(e)))


def _move_reference(p, e):
    return dataclasses.replace(
        p, feedback=dataclasses.replace(p.feedback, reference=p.feedback.reference.at[1, 2].add(e))
    )


def _move_schedule(p, e):
    return dataclasses.replace(p, oscillator=dataclasses.replace(p.oscillator, nu0=p.oscillator.nu0.at[1].add(e)))


DIRECTIONS = {"gain[0,0,0]": _move_gain, "reference[1,2]": _move_reference, "nu0[1]": _move_schedule}


@pytest.mark.slow
def test_derivatives_match_central_differences():
    """d(grasp times, stride lengths)/d(gain entry, reference entry, schedule entry), forward mode,
    against central differences at two steps (1e-6 and 2e-6)."""
    fb = jb.nominal_feedback(CONFIG, PARAMS, np.zeros(2), gain(4, scale=0.3))
    base = dataclasses.replace(PARAMS, feedback=fb)
    jb.validate(CONFIG, base, Q0)
    moves = list(DIRECTIONS.values())

    @jax.jit
    def quantities(e):
        p = base
        for move, ei in zip(moves, e):
            p = move(p, ei)
        s = jb.rollout(CONFIG, p, Q0)
        return jnp.concatenate([s.grasp_times, s.stride_lengths]), s.strides

    zero = jnp.zeros(len(moves))
    values, strides = quantities(zero)
    assert int(strides) == 2
    jac = np.asarray(jax.jacfwd(lambda e: quantities(e)[0])(zero))
    for j, name in enumerate(DIRECTIONS):
        for h in (1e-6, 2e-6):
            up, down = (quantities(zero.at[j].set(s * h)) for s in (1, -1))
            assert int(up[1]) == int(down[1]) == 2
            fd = (np.asarray(up[0]) - np.asarray(down[0])) / (2 * h)
            if name == "gain[0,0,0]":
                assert np.all(np.abs(fd) > 1e-4)  # stride 0's deviation is -0.1 rad in theta1
            if name != "gain[0,0,0]":  # stride 1's setting cannot move stride 0's grasp
                np.testing.assert_array_equal(jac[[0, 2], j], 0.0)
                assert np.all(np.abs(fd[[1, 3]]) > 1e-4)
            np.testing.assert_allclose(jac[:, j], fd, rtol=1e-3, atol=1e-7, err_msg=f"{name}, h={h}")


def test_bad_feedback_is_named_before_compiling():
    cached = len(rollout_module._CACHE)
    config = dataclasses.replace(CONFIG, dt=1.234e-3)  # a config nothing has compiled
    ok_gain, ok_ref = np.zeros((S, 3, 4)), np.zeros((S, 4))
    cases = [
        (np.zeros((S, 3, 3)), ok_ref, r"feedback\.gain has shape \(3, 3, 3\)"),
        (np.zeros((S - 1, 3, 4)), ok_ref, r"feedback\.gain has shape \(2, 3, 4\); it must be \(3, 3, 4\)"),
        (ok_gain, np.zeros((S, 2)), r"feedback\.reference has shape \(3, 2\)"),
        (ok_gain, np.zeros(4), r"feedback\.reference has shape \(4,\)"),
        (np.full((S, 3, 4), np.inf), ok_ref, r"feedback\.gain=inf"),
        (ok_gain, np.full((S, 4), np.nan), r"feedback\.reference=nan"),
    ]
    for g, ref, message in cases:
        with pytest.raises(jb.InputError, match=message):
            jb.simulate(config, with_feedback(PARAMS, g, ref), Q0)
    with pytest.raises(jb.InputError, match=r"gain has shape \(3, 4\)"):
        jb.nominal_feedback(config, PARAMS, Q0, np.zeros((3, 4)))
    with pytest.raises(jb.InputError, match="gain=nan"):
        jb.nominal_feedback(config, PARAMS, Q0, np.full((S, 3, 4), np.nan))
    with pytest.raises(jb.InputError, match="one rollout"):
        jb.nominal_feedback(config, PARAMS, np.zeros((2, 2)), ok_gain)
    with pytest.raises(jb.InputError, match="record_starts"):
        jb.SimConfig(record_starts=1).validate()
    assert len(rollout_module._CACHE) == cached  # nothing was compiled
    summary = jb.Summary(*([None] * 13))._replace(strides=np.int32(0))
    with pytest.raises(jb.InputError, match="record_starts=True"):
        jb.feedback_reference(summary, S)
    with pytest.raises(jb.InputError, match="stages=0"):
        jb.feedback_reference(summary._replace(stride_starts=np.zeros((2, 4))), 0)
