"""Rollouts of the robot with a tail (float64): the hybrid step, the tail law, the tail strike.

Independent checks: a free rotor for a tail must leave the two-link rollout unchanged (grasps,
impacts and all); with the tail motor driven, the elbow's feedback linearization must still make
``theta = theta1 + theta2/2`` follow the oscillator exactly (it compensates the tail's torque);
a tail tip above the member is a strike.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxbrach as jb

TAIL = jb.Link(mass=0.6, inertia=0.012, length=0.4, com=0.25)
LAW = jb.tail_law(amplitude=[0.8, 0.6], phase=[0.3, -0.4], offset=[0.2, -0.1], kp=15.0, kd=1.5)


def _tailed(params, tail=TAIL, law=LAW, **robot_changes):
    robot = dataclasses.replace(jb.paper_robot(tail=tail), **robot_changes)
    return dataclasses.replace(params, robot=robot, tail_controller=law, tail_u_max=5.0)


@pytest.mark.slow
def test_a_free_rotor_tail_leaves_the_two_link_rollout_unchanged():
    # a massless tail is a rotor at the elbow; without torque or friction it does not act on the
    # arm, in flight or in the impact (tests/test_tail.py), so the hybrid rollout is the seed's
    sc = jb.scenario("climb-fl")
    rotor = jb.Link(mass=0.0, inertia=1e-3, length=0.3, com=0.15)
    params = _tailed(sc.params(), tail=rotor, law=None, tail_viscous=0.0, tail_coulomb=0.0)
    two = jb.simulate(sc.config, sc.params(), np.array(sc.q0))
    got = jb.simulate(sc.config, params, np.array(list(sc.q0) + [0.0]))
    assert int(two.strides) == int(got.strides) == 6
    np.testing.assert_allclose(got.grasp_times, two.grasp_times, rtol=0, atol=1e-10)
    np.testing.assert_allclose(got.grasp_points, two.grasp_points, rtol=0, atol=1e-10)
    np.testing.assert_allclose(got.final_q[:2], two.final_q, atol=1e-8)
    np.testing.assert_allclose(got.max_abs_torque, [float(two.max_abs_torque), 0.0])


def test_the_sampled_data_controller_acts_on_a_tailed_robot_as_on_the_two_link_one():
    # a massless tail without torque or friction is a free rotor (above): under the same
    # deterministic disturbance (delay, actuator response, elbow pulses, a velocity impulse; no
    # noise, whose draws differ in size) the tailed rollout must be the two-link one
    sc = jb.scenario("climb-fl")
    config = dataclasses.replace(sc.config, duration=1.0, max_delay_steps=8)
    pulses = jb.Pulses(center=jnp.array([0.3, 0.6]), width=jnp.array([0.05, 0.08]), amplitude=jnp.array([1.5, -2.0]))
    d = jb.Disturbance(
        jax.random.PRNGKey(0),
        delay_steps=6,
        response=0.6,
        pulses=pulses,
        impulse_time=0.45,
        impulse_dq=jnp.array([0.3, -0.5]),
    )
    rotor = jb.Link(mass=0.0, inertia=1e-3, length=0.3, com=0.15)
    tailed = _tailed(sc.params(), tail=rotor, law=None, tail_viscous=0.0, tail_coulomb=0.0)
    two = jb.simulate(config, dataclasses.replace(sc.params(), disturbance=d), np.array(sc.q0))
    got = jb.simulate(config, dataclasses.replace(tailed, disturbance=d), np.array(list(sc.q0) + [0.0]))
    undisturbed = jb.simulate(config, sc.params(), np.array(sc.q0))
    assert np.max(np.abs(np.asarray(two.final_q) - np.asarray(undisturbed.final_q))) > 0.05  # it acts
    np.testing.assert_allclose(got.final_q[:2], two.final_q, atol=1e-8)
    np.testing.assert_allclose(got.final_dq[:2], two.final_dq, atol=1e-7)
    np.testing.assert_allclose(got.max_abs_torque, [float(two.max_abs_torque), 0.0], atol=1e-9)


def test_feedback_linearization_compensates_the_tail_torque():
    # started on the oscillator (theta = alpha, theta' = alpha'), x' = -lam2 x keeps theta on it
    # whatever the tail does, if and only if the elbow law inverts the tailed model correctly
    sc = jb.scenario("swing-up-fl")
    q0 = np.array([0.1, 0.4, 0.0])
    theta0 = q0[0] + 0.5 * q0[1]
    params = _tailed(dataclasses.replace(sc.params(), oscillator=jb.oscillator(theta0, 0.0, 3.0)))
    config = dataclasses.replace(sc.config, duration=1.2, output="trace", decimate=5)
    summary, trace = jb.simulate(config, params, q0)
    assert int(summary.strides) == 0 and np.all(np.asarray(trace.status) == 0)
    tau = np.asarray(trace.tau)
    assert np.max(np.abs(tau[:, 1])) > 1.0  # the tail really pushes
    np.testing.assert_allclose(trace.theta, trace.alpha, atol=1e-7)


@pytest.mark.parametrize("support", [0, 1])
def test_theta_channel_is_the_polar_angle_acceleration(support):
    # theta'' = gain (tau_elbow - offset) - drift given the tail torque, against forward_dynamics
    # (itself checked against the Lagrangian in test_tail.py), over random states and torques
    robot = jb.paper_robot(tail=TAIL)
    rng = np.random.default_rng(5 + support)
    q, dq, tau = rng.uniform(-3, 3, (40, 3)), rng.uniform(-4, 4, (40, 3)), rng.uniform(-5, 5, (40, 2))

    @jax.vmap
    def both(q, dq, tau):
        qdd = jb.forward_dynamics(robot, q, dq, tau, support=support)
        terms = jb.Tailed.terms(jb.tail_chain(robot, support), q, dq)
        gain, drift, offset = terms.theta_channel(tau[1])
        return qdd[0] + 0.5 * qdd[1], gain * (tau[0] - offset) - drift, gain

    want, got, gain = both(q, dq, tau)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)
    assert np.all(np.asarray(gain) > 0)


def test_tail_law_tracks_its_phase_locked_reference():
    # in a grasp-free second the tail's absolute angle (theta1 + theta3 while link 0 holds)
    # follows beta(t) = offset + A sin(omega t + phase) once the PD loop's transient has gone
    sc = jb.scenario("swing-up-fl")
    law = jb.tail_law(amplitude=0.5, phase=0.2, offset=0.1, kp=200.0, kd=20.0)
    params = _tailed(sc.params(), law=law, tail_viscous=0.0, tail_coulomb=0.0)
    params = dataclasses.replace(params, tail_u_max=float("inf"))
    config = dataclasses.replace(sc.config, duration=1.0, output="trace", decimate=1)
    _, trace = jb.simulate(config, params, np.zeros(3))
    t = np.asarray(trace.t)
    beta = 0.1 + 0.5 * np.sin(3.0 * t + 0.2)
    late = t > 0.5
    q = np.asarray(trace.q)
    assert np.max(np.abs(q[late, 0] + q[late, 2] - beta[late])) < 0.05


def test_a_tail_through_the_member_is_a_strike():
    sc = jb.scenario("climb-fl")
    # tail straight up from the elbow (theta3 = pi with link 0 holding), 0.6 m > the elbow's 0.5 m depth
    long_tail = jb.Link(mass=0.3, inertia=0.01, length=0.6, com=0.3)
    s = jb.simulate(sc.config, _tailed(sc.params(), tail=long_tail), np.array([0.0, 0.0, np.pi]))
    assert jb.FAILURES[int(s.failure)] == "tail_strike" and float(s.end_time) < 0.01
    short = jb.simulate(sc.config, _tailed(sc.params()), np.array([0.0, 0.0, np.pi]))
    assert jb.FAILURES[int(short.failure)] != "tail_strike" or float(short.end_time) > 0.01


def test_tailed_inputs_validated_before_compiling():
    sc = jb.scenario("climb-fl")
    params = _tailed(sc.params())
    with pytest.raises(jb.InputError, match=r"q0 has shape \(2,\); it must end in 3 \(theta1, theta2, theta3\)"):
        jb.simulate(sc.config, params, np.zeros(2))
    with pytest.raises(jb.InputError, match="tail_controller is set but robot.tail is None"):
        jb.simulate(sc.config, dataclasses.replace(sc.params(), tail_controller=LAW), np.zeros(2))
    with pytest.raises(jb.InputError, match="tail_controller.kp=-1"):
        jb.simulate(
            sc.config, dataclasses.replace(params, tail_controller=dataclasses.replace(LAW, kp=-1.0)), np.zeros(3)
        )
    with pytest.raises(jb.InputError, match="tail_controller.amplitude"):
        bad = dataclasses.replace(LAW, amplitude=jnp.array([np.nan, 0.1]))
        jb.simulate(sc.config, dataclasses.replace(params, tail_controller=bad), np.zeros(3))
    energy = jb.energy_tail_law(pump=[1.0, -1.0], target=-20.0)
    with pytest.raises(jb.InputError, match="tail_controller.band=-1"):
        jb.simulate(
            sc.config, dataclasses.replace(params, tail_controller=dataclasses.replace(energy, band=-1.0)), np.zeros(3)
        )
    with pytest.raises(jb.InputError, match="tail_controller.target"):
        bad = dataclasses.replace(energy, target=jnp.array([-20.0, np.inf]))
        jb.simulate(sc.config, dataclasses.replace(params, tail_controller=bad), np.zeros(3))
    with pytest.raises(jb.InputError, match="pump, target, offset must be arrays of one length"):
        bad = dataclasses.replace(energy, offset=jnp.zeros(3))
        jb.simulate(sc.config, dataclasses.replace(params, tail_controller=bad), np.zeros(3))
    with pytest.raises(jb.InputError, match="tail_u_max=0"):
        jb.simulate(sc.config, dataclasses.replace(params, tail_u_max=0.0), np.zeros(3))


@pytest.mark.slow
def test_gradient_through_the_tail_law_matches_finite_differences():
    # the first grasp time as a function of the tail's amplitude: reverse mode against central FD
    sc = jb.scenario("climb-fl")  # first grasp at about 2.5 s
    config = dataclasses.replace(sc.config, duration=3.0)
    base = _tailed(sc.params(), law=jb.tail_law(0.4, 0.5, 0.0, 20.0, 2.0))

    def first_grasp(amplitude):
        law = dataclasses.replace(base.tail_controller, amplitude=jnp.atleast_1d(amplitude))
        return jb.rollout(config, dataclasses.replace(base, tail_controller=law), jnp.zeros(3)).grasp_times[0]

    value, grad = jax.jit(jax.value_and_grad(first_grasp))(0.4)
    assert np.isfinite(value)
    f = jax.jit(first_grasp)
    eps = 1e-4
    fd = (f(0.4 + eps) - f(0.4 - eps)) / (2 * eps)
    np.testing.assert_allclose(grad, fd, rtol=1e-4)
    assert abs(float(grad)) > 1e-3


@pytest.mark.slow
def test_tail_law_parameters_in_the_sensitivity_api():
    sc = jb.scenario("climb-fl")
    config = dataclasses.replace(sc.config, duration=3.0)
    params = _tailed(sc.params(), law=jb.tail_law(0.4, 0.5, 0.0, 20.0, 2.0))
    names = jb.parameter_names(params)
    assert names[-5:] == ("tail_amplitude", "tail_phase", "tail_offset", "tail_kp", "tail_kd")
    assert float(jb.get_parameters(params, ["tail_kp"])["tail_kp"]) == 20.0
    sens = jb.jacobian(config, params, jnp.zeros(3), ("tail_kp", "tail_amplitude"))
    f = jax.jit(lambda kp: jb.rollout(config, jb.with_parameters(params, {"tail_kp": kp}), jnp.zeros(3)).grasp_times[0])
    fd = (f(20.0 + 1e-3) - f(20.0 - 1e-3)) / 2e-3
    np.testing.assert_allclose(sens.jacobian.grasp_times[0, 0], fd, rtol=1e-4)
    with pytest.raises(jb.InputError, match="'tail_kp' is not a parameter"):
        jb.jacobian(config, sc.params(), jnp.zeros(2), ("tail_kp",))


def test_energy_pumping_torque_follows_the_energy_error():
    # tau = pump tanh((target - E)/band) theta' + kp wrap(offset - phi3) - kd phi3', stride by stride
    law = jb.energy_tail_law(pump=[2.0, -1.5], target=[-20.0, -10.0], offset=[0.1, -0.2], band=0.5, kp=12.0, kd=1.5)
    setting = jb.scenario("climb-fl").oscillator  # unused by this law: it follows the state, not the clock
    for stride, (pump, target, offset) in enumerate([(2.0, -20.0, 0.1), (-1.5, -10.0, -0.2), (-1.5, -10.0, -0.2)]):
        for energy in (target - 5.0, target, target + 0.3):
            obs = jb.TailObservation(angle=0.3 + 2 * np.pi, rate=-0.7, theta_rate=1.9, energy=energy)
            want = pump * np.tanh((target - energy) / 0.5) * 1.9 + 12.0 * (offset - 0.3) + 1.5 * 0.7
            got = law.torque(obs, jnp.asarray(stride), setting, 0.4)
            np.testing.assert_allclose(got, want, rtol=1e-12)


@pytest.mark.slow
def test_energy_law_without_pumping_is_the_phase_locked_law_at_zero_amplitude():
    # with pump = 0 both laws are the same PD on the tail's absolute angle: same rollout
    sc = jb.scenario("climb-fl")  # first grasp at about 2.5 s
    config = dataclasses.replace(sc.config, duration=3.0)
    held = jb.tail_law(amplitude=0.0, phase=0.4, offset=[0.3, -0.2], kp=11.0, kd=0.7)
    pumped = jb.energy_tail_law(pump=0.0, target=-12.0, offset=[0.3, -0.2], band=0.8, kp=11.0, kd=0.7)
    a, b = (jb.simulate(config, _tailed(sc.params(), law=law), np.zeros(3)) for law in (held, pumped))
    assert int(a.strides) >= 1
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)


@pytest.mark.slow
def test_gradient_through_the_energy_law_matches_finite_differences():
    # the first grasp time against the pump gain and the energy target: forward mode against central FD
    sc = jb.scenario("climb-fl")
    config = dataclasses.replace(sc.config, duration=3.0)
    params = _tailed(sc.params(), law=jb.energy_tail_law(1.0, -27.0, 0.0, 1.0, 20.0, 2.0))
    assert jb.parameter_names(params)[-6:] == (
        "tail_pump",
        "tail_target",
        "tail_offset",
        "tail_band",
        "tail_kp",
        "tail_kd",
    )
    sens = jb.jacobian(config, params, jnp.zeros(3), ("tail_pump", "tail_target"))
    assert np.isfinite(float(sens.values.grasp_times[0]))
    f = jax.jit(lambda theta: jb.rollout(config, jb.with_parameters(params, theta), jnp.zeros(3)).grasp_times[0])
    for j, (name, x, h) in enumerate((("tail_pump", 1.0, 1e-5), ("tail_target", -27.0, 1e-4))):
        fd = (f({name: jnp.array([x + h])}) - f({name: jnp.array([x - h])})) / (2 * h)
        np.testing.assert_allclose(sens.jacobian.grasp_times[0, j], fd, rtol=1e-4)
        assert abs(float(fd)) > 2e-5  # s per unit: the law's energy feedback does move the grasp


@pytest.mark.parametrize("dt", [1e-3, pytest.param(5e-4, marks=pytest.mark.slow)])
def test_climb_tail_fl_climbs_five_single_swing_strides(dt):
    # the shipped tuned tail scenario, at its own step and at half of it (float32, as the CLI runs it)
    sc = jb.scenario("climb-tail-fl")
    s = jb.simulate(
        dataclasses.replace(sc.config, dt=dt), jb.cast(sc.params(), jnp.float32), jnp.asarray(sc.q0, jnp.float32)
    )
    assert bool(s.success) and int(s.strides) == 5 and np.all(np.asarray(s.swings) == 1)
    assert np.all(np.asarray(s.max_abs_torque) <= 5.0 + 1e-5) and float(s.climb) > 0.8
