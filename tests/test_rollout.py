"""Hybrid rollouts: batching, precision, located grasps, output modes, failures, worlds, resets.

Every distinct ``SimConfig`` compiles once; module-scoped fixtures run each configuration once
and the tests read the results. Horizons are the shortest that contain the events checked.
Expected values come from geometry written out here (link lengths 0.5 m, member frame), from
the same rollouts run another way (one by one, in float32, at other step sizes), or from the
seed's claims, never from re-running the code under test to produce a number.
"""

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import jaxbrach as jb
import jaxbrach.sim.rollout as rollout_module  # the compiled rollout, to inspect its program
from jaxbrach.sim.config import SWING_RATE  # the swing counter's hysteresis, checked against an independent count

SWING = jb.scenario("swing-up-fl")  # grasps the horizontal member at ~2.05 s
CLIMB = jb.scenario("climb-fl")  # six strides up a 0.1 rad member
L = 0.5  # m, both links of the paper's robot
DT = 1e-3
SWING_CONFIG = jb.SimConfig(dt=DT, duration=2.5, target_strides=1)


def u(a):
    """Unit vector at angle ``a`` from the downward vertical, shape (..., 2)."""
    a = np.asarray(a)
    return np.stack([np.sin(a), -np.cos(a)], axis=-1)


def elbow_and_gripper(q):
    """Elbow and free gripper relative to the handhold for q of shape (..., 2)."""
    q = np.asarray(q)
    elbow = L * u(q[..., 0])
    return elbow, elbow + L * u(q[..., 0] + q[..., 1])


def member_height(slope, p):
    """Signed distance (m) of point ``p`` above a member through the origin at ``slope``."""
    slope = np.asarray(slope)[..., None]
    normal = np.concatenate([-np.sin(slope), np.cos(slope)], axis=-1)
    return np.sum(normal * np.asarray(p), axis=-1)


def strong(tree):
    """Float leaves as strong float64 arrays, so single runs of different params share a compile."""
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), tree)


def stack(trees):
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x, jnp.float64) for x in xs]), *trees)


def index(tree, i):
    return jax.tree.map(lambda x: x[i], tree)


def to_numpy(tree):
    return jax.tree.map(np.asarray, tree)


def assert_same(a, b, tol=1e-12):
    """Summaries equal leaf by leaf: integers exactly, floats to ``tol`` with NaN == NaN."""
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        x, y = np.asarray(x), np.asarray(y)
        assert x.shape == y.shape and x.dtype == y.dtype
        if np.issubdtype(x.dtype, np.floating):
            np.testing.assert_allclose(x, y, rtol=tol, atol=tol, equal_nan=True)
        else:
            np.testing.assert_array_equal(x, y)


# --------------------------------------------------------------------------- batch == one by one

Q0_BATCH = np.random.default_rng(0).uniform(-0.4, 0.4, (8, 2))
DQ0_BATCH = np.random.default_rng(1).uniform(-0.5, 0.5, (8, 2))


def _varied_params():
    """Eight parameter sets: slopes, gains, torque limits and oscillator starts all differ."""
    slopes = np.linspace(-0.15, 0.15, 8)
    out = []
    for k in range(8):
        p = SWING.params()
        out.append(
            dataclasses.replace(
                p,
                world=jb.Member(slope=slopes[k]),
                controller=jb.FeedbackLinearization(4.0 + 0.3 * k, 6.0 - 0.4 * k),
                oscillator=jb.oscillator(math.pi / 2 - 0.05 * k, 0.1 * k, 3.0),
                u_max=[np.inf, 4.0, 5.0, 6.0, np.inf, 8.0, 4.5, 7.0][k],
            )
        )
    return stack(out)


@pytest.fixture(scope="module")
def batch_runs():
    params = strong(SWING.params())
    varied = _varied_params()
    return dict(
        batched=jb.simulate(SWING_CONFIG, params, Q0_BATCH, DQ0_BATCH),
        single=[jb.simulate(SWING_CONFIG, params, Q0_BATCH[i], DQ0_BATCH[i]) for i in range(8)],
        params_batched=jb.simulate(SWING_CONFIG, varied, np.zeros((8, 2)), params_batched=True),
        params_single=[jb.simulate(SWING_CONFIG, index(varied, i), np.zeros(2)) for i in range(8)],
        varied=varied,
    )


def test_vmapped_batch_equals_one_by_one(batch_runs):
    batched = batch_runs["batched"]
    assert batched.grasp_times.shape == (8, 1)
    for i, single in enumerate(batch_runs["single"]):
        assert_same(index(batched, i), single)
    # the batch is not eight copies of one rollout
    assert len({round(float(t), 6) for t in batched.end_time}) >= 6


@pytest.mark.slow
def test_blocked_batch_equals_one_by_one(batch_runs):
    params = strong(SWING.params())
    blocked = {  # blocks of 3: two full blocks and a padded one
        "single": jax.jit(lambda q, dq: jb.rollout_batch(SWING_CONFIG, params, q, dq, block=3))(Q0_BATCH, DQ0_BATCH),
        "params_single": jax.jit(
            lambda p: jb.rollout_batch(SWING_CONFIG, p, np.zeros((8, 2)), params_batched=True, block=3)
        )(batch_runs["varied"]),
    }
    for singles, batched in blocked.items():
        assert batched.grasp_times.shape == (8, 1)
        for i, single in enumerate(batch_runs[singles]):
            assert_same(index(batched, i), single)


def test_rollout_batch_rejects_a_bad_block():
    with pytest.raises(jb.InputError, match="block=0"):
        jb.rollout_batch(SWING_CONFIG, SWING.params(), np.zeros((2, 2)), block=0)


def test_params_batch_equals_one_by_one(batch_runs):
    batched = batch_runs["params_batched"]
    for i, single in enumerate(batch_runs["params_single"]):
        assert_same(index(batched, i), single)
    assert len({tuple(np.round(np.asarray(q), 6)) for q in batched.final_q}) == 8
    # a torque limit in the batch is honoured per rollout
    u_max = np.asarray(batch_runs["varied"].u_max)
    assert np.all(np.asarray(batched.max_abs_torque) <= u_max + 1e-12)


# --------------------------------------------------------------------------- located grasps


@pytest.fixture(scope="module")
def swing_by_dt():
    """The swing-up's grasp at dt = 2, 1, 0.5 ms, and in step_end mode at 1 ms."""
    params = strong(SWING.params())
    out = {dt: jb.simulate(dataclasses.replace(SWING_CONFIG, dt=dt), params, np.zeros(2)) for dt in (2e-3, 1e-3, 5e-4)}
    out["step_end"] = jb.simulate(dataclasses.replace(SWING_CONFIG, event="step_end"), params, np.zeros(2))
    return out


def test_grasp_point_lies_on_the_guard(swing_by_dt):
    for dt in (2e-3, 1e-3, 5e-4):
        s = swing_by_dt[dt]
        assert int(s.strides) == 1
        height = member_height(0.0, s.grasp_points[0])
        assert abs(height + 0.01) < 1e-9, height  # capture_tol = 1 cm below the member


def test_grasp_state_is_consistent_with_the_grasp_point(swing_by_dt):
    """After the grasp the new handhold is the grasp point and, in the relabelled state, the free
    gripper (now the heavy link's) sits at the old handhold, the origin."""
    s = swing_by_dt[1e-3]
    _, free_gripper = elbow_and_gripper(s.final_q)
    np.testing.assert_allclose(np.asarray(s.grasp_points[0]) + free_gripper, np.zeros(2), atol=1e-12)
    assert float(s.stride_lengths[0]) == pytest.approx(float(np.linalg.norm(s.grasp_points[0])), rel=1e-14)


def test_grasp_time_converges_at_high_order(swing_by_dt):
    t = [float(swing_by_dt[dt].grasp_times[0]) for dt in (2e-3, 1e-3, 5e-4)]
    coarse, fine = abs(t[0] - t[1]), abs(t[1] - t[2])
    # RK4 with a third-order dense output and Hermite location: the error ratio per halving is
    # 2^4 = 16 for a fourth-order method and 2^3 = 8 for third order; > 8 rules out anything
    # lower (a first-order, step-end event would give ~2 and errors ~dt/2 = 5e-4 s).
    assert fine < 1e-8, (t, coarse, fine)
    assert coarse / fine > 8.0, (t, coarse, fine)


def test_step_end_mode_lands_within_one_step(swing_by_dt):
    located = float(swing_by_dt[1e-3].grasp_times[0])
    step_end = float(swing_by_dt["step_end"].grasp_times[0])
    assert located <= step_end <= located + DT
    assert abs(step_end / DT - round(step_end / DT)) < 1e-9  # on the time grid
    # at the end of the step the gripper is past the guard, not on it
    assert member_height(0.0, swing_by_dt["step_end"].grasp_points[0]) > -0.01


# --------------------------------------------------------------------------- outputs


@pytest.fixture(scope="module")
def traces(failures):
    """The swing-up traced every 10 steps (alone) and every 50 (inside the failure batch)."""
    config = dataclasses.replace(SWING_CONFIG, output="trace", decimate=10)
    nominal = len(FAILURE_CASES) - 1
    return {10: to_numpy(jb.simulate(config, strong(SWING.params()), np.zeros(2))), 50: index(failures, nominal)}


def test_trace_shapes_and_times(traces):
    n = int(round(SWING_CONFIG.duration / DT))
    for decimate, (summary, trace) in traces.items():
        samples = -(-n // decimate)
        assert trace.q.shape == (samples, 2) and trace.dq.shape == (samples, 2)
        assert trace.handhold.shape == (samples, 2)
        for field in ("t", "theta", "alpha", "tau", "support", "stride", "status"):
            assert getattr(trace, field).shape == (samples,), field
        grasp = float(summary.grasp_times[0])
        before = trace.status == 0
        # while running, sample k is at (k + 1) * decimate * dt
        k = np.arange(samples)[before]
        np.testing.assert_allclose(trace.t[before], (k + 1) * decimate * DT, atol=1e-12)
        np.testing.assert_allclose(trace.theta, trace.q[:, 0] + 0.5 * trace.q[:, 1], atol=1e-15)
        # after the grasp the rollout is frozen at the grasp: time, state, new handhold
        after = ~before
        assert after.any() and np.all(trace.status[after] == 1)
        np.testing.assert_allclose(trace.t[after], grasp, atol=1e-12)
        np.testing.assert_allclose(trace.q[after], np.broadcast_to(summary.final_q, trace.q[after].shape), atol=0)
        assert np.all(trace.support[after] == 1) and np.all(trace.stride[after] == 1)
        np.testing.assert_allclose(trace.handhold[after][0], summary.grasp_points[0], atol=1e-15)


def test_trace_decimation_samples_the_same_trajectory(traces):
    fine, coarse = traces[10][1], traces[50][1]
    # coarse sample j is at step 50 (j + 1), fine sample 5 j + 4 at step 10 (5 j + 5)
    for field in ("t", "q", "dq", "theta", "alpha", "tau", "status"):
        np.testing.assert_allclose(
            getattr(coarse, field), getattr(fine, field)[4::5], rtol=1e-12, atol=1e-12, err_msg=field
        )
    assert_same(traces[10][0], traces[50][0])


def test_trace_theta_synchronises_with_alpha(traces):
    """Unlimited feedback linearization makes x' = -lam2 x exactly, and e = theta - alpha obeys
    e' = -lam1 e + x. From rest (e0 = -pi/2, e0' = 0) with lam1 = lam2 = 5 this gives
    e(t) = (e0 + x0 t) exp(-5 t), x0 = 5 e0, up to the integration error."""
    trace = traces[10][1]
    running = trace.status == 0
    t = trace.t[running]
    assert t.max() > 2.0
    # alpha is the seed's oscillator alpha(t) = pi/2 cos(3 t) (alpha0 = pi/2, nu0 = 0)
    np.testing.assert_allclose(trace.alpha[running], math.pi / 2 * np.cos(3.0 * t), atol=1e-12)
    e0 = -math.pi / 2
    want = (e0 + 5.0 * e0 * t) * np.exp(-5.0 * t)
    np.testing.assert_allclose(trace.theta[running] - trace.alpha[running], want, atol=1e-6)


def test_summary_memory_is_independent_of_the_horizon(swing_by_dt):
    """Same output shapes for 0.5 s and 50 s; same compiled memory for 1250, 2500 and 5000 steps.

    The memory figures come from the executables the ``swing_by_dt`` runs already compiled (the
    three step sizes give those three horizons), so this test compiles nothing itself.
    """
    params, q0 = strong(SWING.params()), jnp.zeros(2)

    def shapes(duration, output="summary"):
        config = dataclasses.replace(SWING_CONFIG, duration=duration, output=output)
        return jax.eval_shape(lambda p, q: jb.rollout(config, p, q), params, q0)

    short, long = shapes(0.5), shapes(50.0)
    assert jax.tree.structure(short) == jax.tree.structure(long)
    assert jax.tree.leaves(short) == jax.tree.leaves(long)
    # whereas a trace grows with the horizon
    assert shapes(0.5, "trace")[1].q.shape == (50, 2)
    assert shapes(50.0, "trace")[1].q.shape == (5000, 2)

    memory = {}
    for dt in (2e-3, 1e-3, 5e-4):
        config = dataclasses.replace(SWING_CONFIG, dt=dt)
        compiled = rollout_module._compiled(config, False, False).lower(params, q0, q0).compile()
        stats = compiled.memory_analysis()
        memory[config.n_steps] = (stats.output_size_in_bytes, stats.temp_size_in_bytes)
    assert sorted(memory) == [1250, 2500, 5000]
    assert len(set(memory.values())) == 1, memory


# --------------------------------------------------------------------------- failures

FAILURE_CASES = [
    # name, q0, world, controller gains, oscillator alpha0
    ("elbow_above_member", (2.5, 0.0), jb.Member(), 5.0, math.pi / 2),
    ("steep_descent_elbow", (0.0, 0.0), jb.Member(slope=-1.2), 5.0, math.pi / 2),
    ("short_of_min_stride", (0.0, 0.0), jb.Member(slope=-0.3, min_stride=0.8), 5.0, math.pi / 2),
    ("huge_gains", (0.0, 0.0), jb.Member(), 1e6, math.pi / 2),
    ("too_small_swing", (0.0, 0.0), jb.Member(), 5.0, 0.3),
    ("nominal", (0.0, 0.0), jb.Member(), 5.0, math.pi / 2),  # the swing-up, for the trace tests
]


@pytest.fixture(scope="module")
def failures():
    params = stack(
        [
            dataclasses.replace(
                SWING.params(),
                world=world,
                controller=jb.FeedbackLinearization(gain, gain),
                oscillator=jb.oscillator(alpha0, 0.0, 3.0),
            )
            for _, _, world, gain, alpha0 in FAILURE_CASES
        ]
    )
    q0 = np.array([case[1] for case in FAILURE_CASES])
    config = dataclasses.replace(SWING_CONFIG, output="trace", decimate=50)
    summary, trace = jb.simulate(config, params, q0, params_batched=True)
    return to_numpy(summary), to_numpy(trace)


def test_failures_are_recorded_with_their_reason(failures):
    summary, _ = failures
    names = [jb.FAILURES[int(k)] for k in summary.failure]
    assert names == ["elbow_strike", "elbow_strike", "gripper_strike", "non_finite", "timeout", "none"]
    assert summary.success.tolist() == [False] * 5 + [True]
    np.testing.assert_array_equal(summary.strides[:5], 0)
    assert np.all(np.isnan(summary.grasp_times[:5]))
    # the elbow above the member at t = 0 fails at the end of the first step, state untouched
    assert summary.end_time[0] == pytest.approx(DT)
    np.testing.assert_array_equal(summary.final_q[0], FAILURE_CASES[0][1])
    np.testing.assert_array_equal(summary.final_dq[0], 0.0)
    assert np.all(summary.end_time[1:4] < SWING_CONFIG.duration - 0.1)
    assert summary.end_time[4] == pytest.approx(SWING_CONFIG.duration)
    # the frozen state is the last finite one
    assert np.all(np.isfinite(summary.final_q)) and np.all(np.isfinite(summary.final_dq))


def test_strikes_happen_at_the_member(failures):
    """The state frozen one step before a strike has the striking point just below the member."""
    summary, _ = failures
    elbow, gripper = elbow_and_gripper(summary.final_q)
    slopes = [case[2].slope for case in FAILURE_CASES]
    h_elbow = member_height(slopes[1], elbow[1])
    h_gripper = member_height(slopes[2], gripper[2])
    assert -0.02 < h_elbow <= 0.0, h_elbow
    assert -0.02 < h_gripper <= 0.0, h_gripper
    # the gripper struck ahead of the handhold but short of the 0.8 m minimum stride
    along = np.array([math.cos(slopes[2]), math.sin(slopes[2])]) @ gripper[2]
    assert 0.0 < along < 0.8


def test_failed_rollouts_freeze(failures):
    summary, trace = failures
    for i in range(4):  # the four that fail before the horizon (trace leaves: batch, time, ...)
        after = trace.status[i] == 2
        assert after.any()
        assert np.all(after[np.argmax(after) :])  # once failed, always failed
        np.testing.assert_array_equal(trace.q[i][after], np.broadcast_to(summary.final_q[i], trace.q[i][after].shape))
        np.testing.assert_array_equal(
            trace.dq[i][after], np.broadcast_to(summary.final_dq[i], trace.dq[i][after].shape)
        )
        np.testing.assert_allclose(trace.t[i][after], summary.end_time[i] - DT, atol=1e-12)  # last good state
    assert np.all(trace.status[4] == 0)  # the timeout runs to the horizon


# --------------------------------------------------------------------------- ladder


def test_ladder_grasps_within_the_capture_radius_of_the_next_rung():
    spacings = (0.6, 0.65)  # the swing-up's gripper passes 0.6 m out, not 0.65 m
    params = stack(
        [
            dataclasses.replace(SWING.params(), world=jb.ladder(spacing, rungs=3, capture_radius=0.03))
            for spacing in spacings
        ]
    )
    s = to_numpy(jb.simulate(SWING_CONFIG, params, np.zeros((2, 2)), params_batched=True))
    assert s.strides.tolist() == [1, 0]
    gap = np.linalg.norm(s.grasp_points[0, 0] - np.array([0.6, 0.0]))
    assert abs(gap - 0.03) < 1e-9, gap  # on the capture circle: the guard is located there
    assert jb.FAILURES[int(s.failure[1])] == "timeout"


# --------------------------------------------------------------------------- climbs: precision, swaps, impacts

RUNS = ("swing-up-fl", 3.5)  # the swing-up, and climb-fl at its own omega (3.5 rad/s)


@pytest.fixture(scope="module")
def climbs(climb_fl_runs):
    """``climbs(impact, swap, dtype)``: the swing-up and the climb under the climb's config
    (batched with the other omegas of climb-fl, shared with test_scenarios), each variant run on
    first use."""
    assert float(CLIMB.oscillator.omega[0]) == 3.5
    return climb_fl_runs


@pytest.mark.slow
def test_float32_agrees_with_float64_on_grasp_times(climbs):
    f64, f32 = climbs(), climbs(dtype="float32")
    swing, climb = RUNS
    assert f64[climb].grasp_times.dtype == np.float64 and f32[climb].grasp_times.dtype == np.float32
    assert int(f64[climb].strides) == int(f32[climb].strides) == 6
    # float32 rounds each of the ~6000 RK4 steps at ~6e-8 relative; accumulated as a random
    # walk this is ~1e-5 of the state, i.e. ~1e-5 s on a grasp crossed at O(1) m/s, and the
    # impacts pass it on from stride to stride. 1e-4 s is a tenth of a step.
    np.testing.assert_allclose(f32[swing].grasp_times[0], f64[swing].grasp_times[0], atol=1e-4)
    np.testing.assert_allclose(f32[climb].grasp_times, f64[climb].grasp_times, atol=1e-4)


def test_climb_grasps_lie_on_the_sloped_guard(climbs):
    s = climbs()[3.5]
    height = member_height(0.1, s.grasp_points)
    np.testing.assert_allclose(height, -0.01, atol=1e-9)
    # each stride starts where the last ended: the lengths chain the grasp points
    points = np.concatenate([np.zeros((1, 2)), s.grasp_points])
    np.testing.assert_allclose(s.stride_lengths, np.linalg.norm(np.diff(points, axis=0), axis=1), rtol=1e-12)
    assert float(s.climb) == pytest.approx(float(s.grasp_points[-1, 1]), abs=1e-15)


@pytest.mark.slow
def test_relabel_and_physical_swaps_differ(climbs):
    for run in RUNS:
        physical, relabel = climbs()[run], climbs(swap="relabel")[run]
        # identical until the first swap
        np.testing.assert_array_equal(relabel.grasp_times[0], physical.grasp_times[0])
        np.testing.assert_array_equal(relabel.grasp_points[0], physical.grasp_points[0])
        assert not np.allclose(relabel.final_q, physical.final_q, atol=1e-3)
    # then keeping the start's link parameters on every swing changes the climb
    physical, relabel = climbs()[3.5], climbs(swap="relabel")[3.5]
    assert (
        int(relabel.strides) != int(physical.strides)
        or np.nanmax(np.abs(relabel.grasp_times - physical.grasp_times)) > 1e-3
    )


@pytest.mark.slow
def test_arrest_impact_stops_the_robot(climbs):
    for run in RUNS:  # identical until the first impact
        np.testing.assert_array_equal(climbs(impact="arrest")[run].grasp_times[0], climbs()[run].grasp_times[0])
    plastic, arrest = climbs()[3.5], climbs(impact="arrest")[3.5]
    # both succeed, so both are frozen just after their last grasp: arrest leaves no velocity,
    # the plastic impact does
    assert bool(plastic.success) and bool(arrest.success)
    np.testing.assert_array_equal(arrest.final_dq, 0.0)
    assert np.max(np.abs(plastic.final_dq)) > 0.1
    # and the next swing starts from rest, so the second stride differs
    assert abs(float(arrest.grasp_times[1]) - float(plastic.grasp_times[1])) > 1e-3


def test_resets_at_each_grasp_in_a_traced_climb():
    """Two climb-fl strides traced: at each located grasp the support swaps, the handhold jumps to
    the grasp point and the oscillator restarts its clock at the grasp time (seed eq. 2)."""
    config = dataclasses.replace(CLIMB.config, duration=3.6, target_strides=2, output="trace", decimate=10)
    summary, trace = to_numpy(jb.simulate(config, strong(CLIMB.params()), np.zeros(2)))
    assert int(summary.strides) == 2 and bool(summary.success)
    t1, t2 = summary.grasp_times
    stride = np.searchsorted([t1, t2], trace.t, side="right")  # 0, 1, 2 by the grasp times
    np.testing.assert_array_equal(trace.stride, stride)
    np.testing.assert_array_equal(trace.support, stride % 2)
    expected_handhold = np.concatenate([np.zeros((1, 2)), summary.grasp_points])[stride]
    np.testing.assert_allclose(trace.handhold, expected_handhold, atol=1e-15)
    alpha0, nu0, omega = -1.8, 1.3, 3.5
    clock = trace.t - np.array([0.0, t1, t2])[stride]
    want = alpha0 * np.cos(omega * clock) + nu0 / omega * np.sin(omega * clock)
    np.testing.assert_allclose(trace.alpha, want, atol=1e-12)
    assert (stride == 1).sum() > 50  # the second stride is really sampled


# --------------------------------------------------------------------------- target dynamics


def test_target_dynamics_swings_to_the_mirror_point_and_never_grasps():
    """Seed ref. [15]: the target dynamics admit the robot's own state, theta'' = -w^2 theta from
    rest at theta0, so theta(t) = theta0 cos(w t): the gripper's polar angle reaches -theta0 (the
    mirror point) and it never grasps; from the straight-down rest (the swing-up-td scenario) the
    robot never moves at all."""
    td = jb.scenario("swing-up-td")
    q0 = np.array([[-0.6, 0.0], td.q0])
    theta0, omega = -0.6, 3.0
    config = dataclasses.replace(td.config, output="trace", decimate=5)
    summary, trace = to_numpy(jb.simulate(config, td.params(), q0))
    assert summary.strides.tolist() == [0, 0]
    assert [jb.FAILURES[int(k)] for k in summary.failure] == ["timeout", "timeout"]
    # from rest straight down: alpha = 0, the robot stays put with no torque
    np.testing.assert_allclose(trace.q[1], 0.0, atol=1e-12)
    assert float(summary.max_abs_torque[1]) < 1e-9
    # from theta0 = -0.6: theta follows theta0 cos(w t)
    t, theta = trace.t[0], trace.theta[0]
    np.testing.assert_allclose(theta, theta0 * np.cos(omega * t), atol=1e-6)
    # the first swing's samples (every 5 ms) bracket the mirror point at t = pi / omega
    first_swing = t < 2 * math.pi / omega * 0.75
    k = np.argmax(np.where(first_swing, theta, -np.inf))
    assert t[k] == pytest.approx(math.pi / omega, abs=5 * DT)
    assert -theta0 - 1e-4 < theta[k] <= -theta0 + 1e-6  # 0.6 (1 - cos(3 * 2.5 ms)) < 1e-4
    # the gripper never enters the capture band (1 cm below the member)
    _, gripper = elbow_and_gripper(trace.q[0])
    assert member_height(0.0, gripper).max() < -0.01


@pytest.mark.slow
def test_sensing_delay_of_the_buffers_full_length_acts():
    """A delay of exactly ``max_delay_steps`` must read the oldest sample, not the newest."""
    sc = jb.scenario("swing-up-fl")
    delays = jnp.array([3, 0], jnp.int32)
    keys = jnp.stack([jax.random.PRNGKey(0)] * 2)
    batch = jax.tree.map(lambda x: jnp.stack([jnp.asarray(x)] * 2), sc.params())
    batch = dataclasses.replace(
        batch,
        disturbance=jb.Disturbance(
            key=keys,
            q_std=jnp.zeros(2),
            dq_std=jnp.zeros(2),
            tau_std=jnp.zeros(2),
            delay_steps=delays,
            impulse_time=jnp.full(2, jnp.inf),
            impulse_dq=jnp.zeros((2, 2)),
        ),
    )
    q0 = jnp.zeros((2, 2))
    short = dataclasses.replace(sc.config, duration=0.3, max_delay_steps=3)
    roomy = dataclasses.replace(short, max_delay_steps=10)
    tight = jb.simulate(short, batch, q0, params_batched=True)
    wide = jb.simulate(roomy, batch, q0, params_batched=True)
    np.testing.assert_array_equal(np.asarray(tight.final_q), np.asarray(wide.final_q))
    assert not np.allclose(np.asarray(tight.final_q[0]), np.asarray(tight.final_q[1]))


def _forward_swings(rate, threshold):
    """Forward swings in a sequence of theta rates: starts of increase, with hysteresis; and the
    index of the rate at which each began."""
    count, forward, starts = 0, False, []
    for i, r in enumerate(rate):
        if r > threshold and not forward:
            count, forward = count + 1, True
            starts.append(i)
        elif r < -threshold:
            forward = False
    return count, starts


def _stride_rates(summary, trace, i):
    """Times and theta rates (rad/s) of stride ``i`` where the swing rule reads them, offline from
    a step-by-step (decimate=1) trace: its step ends (the first sample of a stride i >= 1 is the
    post-impact state at the grasp, not a step end) and, for a stride that ended in a grasp, the
    pre-impact rate at the grasp time, extrapolated by the parabola through the last three step
    ends (error O(dt^3), below 1e-5 rad/s here)."""
    rate = trace.dq[:, 0] + 0.5 * trace.dq[:, 1]
    rows = np.flatnonzero((trace.stride == i) & (trace.status == 0))[(1 if i else 0) :]
    t, r = trace.t[rows], rate[rows]
    if i < int(summary.strides):
        t_hit = float(summary.grasp_times[i])
        t, r = np.append(t, t_hit), np.append(r, np.polyval(np.polyfit(t[-3:], r[-3:], 2), t_hit))
    return t, r


def _offline_swings(summary, trace):
    """Forward swings of each stride made, counted offline (see ``_stride_rates``)."""
    return [_forward_swings(_stride_rates(summary, trace, i)[1], SWING_RATE)[0] for i in range(int(summary.strides))]


@pytest.mark.slow
def test_swings_counted_per_stride_and_limited():
    """Each stride's forward swings, counted offline from a step-by-step trace of climb-fl, match
    ``Summary.swings``; with ``max_swings=1`` climb-fl's two-swing swing-up fails as
    ``multi_swing`` when its second forward swing begins, having made no stride."""
    config = jb.SimConfig(dt=DT, duration=4.0, target_strides=3, output="trace", decimate=1)
    summary, trace = to_numpy(jb.simulate(config, CLIMB.params(), jnp.asarray(CLIMB.q0)))
    k = int(summary.strides)
    assert k >= 2
    counts = _offline_swings(summary, trace)
    np.testing.assert_array_equal(summary.swings[:k], counts)
    assert counts[0] == 2 and counts[1] == 1  # a pumped swing-up, then single-swing strides

    limited = jb.simulate(dataclasses.replace(config, max_swings=1), CLIMB.params(), jnp.asarray(CLIMB.q0))[0]
    assert int(limited.strides) == 0 and jb.FAILURES[int(limited.failure)] == "multi_swing"
    t, rate = _stride_rates(summary, trace, 0)
    second = _forward_swings(rate, SWING_RATE)[1][1]
    assert float(limited.end_time) == pytest.approx(float(t[second]), abs=1e-9)
    with pytest.raises(jb.InputError, match="max_swings"):
        jb.SimConfig(max_swings=0).validate()


# a tuned climb-fl command once reported "swings": [1, 1, 1, 2, 1] with success
# under --max-swings=1. Its fourth stride grasps at the turn-around of a back-swing, so the
# gripper's rate at the grasp is within a few hundredths of a rad/s of SWING_RATE.
TUNED = [
    "climb-fl",
    "--slope=0.4",
    "--umax=5",
    "--strides=5",
    "--duration=10",
    "--dt=0.004",
    "--q0=0,0",
    "--max-swings=1",
    "--lam1=3.6928706",
    "--lam2=15.544486",
    "--alpha0=-1.7492629,-2.8286219,2.6265843,-0.7701092,-0.7880502",
    "--nu0=-3.7597494,6.68289,5.2760277,-6.1387167,-5.3079515",
    "--omega=2.1603262,1.5555804,1.7231138,4.0236006,2.0765738",
]


def _tuned():
    from jaxbrach import cli

    return cli.run_scenario(TUNED)


@pytest.mark.slow
def test_swing_count_and_single_swing_rule_agree_at_a_grasp():
    """A tuned command, as the CLI runs it (float32): the recorded counts obey the limit."""
    sc = _tuned()
    s = jb.simulate(sc.config, jb.cast(sc.params(), jnp.float32), jnp.asarray(sc.q0, jnp.float32))
    k = int(s.strides)
    assert not (bool(s.success) and np.max(np.asarray(s.swings[:k])) > 1), s.swings
    # the step-end rate of its fourth stride's grasp step began a second forward swing, but the
    # rate at the grasp itself had not yet reached SWING_RATE: the grasp stands, one swing
    assert bool(s.success) and np.asarray(s.swings).tolist() == [1, 1, 1, 1, 1]


@pytest.mark.slow
@pytest.mark.parametrize("dt", [4e-3, 2e-3, 1e-3, 1.18e-3])
def test_swing_rule_at_a_grasp_across_step_sizes(dt):
    """The tuned command at several step sizes (float64), traced step by step: the counts match an
    offline count that reads the rate at each grasp; a success has no stride beyond max_swings;
    a ``multi_swing`` failure happens where the offline count first exceeds it. The fourth
    stride's grasp is marginal (a graze at a turn-around): at 2 ms the gripper misses it and the
    next forward swing fails the rollout; at 1.18 ms the second forward swing begins inside the
    grasp step, before the grasp, so the grasp is refused and the rollout fails at the grasp time
    that the unlimited rollout records."""
    sc = _tuned()
    params, q0 = strong(sc.params()), jnp.asarray(sc.q0)
    config = dataclasses.replace(sc.config, dt=dt, output="trace", decimate=1)
    summary, trace = to_numpy(jb.simulate(config, params, q0))
    free, free_trace = to_numpy(jb.simulate(dataclasses.replace(config, max_swings=None), params, q0))
    for s, tr in ((summary, trace), (free, free_trace)):
        np.testing.assert_array_equal(s.swings[: int(s.strides)], _offline_swings(s, tr))
    if bool(summary.success):
        assert np.all(summary.swings <= 1)
        assert_same(summary, free)  # the limit never bit
        return
    assert jb.FAILURES[int(summary.failure)] == "multi_swing"
    k = int(summary.strides)
    # the unlimited rollout, identical up to the failure, makes the failing stride's second
    # forward swing begin exactly at the limited one's end time (a step end or the grasp)
    np.testing.assert_array_equal(summary.grasp_times[:k], free.grasp_times[:k])
    t, rate = _stride_rates(free, free_trace, k)
    count, starts = _forward_swings(rate, SWING_RATE)
    assert count >= 2
    assert float(summary.end_time) == pytest.approx(float(t[starts[1]]), abs=1e-12)
    vetoed = int(free.strides) > k and float(free.grasp_times[k]) == float(summary.end_time)
    assert vetoed == (dt == 1.18e-3)


@settings(max_examples=60)
@given(st.lists(st.floats(-2.0, 2.0, allow_subnormal=False), min_size=4, max_size=4))
def test_hermite_peak_is_the_interpolants_maximum(coeffs):
    """The closed-form interior maximum equals the maximum of the cubic sampled densely."""
    from jaxbrach.physics.integrate import hermite, hermite_peak

    g0, g1, d0, d1 = coeffs
    theta, value = (float(x) for x in hermite_peak(*map(jnp.float64, coeffs)))
    grid = np.linspace(0.0, 1.0, 20001)
    sampled = np.asarray(hermite(g0, g1, d0, d1, grid)[0])
    if d0 > 0 and d1 < 0:
        assert 0.0 <= theta <= 1.0
        assert value == pytest.approx(sampled.max(), abs=1e-7)
    else:
        assert value == -np.inf


@functools.cache
def _peak_gradients():
    """Reverse- and forward-mode gradients of the Hermite peak read as the rollout's grasp margin
    reads it (the peak where there is one, nothing where there is none), compiled once."""
    from jaxbrach.physics.integrate import hermite_peak

    def used(x):
        _, value = hermite_peak(*x)
        return jnp.where(jnp.isfinite(value), value, 0.0)

    return jax.jit(jax.grad(used)), jax.jit(jax.jacfwd(used))


@settings(max_examples=60)
@given(st.lists(st.floats(-2.0, 2.0).filter(lambda v: v == 0.0 or abs(v) >= 1e-9), min_size=4, max_size=4))
def test_hermite_peak_reverse_mode_is_forward_mode(coeffs):
    """The peak's reverse-mode gradient is finite and equals forward mode's, also where the cubic
    has no interior maximum (the unused path once met sqrt's infinite slope at 0, and reverse
    mode's zero became 0 * inf = nan). Guards and rates at the scale of a step (0 or at least
    1e-9 m, m/s): below it, squares underflow and any slope is 0 / 0."""
    reverse, forward = _peak_gradients()
    x = jnp.asarray(coeffs, jnp.float64)
    r, f = np.asarray(reverse(x)), np.asarray(forward(x))
    assert np.all(np.isfinite(r))
    np.testing.assert_allclose(r, f, rtol=1e-9, atol=1e-12)


def test_hermite_peak_reverse_mode_without_a_peak():
    """A case the property above may not draw: no interior maximum (the guard rises at both ends
    of the step) and the derivative's discriminant negative, where the peak is -inf."""
    from jaxbrach.physics.integrate import hermite_peak

    x = jnp.asarray([-0.5, -0.1, 1.0, 1.0], jnp.float64)  # rises at both ends; b^2 - 4ac < 0
    assert float(hermite_peak(*x)[1]) == -np.inf
    np.testing.assert_array_equal(np.asarray(_peak_gradients()[0](x)), 0.0)


def test_double_crossing_inside_a_step_is_located_at_the_first_root():
    """A guard negative at both ends of the step but crossed twice inside it (here the quadratic
    -(t - 0.3)(t - 0.7), which the cubic Hermite reproduces exactly): the crossing found is the
    first root, in the peak's bracket; gradients follow the implicit function theorem."""
    from jaxbrach.physics.integrate import hermite_peak, locate_crossing

    def root(shift):
        g0 = g1 = -0.21 - shift  # g(t) = -(t - 0.3)(t - 0.7) - shift
        theta, peak = hermite_peak(g0, g1, 1.0, -1.0)
        return locate_crossing(g0, g1, 1.0, -1.0, peak >= 0, peak=(peak >= 0, theta, peak))

    assert float(root(0.0)) == pytest.approx(0.3, abs=1e-12)
    # d root / d shift = 1 / g'(root) = 1 / (1 - 2 root) at the first root
    assert float(jax.grad(root)(0.0)) == pytest.approx(1.0 / (1.0 - 0.6), rel=1e-9)
