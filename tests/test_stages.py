"""The rollout step's stages, each alone (float64): integrate, detect, account, record.

``jaxbrach.step`` is ``record(account(reset(detect(integrate(...)))))``; here each stage
is fed hand-made inputs and checked against what it must do, independently of the others.
"""

import dataclasses

import jax.numpy as jnp
import numpy as np

import jaxbrach as jb
from jaxbrach.control.oscillator import stride_setting
from jaxbrach.sim import stages as ro  # unit tests of single stages: each stage is internal to the step

SC = jb.scenario("climb-fl")
CONFIG = dataclasses.replace(SC.config, max_swings=1)
PARAMS = dataclasses.replace(SC.params(), world=jb.Member(slope=0.0))


def _state(q, dq, **changes):
    return ro.initial_state(CONFIG, PARAMS, jnp.asarray(q, float), jnp.asarray(dq, float))._replace(**changes)


def test_integrate_is_one_rk4_step_of_forward_dynamics():
    # a model-free law with a negligible gain: the torque is ~0, so the step is RK4 of the passive plant
    robot = jb.paper_robot(tail=jb.Link(0.6, 0.0015, 0.5, 0.5))
    for rb, q0 in ((jb.paper_robot(), [0.3, -0.4]), (robot, [0.3, -0.4, 0.2])):
        params = dataclasses.replace(
            PARAMS, robot=rb, controller=jb.SlidingMode(lam1=1.0, k0=1e-300, c2=1e-300, eps=1.0)
        )
        s = ro.initial_state(CONFIG, params, jnp.asarray(q0, float), jnp.asarray(np.linspace(0.5, -0.5, len(q0))))
        it = ro.integrate(CONFIG, params, s, ro._chain(rb, s.support, CONFIG))

        def f(y):
            n = len(q0)
            tau = 0.0 if n == 2 else jnp.zeros(2)
            return jnp.concatenate([y[n:], jb.forward_dynamics(rb, y[:n], y[n:], tau)])

        y, h = jnp.concatenate([s.q, s.dq]), CONFIG.dt
        k1 = f(y)
        k2 = f(y + 0.5 * h * k1)
        k3 = f(y + 0.5 * h * k2)
        k4 = f(y + h * k3)
        want = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        np.testing.assert_allclose(jnp.concatenate([it.q1, it.dq1]), want, rtol=1e-12, atol=1e-14)


def _integrated(q1, dq1):
    zero = jnp.zeros(2)
    return ro.Integrated(
        h=jnp.asarray(CONFIG.dt),
        y0=(zero, zero),
        ks=((zero, zero),) * 4,
        taus=(jnp.zeros(()),) * 4,
        q1=jnp.asarray(q1, float),
        dq1=jnp.asarray(dq1, float),
        history=jnp.zeros((0, 4)),
        mode=jnp.zeros((), jnp.int32),
    )


def test_detect_grasps_a_gripper_arriving_from_below():
    # q1 puts the gripper on the level member 0.866 m ahead (in the 1 cm capture band), arriving
    # from just below it (the guard was -5 mm at the step's start)
    s = _state([0.0, 0.0], [0.0, 0.0], guard=jnp.array([-0.005, 1.0]))
    c = ro._chain(PARAMS.robot, 0, CONFIG)
    it = _integrated([np.pi / 3, np.pi / 3], [1.0, 1.0])
    det = ro.detect(CONFIG, PARAMS, s, c, it)
    assert bool(det.grasp) and bool(det.valid) and not any(bool(x) for x in det.strikes[:2])
    np.testing.assert_allclose(det.g1, 0.01, atol=1e-12)  # on the member: the guard is the capture band
    # the same end state without a running rollout, or already above the band at the start, does not grasp
    assert not bool(ro.detect(CONFIG, PARAMS, s._replace(status=jnp.asarray(ro.FAILED)), c, it).grasp)
    assert not bool(ro.detect(CONFIG, PARAMS, s._replace(guard=jnp.array([0.002, 1.0])), c, it).grasp)


def _detected(**changes):
    base = dict(
        g0=jnp.asarray(-0.1),
        g1=jnp.asarray(-0.1),
        dg0=jnp.asarray(0.0),
        dg1=jnp.asarray(0.0),
        valid=jnp.asarray(True),
        strikes=(jnp.asarray(False), jnp.asarray(False), ()),
        margin=jnp.asarray(-0.1),
        running=jnp.asarray(True),
        finite=jnp.asarray(True),
        peak_frac=jnp.asarray(1.0),
        guard_peak=jnp.asarray(-jnp.inf),
        graze=jnp.asarray(False),
        grasp=jnp.asarray(False),
    )
    return ro.Detected(**(base | changes))


def _reset_values(rate_hit=0.0):
    return ro.Reset(
        frac=jnp.asarray(0.5),
        t_hit=jnp.asarray(0.0105),
        grip_hit=jnp.array([0.8, 0.0]),
        q_post=jnp.array([1.0, -1.0]),
        dq_post=jnp.array([0.5, -0.5]),
        setting_post=stride_setting(PARAMS.oscillator, 1),
        guard_post=jnp.array([-0.2, 0.0]),
        rate_hit=jnp.asarray(rate_hit),
    )


def test_account_strike_severity_and_the_single_swing_rule():
    s = _state([0.1, 0.2], [0.0, 0.0])
    it = _integrated([0.1, 0.2], [0.0, 0.0])
    acc = ro.account(CONFIG, s, it, _detected(strikes=(jnp.asarray(True), jnp.asarray(True), ())), _reset_values())
    assert bool(acc.failed) and int(acc.failure) == ro.ELBOW_STRIKE  # the more severe of the two strikes
    acc = ro.account(
        CONFIG,
        s,
        it,
        _detected(finite=jnp.asarray(False), strikes=(jnp.asarray(True), jnp.asarray(False), ())),
        _reset_values(),
    )
    assert int(acc.failure) == ro.NON_FINITE
    # a grasp reached while a second forward swing begins is refused as multi_swing
    second = s._replace(swings=jnp.asarray(1, jnp.int32), forward=jnp.asarray(False))
    acc = ro.account(CONFIG, second, it, _detected(grasp=jnp.asarray(True)), _reset_values(rate_hit=1.0))
    assert not bool(acc.grasp) and bool(acc.failed) and int(acc.failure) == ro.MULTI_SWING and int(acc.swings) == 2
    acc = ro.account(
        CONFIG,
        s._replace(swings=jnp.asarray(1, jnp.int32), forward=jnp.asarray(True)),
        it,
        _detected(grasp=jnp.asarray(True)),
        _reset_values(rate_hit=1.0),
    )
    assert bool(acc.grasp) and not bool(acc.failed)  # still the first forward swing: the grasp stands


def test_record_freezes_a_failure_and_applies_a_grasp():
    s = _state([0.1, 0.2], [0.3, 0.4])
    it = _integrated([0.11, 0.21], [0.31, 0.41])
    rs = _reset_values()
    failed = ro.account(CONFIG, s, it, _detected(strikes=(jnp.asarray(True), jnp.asarray(False), ())), rs)
    out = ro.record(CONFIG, s, it, _detected(), rs, failed)
    np.testing.assert_array_equal(out.q, s.q)  # frozen at the last good state
    assert int(out.step) == int(s.step) and int(out.status) == ro.FAILED and int(out.failure) == ro.ELBOW_STRIKE
    grasped = ro.account(CONFIG, s, it, _detected(grasp=jnp.asarray(True)), rs)
    out = ro.record(CONFIG, s, it, _detected(grasp=jnp.asarray(True)), rs, grasped)
    np.testing.assert_array_equal(out.q, rs.q_post)
    assert int(out.support) == 1 and int(out.stride) == 1 and int(out.step) == int(s.step) + 1
    np.testing.assert_allclose(out.handhold, s.handhold + rs.grip_hit)
    np.testing.assert_allclose(out.lag, 0.5 * CONFIG.dt)  # the grasp was half-way through the step
    np.testing.assert_allclose(out.grasp_times[0], 0.0105)
    advanced = ro.account(CONFIG, s, it, _detected(), rs)
    out = ro.record(CONFIG, s, it, _detected(), rs, advanced)
    np.testing.assert_array_equal(out.q, it.q1)
    assert int(out.step) == int(s.step) + 1 and int(out.status) == ro.RUNNING
