"""The settling grasp (``SimConfig(impact="settle")``) and the target-dynamics climb it enables
(the ``brachiate-td`` scenario).

Three compiles: the scenario traced, batched over two oscillator schedules (its own, and one off
the symmetry condition); its first stride under ``"arrest"``; the scenario on a ladder. Expected
values come from the mirror symmetry of the seed's argument and the world's geometry, not from
re-running the code under test.
"""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxbrach as jb
from jaxbrach.physics.dynamics import reach

TD = jb.scenario("brachiate-td")
STRIDE = 0.6  # m, the start's gripper distance: both grippers on the member, links of 0.5 m
OFF = 1.1  # factor on omega that breaks the symmetry condition


@pytest.fixture(scope="module")
def traced():
    """The scenario's rollout with its own schedule (0) and with omega times OFF (1): summary and trace."""
    params = TD.params()
    batch = jax.tree.map(lambda x: jnp.stack([jnp.asarray(x)] * 2), params)
    omega = jnp.stack([TD.oscillator.omega, OFF * TD.oscillator.omega])
    batch = dataclasses.replace(batch, oscillator=dataclasses.replace(batch.oscillator, omega=omega))
    q0 = np.tile(np.asarray(TD.q0), (2, 1))
    config = dataclasses.replace(TD.config, output="trace")
    return jax.device_get(jb.simulate(config, batch, q0, params_batched=True))


@pytest.fixture(scope="module")
def climbs(traced):
    return traced[0]


def test_the_schedule_meets_the_symmetry_condition_the_notes_give(traced):
    """The scenario's notes choose omega so that the arm hangs straight down (theta2 = 0) when
    theta crosses 0 on the way forward: the instant about which a mirrored stride is symmetric.
    Checked in every stride, against the off schedule, where the arm is far from straight."""
    _, trace = traced
    crossings = []
    for b in range(2):
        theta, theta2, stride = trace.theta[b], trace.q[b, :, 1], trace.stride[b]
        up = np.flatnonzero((theta[:-1] < 0) & (theta[1:] >= 0) & (stride[:-1] == stride[1:]))
        frac = -theta[up] / (theta[up + 1] - theta[up])
        crossings.append(theta2[up] + frac * (theta2[up + 1] - theta2[up]))
    assert len(crossings[0]) == 8  # one forward crossing per stride
    np.testing.assert_array_less(np.abs(crossings[0]), 0.01)
    assert abs(crossings[1][0]) > 0.1


def test_the_start_holds_the_member_with_both_hands():
    c = jb.chain(TD.robot, 0)
    gripper = np.asarray(jb.points(c, jnp.asarray(TD.q0)).gripper)
    np.testing.assert_allclose(gripper, [-STRIDE, 0.0], atol=1e-12)


def test_target_dynamics_makes_mirrored_strides(climbs):
    """Each stride starts from a two-hand hold at rest, at ``STRIDE`` behind the handhold (the
    previous stride's length), and TD restarts its oscillator there: its target
    ``theta = theta0 cos(omega t)`` is reverse-time symmetric, so at the symmetry omega the swing
    ends at rest at the mirror point, ``STRIDE`` ahead on the member. The grasp fires where the
    returning gripper enters the capture band, ``capture_tol`` below that point, and the hand is
    seated straight above; with the path there within 45 degrees of vertical (checked below from
    the start's acceleration, which the arrival mirrors) that moves the grasp off the mirror by
    at most ``capture_tol``. The test allows that much only: the wrist friction, which breaks the
    time symmetry, and omega's rounding must stay inside it too."""
    tol = float(TD.world.capture_tol)
    own = jax.tree.map(lambda x: x[0], climbs)
    assert bool(own.success) and int(own.strides) == 8
    points = np.asarray(own.grasp_points)
    np.testing.assert_array_equal(points[:, 1], 0.0)  # every hand seated on the level member
    starts = np.concatenate([[STRIDE], np.asarray(own.stride_lengths)[:-1]])  # each stride's start distance
    np.testing.assert_array_less(np.abs(np.asarray(own.stride_lengths) - starts), tol)
    # off the symmetry condition the same controller overshoots the mirror point by far more
    off = jax.tree.map(lambda x: x[1], climbs)
    assert float(off.stride_lengths[0]) - STRIDE > 5 * tol


def test_on_a_level_ladder_every_stride_passes_within_a_centimetre_of_the_mirror_point():
    """Rungs 0.6 m apart, the start's gripper 0.6 m behind the first: a grasp needs the gripper
    within ``capture_radius`` = 1 cm of the next rung, the mirror of the stride's start (the
    previous rung, where the settled hand holds). The hand is seated on each rung."""
    ladder = jb.ladder(STRIDE, 0.0, rungs=9, capture_radius=0.01)
    sc = TD.replace(world=ladder)
    s = jb.simulate(sc.config, sc.params(), np.asarray(sc.q0))
    assert bool(s.success) and int(s.strides) == 8
    np.testing.assert_allclose(np.asarray(s.grasp_points), np.asarray(ladder.rungs[1:]), atol=1e-6)


def test_the_swing_leaves_the_member_within_45_degrees_of_vertical():
    """The gripper's acceleration at the start (at rest: ``J(q) q''``), under TD's torque."""
    c = jb.chain(TD.robot, 0)
    q, dq = jnp.asarray(TD.q0), jnp.zeros(2)
    theta = q[0] + 0.5 * q[1]
    omega = TD.oscillator.omega[0]
    terms = jb.model_terms(c, q, dq)
    tau = TD.controller.torque(terms, q, dq, theta, 0.0, -(omega**2) * theta)
    qdd = jb.forward_dynamics(TD.robot, q, dq, tau)
    jacobian = jax.jacfwd(lambda x: jb.points(c, x).gripper)(q)
    ax, ay = np.asarray(jacobian @ qdd)
    assert ay < 0 and abs(ax) < abs(ay), (ax, ay)


def test_settling_seats_the_hand_and_leaves_the_grasp_itself_unchanged(climbs):
    """Against ``"arrest"`` on the first stride: the same grasp time and x, the hand moved from
    the capture band's edge (``-capture_tol``) onto the member; the robot then at rest."""
    config = dataclasses.replace(TD.config, target_strides=1, duration=1.0, impact="arrest")
    arrest = jb.simulate(config, TD.params(), np.asarray(TD.q0))
    own = jax.tree.map(lambda x: x[0], climbs)
    assert float(arrest.grasp_times[0]) == float(own.grasp_times[0])
    assert float(arrest.grasp_points[0, 0]) == float(own.grasp_points[0, 0])
    np.testing.assert_allclose(float(arrest.grasp_points[0, 1]), -float(TD.world.capture_tol), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(own.final_dq), 0.0)


def test_reach_puts_the_gripper_on_the_target_on_the_same_elbow_branch():
    c = jb.chain(jb.paper_robot(), 1)
    for q_branch, target in (((0.3, 1.2), (0.45, -0.2)), ((-0.4, -1.9), (-0.6, 0.01)), ((0.1, 0.5), (0.0, -0.9))):
        q = reach(c, jnp.asarray(q_branch), jnp.asarray(target))
        np.testing.assert_allclose(np.asarray(jb.points(c, q).gripper), target, atol=1e-6)
        assert np.sign(float(q[1])) == np.sign(q_branch[1])


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (dict(impact="settled"), r"impact='settled' is not one of: plastic, arrest, settle"),
        (dict(robot=jb.paper_robot(tail=jb.Link(0.3, 0.3 * 0.05**2, 0.5, 0.5)), q0=(0.0, 0.0, 0.0)), r"two-link"),
        (
            dict(
                robot=jb.Acrobot(m1=0.5, m2=0.6, l1=0.2, l2=0.3, r1=0.2, r2=0.26, I1=0.03, I2=0.05),
                world=jb.FreeWorld(),
                q0=(0.1, 0.0),
            ),
            r"two-link",
        ),
    ],
)
def test_bad_settle_settings_are_refused_before_compiling(change, message):
    config = dict(impact=change.pop("impact")) if "impact" in change else {}
    sc = TD.replace(config=dataclasses.replace(TD.config, **config), **change)
    with pytest.raises(jb.InputError, match=message):
        sc.validate()


def test_a_settling_scenario_is_saved_as_version_4_and_refused_in_an_older_one(tmp_path):
    path = tmp_path / "td.json"
    jb.save_params(path, TD)
    doc = json.loads(path.read_text())
    assert doc["version"] == 4 and doc["sim"]["impact"] == "settle"
    assert jb.load_params(path).config == TD.config
    doc["version"] = 3
    path.write_text(json.dumps(doc))
    with pytest.raises(jb.InputError, match=r"sim\.impact: 'settle' came with version 4"):
        jb.load_params(path)
