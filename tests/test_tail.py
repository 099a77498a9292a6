"""The tailed robot's equations of motion against an independent Lagrangian (float64).

The reference below builds the bodies' positions from the physical links directly (no
``TailChain``, no absolute-angle matrix ``A``), takes the kinetic energy from the velocities
``jax.jvp`` gives and the Euler-Lagrange equations from ``jax.hessian``/``jax.jacfwd`` of
``L = T - V``; generalized forces are the motor torques and the joints' friction.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import rk4_energy_run

import jaxbrach as jb
from jaxbrach.physics.tail import plastic_impact as tail_impact  # the tailed impact map, checked against momentum

TAILS = (jb.Link(mass=0.6, inertia=0.012, length=0.5, com=0.35), jb.Link(mass=1.0, inertia=0.03, length=0.3, com=0.3))


def _u(a):
    return jnp.stack([jnp.sin(a), -jnp.cos(a)])


def _bodies(robot, q, support):
    """``[(mass, inertia, com position, absolute angle)]`` of the three bodies, from the links."""
    hold, swing = robot.links[support], robot.links[1 - support]
    elbow = hold.length * _u(q[0])
    gripper = elbow + swing.length * _u(q[0] + q[1])
    # physical link 0 from its gripper towards the elbow: the holding link's angle, or the
    # swinging link's reversed
    link0 = q[0] if support == 0 else q[0] + q[1] + jnp.pi
    tail_angle = link0 + q[2]
    return [
        (hold.mass, hold.inertia, hold.com * _u(q[0]), q[0]),
        (swing.mass, swing.inertia, gripper - swing.com * _u(q[0] + q[1]), q[0] + q[1]),
        (robot.tail.mass, robot.tail.inertia, elbow + robot.tail.com * _u(tail_angle), tail_angle),
    ]


def _motion(robot, support, q, dq):
    """Masses, inertias, centre-of-mass positions and velocities and absolute angular rates of the
    three bodies (velocities by ``jax.jvp`` of the positions)."""

    def geometry(qq):
        b = _bodies(robot, qq, support)
        return jnp.stack([x[2] for x in b]), jnp.stack([x[3] for x in b])

    (pos, _), (vel, rate) = jax.jvp(geometry, (q,), (dq,))
    bodies = _bodies(robot, q, support)
    return jnp.array([x[0] for x in bodies]), jnp.array([x[1] for x in bodies]), pos, vel, rate


def _lagrangian(robot, support, q, dq):
    masses, inertias, pos, vel, rate = _motion(robot, support, q, dq)
    kinetic = 0.5 * jnp.sum(masses * jnp.sum(vel**2, axis=1)) + 0.5 * jnp.sum(inertias * rate**2)
    potential = robot.gravity * jnp.sum(masses * pos[:, 1])
    return kinetic - potential


def _friction(robot, dq):
    def joint(b, c, v):
        return b * v + c * jnp.tanh(v / robot.coulomb_scale)

    return jnp.stack(
        [
            joint(robot.wrist_viscous, robot.wrist_coulomb, dq[0]),
            joint(robot.elbow_viscous, robot.elbow_coulomb, dq[1]),
            joint(robot.tail_viscous, robot.tail_coulomb, dq[2]),
        ]
    )


def _reference_accel(robot, support, q, dq, tau):
    lag = lambda qq, vv: _lagrangian(robot, support, qq, vv)  # noqa: E731
    mass = jax.hessian(lag, argnums=1)(q, dq)
    mixed = jax.jacfwd(jax.grad(lag, argnums=1), argnums=0)(q, dq)
    forces = jnp.array([0.0, tau[0], tau[1]]) - _friction(robot, dq)
    return jnp.linalg.solve(mass, jax.grad(lag, argnums=0)(q, dq) - mixed @ dq + forces), mass


def _states(n, seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-np.pi, np.pi, (n, 3))
    dq = rng.uniform(-4.0, 4.0, (n, 3))
    tau = rng.uniform(-5.0, 5.0, (n, 2))
    return q, dq, tau


@functools.partial(jax.jit, static_argnames="support")
def _reference_and_model(robot, q, dq, tau, support):
    """The reference's accelerations and mass matrix beside the model's, over a batch of states
    (the robot an argument, so every tail shares one compile per support)."""

    def both(q, dq, tau):
        want, mass = _reference_accel(robot, support, q, dq, tau)
        return (
            want,
            mass,
            jb.forward_dynamics(robot, q, dq, tau, support=support),
            jb.mass_matrix(robot, q, support=support),
        )

    return jax.vmap(both)(q, dq, tau)


@pytest.mark.parametrize("support", [0, 1])
@pytest.mark.parametrize("tail", TAILS)
def test_forward_dynamics_matches_lagrangian(support, tail):
    robot = jb.paper_robot(tail=tail)
    want, mass, got, got_mass = _reference_and_model(robot, *_states(50, 7 + support), support=support)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got_mass, mass, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("support", [0, 1])
def test_energy_matches_lagrangian_and_power_balance(support):
    tail = TAILS[0]
    robot = jb.paper_robot(tail=tail, friction=False)

    @jax.jit
    @jax.vmap
    def check(q, dq, tau):
        energy = jb.energy(robot, q, dq, support=support)
        # E = 2 T - L, T from the reference's velocities
        kinetic = 0.5 * dq @ jax.hessian(lambda v: _lagrangian(robot, support, q, v))(dq) @ dq
        qdd = jb.forward_dynamics(robot, q, dq, tau, support=support)
        _, rate = jax.jvp(lambda qq, vv: jb.energy(robot, qq, vv, support=support), (q, dq), (dq, qdd))
        return energy, 2 * kinetic - _lagrangian(robot, support, q, dq), rate

    q, dq, tau = _states(30, 3 + support)
    energy, reference, rate = check(q, dq, tau)
    np.testing.assert_allclose(energy, reference, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(rate, tau[:, 0] * dq[:, 1] + tau[:, 1] * dq[:, 2], rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("support", [0, 1])
def test_tail_observation_against_the_bodies(support):
    # what a tail law sees, from the evaluated terms, against the bodies' own positions and velocities
    robot = jb.paper_robot(tail=TAILS[0])

    @jax.jit
    @jax.vmap
    def both(q, dq):
        c = jb.tail_chain(robot, support)
        obs = jb.Tailed.tail_observation(c, jb.Tailed.terms(c, q, dq), q, dq)
        masses, inertias, pos, vel, rate = _motion(robot, support, q, dq)
        energy = (
            0.5 * jnp.sum(masses * jnp.sum(vel**2, axis=1))
            + 0.5 * jnp.sum(inertias * rate**2)
            + robot.gravity * jnp.sum(masses * pos[:, 1])
        )
        return obs, energy, _bodies(robot, q, support)[2][3], rate[2]

    q, dq, _ = _states(30, 11 + support)
    obs, energy, angle, rate = both(q, dq)
    np.testing.assert_allclose(obs.energy, energy, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.cos(obs.angle - angle), 1.0, atol=1e-12)
    np.testing.assert_allclose(obs.rate, rate, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(obs.theta_rate, dq[:, 0] + 0.5 * dq[:, 1], rtol=1e-12)


def test_energy_conserved_along_a_trajectory():
    robot = jb.paper_robot(tail=TAILS[1], friction=False)
    q0, dq0 = jnp.array([0.4, -0.8, 1.2]), jnp.array([1.5, -2.0, 3.0])
    e0, e1, y1 = jax.jit(lambda: rk4_energy_run(robot, q0, dq0, 1, jnp.zeros(2), steps=2000))()
    assert abs(float(e1 - e0)) < 1e-8 * (1 + abs(float(e0)))
    assert float(jnp.max(jnp.abs(y1[:3] - q0))) > 0.1  # it moved


@pytest.mark.parametrize("support", [0, 1])
def test_massless_tail_leaves_the_two_link_accelerations(support):
    # a massless tail is a rotor at the elbow; free (no torque, no friction) its absolute angle
    # does not accelerate, so theta1, theta2 move as the two-link robot's (an inertia-free tail
    # would leave theta3 undetermined: M is singular there)
    two = jb.paper_robot()
    tailed = dataclasses.replace(
        two, tail=jb.Link(mass=0.0, inertia=0.02, length=0.4, com=0.2), tail_viscous=0.0, tail_coulomb=0.0
    )
    q, dq, tau = _states(30, 11 + support)
    got = jax.jit(jax.vmap(lambda a, b, t: jb.forward_dynamics(tailed, a, b, jnp.stack([t[0], 0.0]), support=support)))(
        q, dq, tau
    )
    want = jax.jit(jax.vmap(lambda a, b, t: jb.forward_dynamics(two, a[:2], b[:2], t[0], support=support)))(q, dq, tau)
    np.testing.assert_allclose(got[:, :2], want, rtol=1e-11, atol=1e-11)
    phi3 = got[:, 0] + (got[:, 1] if support == 1 else 0.0) + got[:, 2]  # the tail's absolute acceleration
    np.testing.assert_allclose(phi3, 0.0, atol=1e-10)


def test_tail_points():
    robot = jb.paper_robot(tail=TAILS[0])
    q = jnp.array([0.3, -0.5, 0.7])
    p = jb.tail_points(jb.tail_chain(robot, 0), q)
    np.testing.assert_allclose(jnp.linalg.norm(p.tail_tip - p.elbow), TAILS[0].length, rtol=1e-12)
    np.testing.assert_allclose(jnp.linalg.norm(p.com_tail - p.elbow), TAILS[0].com, rtol=1e-12)
    two = jb.points(jb.chain(robot, 0), q[:2])
    np.testing.assert_allclose(p.gripper, two.gripper, rtol=1e-12)
    # theta3 is relative to physical link 0 (here holding): the tail's absolute angle is theta1 + theta3
    np.testing.assert_allclose((p.tail_tip - p.elbow) / TAILS[0].length, [np.sin(1.0), -np.cos(1.0)], rtol=1e-12)


def test_bad_tail_refused():
    with pytest.raises(jb.InputError, match=r"robot.tail.com=0.6"):
        jb.validate_robot(jb.paper_robot(tail=jb.Link(0.5, 0.01, 0.5, 0.6)))
    with pytest.raises(jb.InputError, match=r"robot.tail.mass=-1"):
        jb.validate_robot(jb.paper_robot(tail=jb.Link(-1.0, 0.01, 0.5, 0.2)))


def _momentum_about(robot, support, q, dq, point):
    """Angular momentum (kg m^2/s) of the three bodies about ``point`` (relative to the handhold)."""
    masses, inertias, pos, vel, rate = _motion(robot, support, q, dq)
    r = pos - point
    return jnp.sum(masses * (r[:, 0] * vel[:, 1] - r[:, 1] * vel[:, 0])) + jnp.sum(inertias * rate)


@pytest.mark.parametrize("support", [0, 1])
def test_plastic_impact_conserves_momentum_about_the_new_handhold(support):
    robot = jb.paper_robot(tail=TAILS[0])
    q, dq, _ = _states(30, 21 + support)

    @jax.jit
    @jax.vmap
    def check(q, dq):
        c_old, c_new = jb.tail_chain(robot, support), jb.tail_chain(robot, 1 - support)
        grip = jb.tail_points(c_old, q).gripper
        q_new, dq_new = tail_impact(c_old, c_new, q, dq)
        before = _momentum_about(robot, support, q, dq, grip)
        after = _momentum_about(robot, 1 - support, q_new, dq_new, jnp.zeros(2))
        # the same bodies in the new labelling, seen from the new handhold
        moved = (
            jnp.stack([x[2] for x in _bodies(robot, q, support)])[jnp.array([1, 0, 2])] - grip
        )  # holding <-> swinging
        relabelled = jnp.stack([x[2] for x in _bodies(robot, q_new, 1 - support)])
        return before, after, jnp.max(jnp.abs(moved - relabelled))

    before, after, offset = check(q, dq)
    np.testing.assert_allclose(after, before, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(offset, 0.0, atol=1e-12)
    assert np.all(np.abs(before) > 1e-3)  # not a trivial zero


def test_impact_with_a_massless_tail_is_the_two_link_impact():
    two = jb.paper_robot()
    tailed = dataclasses.replace(two, tail=jb.Link(mass=0.0, inertia=0.02, length=0.4, com=0.2))
    q, dq, _ = _states(20, 31)
    for support in (0, 1):
        got_q, got_dq = jax.jit(
            jax.vmap(lambda a, b: tail_impact(jb.tail_chain(tailed, support), jb.tail_chain(tailed, 1 - support), a, b))
        )(q, dq)
        want_q, want_dq = jax.jit(
            jax.vmap(lambda a, b: jb.plastic_impact(jb.chain(two, support), jb.chain(two, 1 - support), a[:2], b[:2]))
        )(q, dq)
        np.testing.assert_allclose(got_q[:, :2], want_q, atol=1e-12)
        np.testing.assert_allclose(got_dq[:, :2], want_dq, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(got_q[:, 2], q[:, 2])  # theta3 is relative to physical link 0
