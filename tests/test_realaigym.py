"""RealAIGym's acrobot in jaxbrach: the plant against a Lagrangian derivation, the switch, and
(slow) the scorecard against the leaderboard's published numbers and their simulator's levels."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxbrach as jb
from jaxbrach.physics.acrobot import Acrobot, AcrobotBody, acrobot_terms
from jaxbrach.physics.body import body_of
from jaxbrach.studies import realaigym as rg

ROBOT = Acrobot(m1=0.52, m2=0.63, l1=0.2, l2=0.3, r1=0.2, r2=0.26, I1=0.032, I2=0.051, b1=0.01, b2=-0.02,
                cf1=0.1, cf2=-0.15, Ir=8e-5, gr=6.0)  # fmt: skip


@jax.jit  # one compile for both states, not eager autodiff op by op
def _lagrangian_terms(a, q, dq):
    """``M`` and ``N`` from the energies (inertias about the joints; the rotor as their model)."""

    def kinetic(q, dq):
        w2 = dq[0] + dq[1]
        link1 = 0.5 * a.I1 * dq[0] ** 2
        link2 = 0.5 * a.m2 * a.l1**2 * dq[0] ** 2 + a.m2 * a.l1 * a.r2 * jnp.cos(q[1]) * dq[0] * w2 + 0.5 * a.I2 * w2**2
        rotor = 0.5 * a.Ir * ((a.gr * dq[1] - dq[0]) ** 2 + a.gr**2 * dq[0] ** 2)
        return link1 + link2 + rotor

    def potential(q):
        return -a.g * ((a.m1 * a.r1 + a.m2 * a.l1) * jnp.cos(q[0]) + a.m2 * a.r2 * jnp.cos(q[0] + q[1]))

    m = jax.hessian(kinetic, 1)(q, dq)
    coriolis = jax.jacfwd(jax.grad(kinetic, 1), 0)(q, dq) @ dq - jax.grad(kinetic, 0)(q, dq)
    friction = jnp.array([a.b1, a.b2]) * dq + jnp.array([a.cf1, a.cf2]) * jnp.arctan(100.0 * dq)
    return m, coriolis + jax.grad(potential)(q) + friction


@pytest.mark.parametrize("q, dq", [((0.3, -1.1), (2.0, -0.7)), ((3.0, 0.4), (-0.01, 0.003))])
def test_the_acrobot_is_the_lagrangian_of_its_energies(q, dq):
    q, dq = jnp.asarray(q, float), jnp.asarray(dq, float)
    t = jax.jit(acrobot_terms)(ROBOT, q, dq)
    m, n = _lagrangian_terms(ROBOT, q, dq)
    np.testing.assert_allclose([t.m11, t.m12, t.m22], [m[0, 0], m[0, 1], m[1, 1]], rtol=1e-5)
    np.testing.assert_allclose([t.n1, t.n2], n, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(
        jb.forward_dynamics(ROBOT, q, dq, 0.7), jnp.linalg.solve(m, jnp.array([0, 0.7]) - n), rtol=1e-4
    )
    assert body_of(ROBOT) is AcrobotBody


def test_the_switch_to_lqr_latches():
    ctrl = rg.SwitchedTracking(
        duration=1.0,
        reference=jnp.zeros((2, 4)),
        torque=jnp.ones(2),
        gain=jnp.zeros((2, 4)),
        goal=jnp.array([np.pi, 0, 0, 0]),
        switch_box=jnp.array([0.1, 0.1, 0.5, 0.5]),
        lqr_gain=jnp.array([10.0, 0, 0, 0]),
        lqr_cost=jnp.eye(4),
        cost_cut=1.0,
        u_limit=6.0,
    )
    mode = jnp.int32(0)
    near, far = (jnp.array([np.pi + 0.05, -0.05]), jnp.zeros(2)), (jnp.zeros(2), jnp.zeros(2))
    assert int(ctrl.switch(mode, *far)) == 0 and int(ctrl.switch(mode, *near)) == 1
    assert int(ctrl.switch(jnp.int32(1), *far)) == 1  # never undone
    np.testing.assert_allclose(ctrl.motor_torques(*near, 0, 0.5, mode=1), [-0.5], rtol=1e-6)  # -K (q1 - pi)
    np.testing.assert_allclose(ctrl.motor_torques(*far, 0, 0.5, mode=0), [1.0])  # the feed-forward
    np.testing.assert_allclose(ctrl.motor_torques(*far, 0, 0.5, mode=1), [0.0])  # beyond the cost-to-go cut


@pytest.mark.slow
def test_the_tvlqr_scorecard_is_the_leaderboards():
    doc = rg.scorecard("realaigym-acrobot-tvlqr")
    ours, published = doc["scores"]["tvlqr"], rg.PUBLISHED["tvlqr"]
    assert abs(ours["total"] - published["total"]) <= 0.05
    for name, c in ours["criteria"].items():
        assert abs(c["score"] - published[name]) <= 0.10, name


# (criterion, parameter, level index, success) from their own simulator (benchmarks/realaigym_levels.py)
# measured 2026-12-16 on their code (commit 1e8544e of double_pendulum), benchmarks/RESULTS.md
THEIRS = (
    ("model", "Ir", 11, 1),
    ("model", "Ir", 12, 0),
    ("model", "b1", 8, 0),
    ("model", "cf1", 10, 1),
    ("model", "cf1", 11, 0),
    ("torque_response", None, 20, 0),
    ("delay", None, 3, 1),
    ("delay", None, 4, 0),
)


@pytest.mark.slow
def test_deterministic_levels_agree_with_their_simulator():
    rows = rg.leaderboard_levels(rg.design_c1())
    chosen = [[r for r in rows if r[0] == c and r[1] == p][i] for c, p, i, _ in THEIRS]
    got = [w for _, w in rg.run_levels("tvlqr", chosen)]
    assert got == [s for *_, s in THEIRS]
