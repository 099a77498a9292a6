"""Physics of the brachiator checked against derivations written out in this file.

Nothing here uses jaxbrach's ``model_terms`` to produce an expected value: the reference model
is a Lagrangian built from the links' centre-of-mass positions, velocities and angular
velocities (below), differentiated with ``jax.grad``/``jax.hessian``; the impact reference is
the 4-DOF floating-base model solved with ``jnp.linalg``.
"""

import dataclasses
import functools

import hypothesis.strategies as st
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import rk4_energy_run
from hypothesis import given

import jaxbrach as jb
from jaxbrach.control.oscillator import Stride
from jaxbrach.core import numerics as dyn  # sincos and wrap_angle: numerical helpers, tested against NumPy

G = 9.81

# The seed's robot (Section V), written out here rather than read from jaxbrach: the heavy link's
# COM is 0.414 m from its gripper, the light link's 0.333 m from the elbow.
HEAVY = dict(m=3.499, i=0.090, l=0.5, com=0.414)  # com measured from the link's gripper
LIGHT = dict(m=1.232, i=0.033, l=0.5, com=0.5 - 0.333)
PAPER_FRICTION = dict(b1=0.02, c1=0.02, b2=0.14, c2=0.45, scale=0.01)


def reference_chain(hold, swing, friction, gravity=G):
    """Parameters of the chain with ``hold`` at the handhold, from the physical link definition.

    ``lc1`` is the holding link's COM from the handhold (its gripper); ``lc2`` the swinging
    link's COM from the elbow, i.e. its length minus its COM distance from its own gripper.
    """
    return dict(
        m1=hold["m"],
        i1=hold["i"],
        l1=hold["l"],
        lc1=hold["com"],
        m2=swing["m"],
        i2=swing["i"],
        l2=swing["l"],
        lc2=swing["l"] - swing["com"],
        g=gravity,
        **friction,
    )


PAPER_CHAINS = {
    0: reference_chain(HEAVY, LIGHT, PAPER_FRICTION),
    1: reference_chain(LIGHT, HEAVY, PAPER_FRICTION),
}


def u(a):
    """Unit vector at angle ``a`` from the downward vertical."""
    return jnp.array([jnp.sin(a), -jnp.cos(a)])


def du(a):
    return jnp.array([jnp.cos(a), jnp.sin(a)])


def com_positions(p, q):
    c1 = p["lc1"] * u(q[0])
    c2 = p["l1"] * u(q[0]) + p["lc2"] * u(q[0] + q[1])
    return c1, c2


def gripper_position(p, q):
    return p["l1"] * u(q[0]) + p["l2"] * u(q[0] + q[1])


def com_velocities(p, q, dq):
    """COM velocities written out by hand (checked against jvp of the positions below)."""
    v1 = p["lc1"] * dq[0] * du(q[0])
    v2 = p["l1"] * dq[0] * du(q[0]) + p["lc2"] * (dq[0] + dq[1]) * du(q[0] + q[1])
    return v1, v2


def lagrangian(p, q, dq):
    v1, v2 = com_velocities(p, q, dq)
    w1, w2 = dq[0], dq[0] + dq[1]  # absolute angular velocities of the two links
    kinetic = 0.5 * (p["m1"] * v1 @ v1 + p["m2"] * v2 @ v2 + p["i1"] * w1**2 + p["i2"] * w2**2)
    c1, c2 = com_positions(p, q)
    potential = p["g"] * (p["m1"] * c1[1] + p["m2"] * c2[1])
    return kinetic - potential


def reference_energy(p, q, dq):
    v1, v2 = com_velocities(p, q, dq)
    w1, w2 = dq[0], dq[0] + dq[1]
    kinetic = 0.5 * (p["m1"] * v1 @ v1 + p["m2"] * v2 @ v2 + p["i1"] * w1**2 + p["i2"] * w2**2)
    c1, c2 = com_positions(p, q)
    return kinetic + p["g"] * (p["m1"] * c1[1] + p["m2"] * c2[1])


def reference_mass_matrix(p, q):
    return jax.hessian(lagrangian, argnums=2)(p, q, jnp.zeros(2))


def friction_force(p, dq):
    """Joint friction as a generalized force: wrist on dtheta1, elbow on dtheta2."""
    f1 = p["b1"] * dq[0] + p["c1"] * jnp.tanh(dq[0] / p["scale"])
    f2 = p["b2"] * dq[1] + p["c2"] * jnp.tanh(dq[1] / p["scale"])
    return -jnp.array([f1, f2])


def euler_lagrange_acceleration(p, q, dq, tau):
    """Solve d/dt dL/d(dq) - dL/dq = Q for qdd, Q = (0, tau) + friction."""
    mass = jax.hessian(lagrangian, argnums=2)(p, q, dq)
    dl_dq = jax.grad(lagrangian, argnums=1)(p, q, dq)
    mixed = jax.jacfwd(jax.grad(lagrangian, argnums=2), argnums=1)(p, q, dq)  # d/dq (dL/d dq)
    generalized = jnp.array([0.0, tau]) + friction_force(p, dq)
    return jnp.linalg.solve(mass, generalized + dl_dq - mixed @ dq)


def random_robot(seed):
    """A non-paper robot (unequal links, other friction) and its reference chains."""
    rng = np.random.default_rng(seed)
    while True:  # redraw until m1 lc1^2 + m2 (l1^2 - lc2^2) + I1 - I2 > 0 with either link holding
        links = []
        for _ in range(2):
            length = rng.uniform(0.3, 0.8)
            links.append(
                dict(m=rng.uniform(0.5, 5.0), i=rng.uniform(0.01, 0.2), l=length, com=rng.uniform(0.05, 0.95) * length)
            )
        if all(_gain_numerator(reference_chain(a, b, {})) > 0 for a, b in (links, links[::-1])):
            break
    fr = dict(
        b1=rng.uniform(0, 0.1),
        c1=rng.uniform(0, 0.1),
        b2=rng.uniform(0, 0.3),
        c2=rng.uniform(0, 0.6),
        scale=rng.uniform(0.005, 0.1),
    )
    gravity = rng.uniform(5.0, 12.0)
    robot = jb.Robot(
        links=tuple(jb.Link(mass=k["m"], inertia=k["i"], length=k["l"], com=k["com"]) for k in links),
        wrist_viscous=fr["b1"],
        wrist_coulomb=fr["c1"],
        elbow_viscous=fr["b2"],
        elbow_coulomb=fr["c2"],
        coulomb_scale=fr["scale"],
        gravity=gravity,
    )
    chains = {0: reference_chain(links[0], links[1], fr, gravity), 1: reference_chain(links[1], links[0], fr, gravity)}
    return robot, chains


def _gain_numerator(p):
    return p["m1"] * p["lc1"] ** 2 + p["m2"] * (p["l1"] ** 2 - p["lc2"] ** 2) + p["i1"] - p["i2"]


def random_states(seed, n):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-np.pi, np.pi, (n, 2))
    dq = rng.uniform(-6.0, 6.0, (n, 2))
    dq[: n // 4] *= 1e-3  # inside the Coulomb smoothing band too
    tau = rng.uniform(-10.0, 10.0, n)
    return jnp.asarray(q), jnp.asarray(dq), jnp.asarray(tau)


def close(a, b, tol):
    """``|a - b| <= tol (1 + |b|)`` elementwise."""
    a, b = np.asarray(a), np.asarray(b)
    return np.all(np.abs(a - b) <= tol * (1.0 + np.abs(b)))


# --------------------------------------------------------------------------- reference model


def test_paper_robot_matches_the_seed():
    robot = jb.paper_robot()
    for link, ref in zip(robot.links, (HEAVY, LIGHT)):
        assert (link.mass, link.inertia, link.length) == (ref["m"], ref["i"], ref["l"])
        assert link.com == pytest.approx(ref["com"], abs=1e-15)
    assert (robot.wrist_viscous, robot.wrist_coulomb) == (0.02, 0.02)
    assert (robot.elbow_viscous, robot.elbow_coulomb) == (0.14, 0.45)


@pytest.mark.parametrize("support", [0, 1])
def test_chain_puts_the_coms_where_the_links_say(support):
    c = jb.chain(jb.paper_robot(), support)
    ref = PAPER_CHAINS[support]
    for field in ("m1", "m2", "i1", "i2", "l1", "l2", "lc1", "lc2"):
        assert float(getattr(c, field)) == pytest.approx(ref[field], abs=1e-15), field


def test_reference_velocities_are_the_time_derivatives_of_the_positions():
    p = PAPER_CHAINS[1]
    q, dq, _ = random_states(0, 16)

    @jax.jit
    @jax.vmap
    def both(qi, dqi):
        _, jvp = jax.jvp(lambda x: com_positions(p, x), (qi,), (dqi,))
        return jvp, com_velocities(p, qi, dqi)

    by_jvp, by_hand = both(q, dq)
    for a, b in zip(by_jvp, by_hand):
        np.testing.assert_allclose(a, b, atol=1e-14)


# --------------------------------------------------------------------------- forward dynamics


def as_f64(tree):
    """Every leaf a float64 array, so all robots share one compiled function per check."""
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), tree)


def robot_and_chains(kind):
    """``"paper"`` or ``"random-SEED"``: the jaxbrach robot and its reference chains."""
    robot, chains = (jb.paper_robot(), PAPER_CHAINS) if kind == "paper" else random_robot(int(kind.split("-")[1]))
    return as_f64(robot), as_f64(chains)


_forward_dynamics = jax.jit(jax.vmap(jb.forward_dynamics, in_axes=(None, 0, 0, 0, None)))
_euler_lagrange = jax.jit(jax.vmap(euler_lagrange_acceleration, in_axes=(None, 0, 0, 0)))


@pytest.mark.parametrize("robot_kind", ["paper", "random-1", "random-2"])
@pytest.mark.parametrize("support", [0, 1])
def test_forward_dynamics_matches_euler_lagrange(robot_kind, support):
    robot, chains = robot_and_chains(robot_kind)
    q, dq, tau = random_states(10 + support, 64)
    got = _forward_dynamics(robot, q, dq, tau, support)
    want = _euler_lagrange(chains[support], q, dq, tau)
    assert got.dtype == jnp.float64
    assert close(got, want, 1e-10), np.max(np.abs(got - want))


@jax.jit
@functools.partial(jax.vmap, in_axes=(None, None, None, 0, 0))
def _mass_and_bias(robot, p, support, q, dq):
    m_ref = reference_mass_matrix(p, q)
    # M qdd + N = (0, tau) with tau = 0 gives N = -M qdd
    bias_ref = -m_ref @ euler_lagrange_acceleration(p, q, dq, 0.0)
    return jb.mass_matrix(robot, q, support), m_ref, jb.bias(robot, q, dq, support), bias_ref


@pytest.mark.parametrize("support", [0, 1])
def test_mass_matrix_and_bias_match_the_lagrangian(support):
    robot, chains = robot_and_chains("random-3")
    q, dq, _ = random_states(4, 16)
    m, m_ref, b, b_ref = _mass_and_bias(robot, chains[support], support, q, dq)
    assert close(m, m_ref, 1e-12)
    assert close(b, b_ref, 1e-10)


_mass_matrix = jax.jit(jb.mass_matrix)


@given(
    th1=st.floats(-10, 10),
    th2=st.floats(-10, 10),
    support=st.sampled_from([0, 1]),
    seed=st.integers(0, 3),
)
def test_mass_matrix_symmetric_positive_definite(th1, th2, support, seed):
    robot = jb.paper_robot() if seed == 0 else random_robot(seed)[0]
    m = np.asarray(_mass_matrix(robot, jnp.array([th1, th2]), support))
    assert m[0, 1] == m[1, 0]
    eig = np.linalg.eigvalsh(m)
    assert np.all(eig > 0), eig
    # the smallest eigenvalue is bounded away from zero: no near-singular configurations
    assert eig.min() > 1e-3 * eig.max()


@jax.jit
@functools.partial(jax.vmap, in_axes=(None, None, None, 0, 0))
def _energies(robot, p, support, q, dq):
    return jb.energy(robot, q, dq, support), reference_energy(p, q, dq)


@pytest.mark.parametrize("support", [0, 1])
def test_energy_is_kinetic_plus_potential(support):
    robot, chains = robot_and_chains("random-5")
    q, dq, _ = random_states(6, 16)
    got, want = _energies(robot, chains[support], support, q, dq)
    assert close(got, want, 1e-12)


@pytest.fixture(scope="module")
def energy_runs():
    """10 s of passive motion from a lively start, both supports, with and without friction."""
    q0, dq0 = jnp.array([1.0, -0.8]), jnp.array([1.5, 3.0])
    run = jax.jit(jax.vmap(lambda r, q, dq, s: rk4_energy_run(r, q, dq, s, 0.0), in_axes=(None, None, None, 0)))
    supports = jnp.array([0, 1])
    return {
        "frictionless": run(jb.paper_robot(friction=False), q0, dq0, supports),
        "friction": run(jb.paper_robot(), q0, dq0, supports),
    }


def test_passive_frictionless_energy_drift_is_bounded(energy_runs):
    # Classical RK4 has global error O(dt^4); with dt = 1 ms against the passive robot's shortest
    # time scales (~0.1 s), the energy error over 10 s is ~1e-9 of the energy scale. 1e-6 leaves
    # three orders of margin and still catches a wrong sign or term in the dynamics or the energy
    # (those drift at O(1) over 10 s).
    e0, e1, _ = energy_runs["frictionless"]
    scale = sum(k["m"] for k in (HEAVY, LIGHT)) * G * (HEAVY["l"] + LIGHT["l"])  # J
    drift = np.abs(np.asarray(e1 - e0)) / scale
    assert np.all(drift < 1e-6), drift


def test_friction_dissipates_energy(energy_runs):
    e0, e1, _ = energy_runs["friction"]
    assert np.all(np.asarray(e1) < np.asarray(e0) - 1.0)  # J; the paper's friction is strong


def test_smoothed_coulomb_friction():
    """The bias at q = 0 (no gravity, no Coriolis) with one joint moving is pure friction."""
    robot = jb.paper_robot()
    scale = 0.01  # rad/s, Robot.coulomb_scale default
    assert robot.coulomb_scale == scale

    @functools.partial(jax.jit, static_argnums=1)
    def friction(v, joint):
        dq = jnp.zeros(2).at[joint].set(v)
        return jb.bias(robot, jnp.zeros(2), dq)[joint]

    b = {0: 0.02, 1: 0.14}
    c = {0: 0.02, 1: 0.45}
    for joint in (0, 1):
        # far outside the band: viscous + full Coulomb, odd in the velocity
        assert float(friction(1.0, joint)) == pytest.approx(b[joint] + c[joint], rel=1e-12)
        assert float(friction(-1.0, joint)) == pytest.approx(-(b[joint] + c[joint]), rel=1e-12)
        # at one scale the Coulomb part is tanh(1) of its full value
        assert float(friction(scale, joint)) == pytest.approx(b[joint] * scale + c[joint] * np.tanh(1.0), rel=1e-12)
        assert float(friction(0.0, joint)) == 0.0
        # smooth through zero: finite slope b + c / scale
        slope = jax.grad(friction)(jnp.float64(0.0), joint)
        assert float(slope) == pytest.approx(b[joint] + c[joint] / scale, rel=1e-12)


# --------------------------------------------------------------------------- role swap


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@given(
    q=st.tuples(st.floats(-20, 20), st.floats(-20, 20)),
    dq=st.tuples(st.floats(-50, 50), st.floats(-50, 50)),
)
def test_swap_twice_is_the_identity(q, dq):
    q, dq = jnp.array(q), jnp.array(dq)
    q2, dq2 = jb.swap_coordinates(*jb.swap_coordinates(q, dq))
    assert np.all(np.abs(_wrap(q2 - q)) < 1e-12)
    np.testing.assert_allclose(dq2, dq, rtol=0, atol=1e-13 * (1 + float(jnp.max(jnp.abs(dq)))))
    # the first swap wraps theta1 into (-pi, pi]
    q1, _ = jb.swap_coordinates(q, dq)
    assert -np.pi < float(q1[0]) <= np.pi


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_wrap_angle_matches_the_remainder(dtype):
    """wrap_angle (floor and a two-part 2 pi, no fmod) against NumPy's exact remainder, odd
    multiples of pi included: the same angle within rounding, always inside (-pi, pi]."""
    a = np.concatenate([np.linspace(-40.0, 40.0, 4001), np.pi * np.arange(-9, 10)]).astype(dtype)
    wrapped = np.asarray(dyn.wrap_angle(jnp.asarray(a)))
    assert wrapped.dtype == dtype
    pi = dtype(np.pi)
    assert np.all((wrapped > -pi) & (wrapped <= pi))
    turns = (a.astype(float) - wrapped.astype(float)) / (2 * np.pi)
    np.testing.assert_allclose(turns, np.round(turns), rtol=0, atol=10 * np.finfo(dtype).eps)
    inside = np.abs(a) < pi * dtype(0.999)
    np.testing.assert_array_equal(wrapped[inside], a[inside])


@pytest.mark.parametrize("support", [0, 1])
def test_swap_describes_the_same_configuration(support):
    """From the new handhold (the old gripper), the relabelled angles and the swapped chain
    reproduce the old elbow, the old COMs and put the new free gripper at the old handhold."""
    old, new = PAPER_CHAINS[support], PAPER_CHAINS[1 - support]
    q, dq, _ = random_states(7, 6)
    for qi, dqi in zip(q, dq):
        grip = gripper_position(old, qi)
        qn, _ = jb.swap_coordinates(qi, dqi)
        c1_old, c2_old = com_positions(old, qi)
        c1_new, c2_new = com_positions(new, qn)
        np.testing.assert_allclose(grip + c1_new, c2_old, atol=1e-14)  # swinging link is now link 1
        np.testing.assert_allclose(grip + c2_new, c1_old, atol=1e-14)
        np.testing.assert_allclose(grip + new["l1"] * u(qn[0]), old["l1"] * u(qi[0]), atol=1e-14)
        np.testing.assert_allclose(grip + gripper_position(new, qn), np.zeros(2), atol=1e-14)


# --------------------------------------------------------------------------- plastic impact


def _floating_positions(p, z):
    """Old-handhold floating base z = (bx, by, theta1, theta2): COMs and the free gripper."""
    b, q = z[:2], z[2:]
    c1, c2 = com_positions(p, q)
    return b + c1, b + c2, b + gripper_position(p, q)


def _floating_kinetic(p, z, dz):
    _, (v1, v2, _) = jax.jvp(lambda x: _floating_positions(p, x), (z,), (dz,))
    w1, w2 = dz[2], dz[2] + dz[3]
    return 0.5 * (p["m1"] * v1 @ v1 + p["m2"] * v2 @ v2 + p["i1"] * w1**2 + p["i2"] * w2**2)


def floating_base_impact(p, q, dq):
    """Solve M_e (v+ - v-) = J_g^T Lambda, J_g v+ = 0 (the grasping gripper stops) with the old
    handhold released: v- = (0, 0, dq). Returns v+ = (old handhold velocity, dq+) and Lambda."""
    z = jnp.concatenate([jnp.zeros(2), q])
    v_minus = jnp.concatenate([jnp.zeros(2), dq])
    m_e = jax.hessian(lambda v: _floating_kinetic(p, z, v))(jnp.zeros(4))
    j_g = jax.jacfwd(lambda x: _floating_positions(p, x)[2])(z)  # (2, 4)
    kkt = jnp.block([[m_e, -j_g.T], [j_g, jnp.zeros((2, 2))]])
    rhs = jnp.concatenate([m_e @ v_minus, jnp.zeros(2)])
    sol = jnp.linalg.solve(kkt, rhs)
    return sol[:4], sol[4:], m_e, j_g


def angular_momentum(p, q, dq, base, base_velocity, point):
    """Angular momentum (kg m^2/s) of both links about ``point``, base of chain ``p`` at ``base``."""
    c1, c2 = com_positions(p, q)
    v1, v2 = com_velocities(p, q, dq)
    w1, w2 = dq[0], dq[0] + dq[1]

    def cross(a, b):
        return a[0] * b[1] - a[1] * b[0]

    return (
        p["m1"] * cross(base + c1 - point, base_velocity + v1)
        + p["m2"] * cross(base + c2 - point, base_velocity + v2)
        + p["i1"] * w1
        + p["i2"] * w2
    )


def new_free_gripper_velocity(p, q, dq):
    return p["l1"] * dq[0] * du(q[0]) + p["l2"] * (dq[0] + dq[1]) * du(q[0] + q[1])


def _impact_quantities(robot, old, new, support, q, dq):
    """jaxbrach's impact next to the references, for one pre-impact state."""
    c_old, c_new = jb.chain(robot, support), jb.chain(robot, 1 - support)
    q_post, dq_post = jb.plastic_impact(c_old, c_new, q, dq)
    grip = gripper_position(old, q)
    v_plus, _, m_e, j_g = floating_base_impact(old, q, dq)
    # jaxbrach's result seen in the old-handhold floating base: the old handhold, now released,
    # moves with the new free gripper; the joint rates map back through the relabelling
    base_velocity = new_free_gripper_velocity(new, q_post, dq_post)
    v_jb = jnp.concatenate([base_velocity, jnp.array([dq_post[0] + dq_post[1], -dq_post[1]])])
    v_minus = jnp.concatenate([jnp.zeros(2), dq])
    return dict(
        q_post=q_post,
        dq_post=dq_post,
        dq_want=jnp.array([v_plus[2] + v_plus[3], -v_plus[3]]),  # absolute rate of new link 1
        v_jb=v_jb,
        v_plus=v_plus,
        grip_velocity_after=j_g @ v_jb,
        h_before=angular_momentum(old, q, dq, jnp.zeros(2), jnp.zeros(2), grip),
        h_after=angular_momentum(new, q_post, dq_post, grip, jnp.zeros(2), grip),
        t_minus=0.5 * v_minus @ m_e @ v_minus,
        t_plus=reference_energy(new, q_post, dq_post) - reference_energy(new, q_post, jnp.zeros(2)),
    )


_impact_batch = jax.jit(jax.vmap(_impact_quantities, in_axes=(None, None, None, None, 0, 0)))


@pytest.mark.parametrize("robot_kind", ["paper", "random-4"])
@pytest.mark.parametrize("support", [0, 1])
def test_plastic_impact(robot_kind, support):
    robot, chains = robot_and_chains(robot_kind)
    q, dq, _ = random_states(20 + support, 16)
    r = {
        k: np.asarray(v) for k, v in _impact_batch(robot, chains[support], chains[1 - support], support, q, dq).items()
    }
    scale = 1 + np.abs(r["v_plus"]).max()
    # 1. the 4x4 floating-base solution M_e (v+ - v-) = J_g^T Lambda, J_g v+ = 0
    assert close(r["dq_post"], r["dq_want"], 1e-11), np.abs(r["dq_post"] - r["dq_want"]).max()
    np.testing.assert_allclose(r["v_jb"], r["v_plus"], atol=1e-11 * scale)
    assert np.all(np.abs(_wrap(r["q_post"][:, 0] - (q[:, 0] + q[:, 1] - np.pi))) < 1e-14)
    np.testing.assert_array_equal(r["q_post"][:, 1], -np.asarray(q[:, 1]))
    # 2. the grasping gripper is at rest after the impact
    np.testing.assert_allclose(r["grip_velocity_after"], 0.0, atol=1e-11 * scale)
    # 3. angular momentum about the new handhold is conserved
    np.testing.assert_allclose(r["h_after"], r["h_before"], rtol=1e-11, atol=1e-12)
    assert np.abs(r["h_before"]).max() > 0.1  # and it is not trivially zero
    # 4. a plastic impact loses kinetic energy
    assert np.all(r["t_plus"] <= r["t_minus"] * (1 + 1e-12))
    assert np.all(r["t_plus"] < r["t_minus"])


def test_plastic_impact_is_not_the_fixed_base_map():
    """A swinging robot keeps moving after the grasp (the fixed-base map would return zero)."""
    robot = jb.paper_robot()
    _, dq_post = jb.plastic_impact(
        jb.chain(robot, 0), jb.chain(robot, 1), jnp.array([0.9, -1.5]), jnp.array([2.0, 1.0])
    )
    assert float(jnp.max(jnp.abs(dq_post))) > 0.1


# --------------------------------------------------------------------------- controllers


def oscillator_reference(alpha0, nu0, omega, t):
    """alpha = alpha0 cos(wt) + nu0/w sin(wt) and its first two derivatives (seed eq. 2)."""
    a = alpha0 * jnp.cos(omega * t) + nu0 / omega * jnp.sin(omega * t)
    da = -alpha0 * omega * jnp.sin(omega * t) + nu0 * jnp.cos(omega * t)
    return a, da, -(omega**2) * a


@jax.jit
@functools.partial(jax.vmap, in_axes=(None, None, None, 0, 0))
def _control_gains(robot, p, support, q, dq):
    """The controller's g, read off its torque law (tau is affine in alpha'' with slope 1/g),
    and the closed form of corrected eq. (9) with the reference mass matrix."""
    ctrl = jb.FeedbackLinearization(5.0, 5.0)
    c = jb.chain(robot, support)
    dtau = jax.grad(lambda dda: ctrl.torque(jb.model_terms(c, q, dq), q, dq, 0.3, -0.2, dda))(0.0)
    return 1.0 / dtau, 0.5 * _gain_numerator(p) / jnp.linalg.det(reference_mass_matrix(p, q))


@pytest.mark.parametrize("support", [0, 1])
def test_control_gain_matches_corrected_eq9_and_is_positive(support):
    """g = mbar12 + mbar22/2 = (m1 lc1^2 + m2 (l1^2 - lc2^2) + I1 - I2) / (2 det M) (docs/design.md)."""
    robot, chains = robot_and_chains("paper")
    assert _gain_numerator(PAPER_CHAINS[support]) > 0
    q, dq, _ = random_states(30, 64)
    g_controller, g_closed_form = _control_gains(robot, chains[support], support, q, dq)
    np.testing.assert_allclose(g_controller, g_closed_form, rtol=1e-12)
    assert np.all(np.asarray(g_controller) > 0)


LAM1, LAM2 = 4.0, 7.0
ALPHA0, NU0, OMEGA = -1.2, 0.8, 3.3


def _sync_error(q, dq, t):
    """x = theta' - alpha' + lam1 (theta - alpha), theta = theta1 + theta2/2 (seed eqs. 3-4)."""
    a, da, _ = oscillator_reference(ALPHA0, NU0, OMEGA, t)
    theta, dtheta = q[0] + 0.5 * q[1], dq[0] + 0.5 * dq[1]
    return dtheta - da + LAM1 * (theta - a)


@jax.jit
@functools.partial(jax.vmap, in_axes=(None, None, 0, 0, 0))
def _sync_rates(robot, support, q, dq, t):
    """Central difference of x along the closed-loop vector field (no torque limit), and x."""
    ctrl = jb.FeedbackLinearization(LAM1, LAM2)
    a, da, dda = oscillator_reference(ALPHA0, NU0, OMEGA, t)
    tau = ctrl.torque(jb.model_terms(jb.chain(robot, support), q, dq), q, dq, a, da, dda)
    ddq = jb.forward_dynamics(robot, q, dq, tau, support)
    eps = 1e-6
    x_plus = _sync_error(q + eps * dq, dq + eps * ddq, t + eps)
    x_minus = _sync_error(q - eps * dq, dq - eps * ddq, t - eps)
    return (x_plus - x_minus) / (2 * eps), _sync_error(q, dq, t)


@pytest.mark.parametrize("robot_kind", ["paper", "random-1"])
@pytest.mark.parametrize("support", [0, 1])
def test_feedback_linearization_gives_exponential_sync(robot_kind, support):
    """Along the closed-loop vector field (no torque limit), x' = -lam2 x (seed eq. 7)."""
    robot, _ = robot_and_chains(robot_kind)
    q, dq, _ = random_states(40 + support, 32)
    dx, x = _sync_rates(robot, support, q, dq, 0.13 * jnp.arange(32.0))
    np.testing.assert_allclose(dx, -LAM2 * np.asarray(x), rtol=1e-6, atol=1e-6)
    assert np.sum(np.abs(np.asarray(x)) > 0.1) >= 16  # the states really are off the surface x = 0


def test_sliding_mode_torque_is_eq13():
    ctrl = jb.SlidingMode(lam1=5.0, k0=3.0, c2=0.2, eps=0.01)
    terms = jb.model_terms(jb.chain(jb.paper_robot(), 0), jnp.zeros(2), jnp.zeros(2))
    q, dq, _ = random_states(50, 32)
    alpha, dalpha = 0.4, -1.1
    # two states inside the boundary layer |x| < eps, where sat is linear
    q = np.concatenate([np.asarray(q), [[alpha, 0.0], [alpha - 0.001, 0.002]]])
    dq = np.concatenate([np.asarray(dq), [[dalpha + 0.004, 0.0], [dalpha, 0.0]]])
    x = (dq[:, 0] + 0.5 * dq[:, 1] - dalpha) + 5.0 * (q[:, 0] + 0.5 * q[:, 1] - alpha)
    want = -(3.0 + 0.2 * np.sum(dq * dq, axis=1)) * np.clip(x / 0.01, -1.0, 1.0)
    got = jax.vmap(lambda a, b: ctrl.torque(terms, a, b, alpha, dalpha, 0.0))(q, dq)
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)
    assert np.sum(np.abs(x) < 0.01) == 2 and np.sum(np.abs(x) > 0.01) >= 30


def test_target_dynamics_starts_the_oscillator_from_the_robot():
    ctrl = jb.TargetDynamics(5.0, 5.0)
    setting = ctrl.stride_start(Stride(0.1, 0.2, 3.0), jnp.array([-0.5, 0.4]), jnp.array([1.0, -0.6]))
    assert float(setting.alpha0) == pytest.approx(-0.5 + 0.2)
    assert float(setting.nu0) == pytest.approx(1.0 - 0.3)
    assert float(setting.omega) == 3.0


def test_torque_limit():
    tau = jnp.array([-9.0, -1.0, 0.0, 2.0, 7.0])
    np.testing.assert_array_equal(jb.limit_torque(tau, 4.0), [-4.0, -1.0, 0.0, 2.0, 4.0])
    np.testing.assert_array_equal(jb.limit_torque(tau, jnp.inf), tau)
    smooth = jb.limit_torque(tau, 4.0, smooth=True)
    np.testing.assert_allclose(smooth, 4.0 * np.tanh(np.asarray(tau) / 4.0), rtol=1e-15)


def test_random_robot_is_a_valid_and_different_robot():
    """The random robots used above pass validation and differ from the paper's."""
    for seed in (1, 2, 3, 4, 5):
        robot, _ = random_robot(seed)
        jb.validate_robot(robot)
        assert dataclasses.astuple(robot.links[0]) != dataclasses.astuple(jb.paper_robot().links[0])
