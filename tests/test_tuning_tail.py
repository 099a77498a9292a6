"""Tuning with a tail: the space, the replayed parameter file, the frontier's report and CLI errors.

One tailed task (1 stride, 2.4 s, dt = 4 ms) shared by every test; its rollouts compile once.
"""

import dataclasses
import json
import os

import jax.numpy as jnp
import numpy as np
import pytest

import jaxbrach as jb
import tuning
from tuning import _frontier
from tuning.__main__ import main as tuning_main
from tuning._space import TAIL_LAW_SPACES, tail_robot  # the tail's search spaces, tested alone

TAIL = _frontier.tail_of(0.6, 0.5)
TASK = tuning.Task(space=tuning.space("fl", 2, tail=TAIL), strides=1, duration=2.4, u_max=5.0, dt=0.004)


@pytest.mark.parametrize(
    "law, gains, schedule, cls",
    [
        ("phase-locked", ("kp", "kd"), ("amplitude", "phase", "offset"), jb.PhaseLockedTail),
        ("energy-pumping", ("band", "kp", "kd"), ("pump", "target", "offset"), jb.EnergyPumpingTail),
    ],
)
def test_tail_space_values_inverse_and_params(law, gains, schedule, cls):
    sp = tuning.space("fl", 2, tail=TAIL, tail_law=law)
    assert sp.gains == ("lam1", "lam2") + gains and sp.schedule == ("alpha0", "nu0", "omega") + schedule
    assert sp.dim == 2 + len(gains) + 6 * 2
    seed = tuning.seed_values("fl", 2, tail_law=law)
    assert sp.seed().keys() == seed.keys()
    back = sp.values(jnp.asarray(sp.inverse(seed)))
    for name in schedule + gains:
        np.testing.assert_allclose(
            np.atleast_1d(back[name]),
            np.broadcast_to(seed[name], np.shape(np.atleast_1d(back[name]))),
            rtol=1e-4,
            atol=1e-5,
        )
    params = sp.params(back, 0.6, 5.0)
    assert params.robot.tail == jb.Link(*TAIL) and params.tail_u_max == 5.0
    assert type(params.tail_controller) is cls and cls.kind == law
    # the default law keeps the fingerprint checkpoints were written with before the option existed
    assert ("tail_law" in repr(sp)) == (law != "phase-locked")
    # the equal-mass robot weighs what the two-link robot does
    two = sum(float(link.mass) for link in jb.paper_robot().links)
    equal = tail_robot(TAIL, equal_mass=True)
    assert sum(float(link.mass) for link in equal.links) + float(equal.tail.mass) == pytest.approx(two)


@pytest.mark.parametrize(
    "law", [law if k == 0 else pytest.param(law, marks=pytest.mark.slow) for k, law in enumerate(TAIL_LAW_SPACES)]
)
def test_tailed_result_replays_from_its_parameter_file(tmp_path, law):
    task = dataclasses.replace(TASK, space=tuning.space("fl", 2, tail=TAIL, tail_law=law))
    seed = task.space.seed()
    if law == "energy-pumping":  # pumping at the search's edge, so the law's torque matters
        seed = {**seed, "pump": np.array([3.0, -3.0]), "target": np.array([-5.0, -5.0])}
    values = tuning.rounded(task.space, task.space.inverse(seed))
    rec = tuning.record(task, values, 0.6, str(tmp_path / "tail.json"))
    doc = json.loads((tmp_path / "tail.json").read_text())
    assert doc["version"] == 2 and doc["robot"]["tail"]["mass"] == 0.6 and doc["q0"] == [0.0, 0.0, 0.0]
    assert doc["tail_controller"]["kind"] == law
    for name in task.space.law.schedule:
        assert doc["tail_controller"][name] == values[name]
    again = tuning.replay(rec["replay"])  # through the CLI's parser, as `jaxbrach run --params`
    assert int(again.strides) == rec["strides"] and jb.FAILURES[int(again.failure)] == rec["failure"]
    assert rec["max_abs_tail_torque"] <= 5.0 + 1e-5 and rec["max_abs_torque"] <= 5.0 + 1e-5
    # the score of the replay is the task's score of the same rollout (the file holds the tail law)
    assert rec["objective"] == pytest.approx(float(tuning.score(task, again, jnp.float32(0.6))))


def test_without_joint_friction_every_joint_is_frictionless_and_the_file_says_so(tmp_path):
    friction = ("wrist_viscous", "wrist_coulomb", "elbow_viscous", "elbow_coulomb", "tail_viscous", "tail_coulomb")
    base = tuning.space("fl", 2, tail=TAIL)
    free = tuning.space("fl", 2, tail=TAIL, joint_friction=False)
    assert all(getattr(base.robot(), f) > 0 for f in friction if not f.startswith("tail"))
    assert all(getattr(free.robot(), f) == 0 for f in friction)
    assert free.robot().tail == base.robot().tail and free.robot().links == base.robot().links
    # the default's fingerprint is the one checkpoints were written with before the option existed
    assert "joint_friction" not in repr(base) and "joint_friction=False" in repr(free)
    assert tuning.space("fl", 2, joint_friction=False).robot() == jb.without_friction(jb.paper_robot())
    task = dataclasses.replace(TASK, space=free)
    values = tuning.rounded(free, free.inverse(tuning.seed_values("fl", 2, tail_law="phase-locked")))
    rec = tuning.record(task, values, 0.6, str(tmp_path / "free.json"))
    assert jb.load_params(str(tmp_path / "free.json")).robot == free.robot()
    again = tuning.replay(rec["replay"])
    assert int(again.strides) == rec["strides"]


def test_frontier_table_and_figure(tmp_path):
    rows = lambda made: [
        {"slope": s, "strides": 5 if ok else 2, "success": ok, "failure": "none" if ok else "multi_swing"}  # noqa: E731
        for s, ok in zip((0.6, 0.9), made)
    ]
    report = {
        "slopes": [0.6, 0.9],
        "strides": 5,
        "beam": 2,
        "fan": 2,
        "robots": [
            {"robot": "two-link", "tail": None, "equal_mass": False, "frontier": 0.6, "results": rows((True, False))},
            {
                "robot": "tail 0.6 kg x 0.5 m",
                "tail": dict(zip(("mass", "inertia", "length", "com"), TAIL)),
                "equal_mass": False,
                "frontier": None,
                "results": rows((False, False)),
            },
            {
                "robot": "tail 0.6 kg x 0.5 m, frictionless joint",
                "tail": dict(zip(("mass", "inertia", "length", "com"), TAIL)),
                "equal_mass": False,
                "tail_friction": [0.0, 0.0],
                "frontier": 0.9,
                "results": rows((True, True)),
            },
        ],
    }
    stride = {"elbow": 30.0, "tail": 10.0, "friction": -30.0, "impact": -1.0, "lift": 9.0}
    report["robots"][2]["results"][1]["energy"] = [stride, dict(stride, friction=-10.0)]
    _frontier.write(report, str(tmp_path))
    md = (tmp_path / "frontier.md").read_text()
    assert "| two-link | 5 | 2 (multi swing) | **0.6 rad** |" in md and "**none**" in md
    # the energy table sums the strides: 80 J of work, 40 J to friction
    assert "| tail 0.6 kg x 0.5 m, frictionless joint | 0.9 | 5 | 60.0 | 20.0 | -40.0 | -2.0 | 18.0 | 50% |" in md
    assert os.path.getsize(tmp_path / "frontier.png") > 1000


def test_tail_cli_errors(capsys):
    assert tuning_main(["sweep", "--robot", "tail", "--tail-mass", "-1"]) == 2
    assert "--tail-mass=-1 must be a positive finite number" in capsys.readouterr().err
    assert tuning_main(["sweep", "--robot", "tail", "--tail-com", "2"]) == 2
    assert "tail robot.tail.com=2" in capsys.readouterr().err
    assert tuning_main(["sweep", "--equal-mass"]) == 2
    assert "--equal-mass needs --robot tail" in capsys.readouterr().err
    assert tuning_main(["sweep", "--robot", "tail", "--feedback"]) == 2
    assert "not supported for a robot with a tail" in capsys.readouterr().err
    assert tuning_main(["frontier", "--tails", "0.6"]) == 2
    assert "MASSxLENGTH" in capsys.readouterr().err
    assert tuning_main(["frontier", "--frictionless", "0.6x"]) == 2
    assert "MASSxLENGTH" in capsys.readouterr().err
    assert tuning_main(["frontier", "--tails", "6x0.5"]) == 2
    assert "below the links' 4.731 kg" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        tuning_main(["sweep", "--robot", "three-link"])
    assert "invalid choice: 'three-link' (choose from 'two-link', 'tail')" in capsys.readouterr().err
    assert tuning_main(["sweep", "--tail-law", "energy-pumping"]) == 2
    assert "--tail-law=energy-pumping needs --robot tail" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # argparse's own message names the choices
        tuning_main(["frontier", "--tail-law", "spinning"])
    assert "invalid choice: 'spinning' (choose from 'phase-locked', 'energy-pumping')" in capsys.readouterr().err
    with pytest.raises(jb.InputError, match="tail_law='spinning' is not one of: phase-locked, energy-pumping"):
        tuning.space("fl", 2, tail=TAIL, tail_law="spinning")
    with pytest.raises(jb.InputError, match="tail_law='energy-pumping' needs a tail"):
        tuning.space("fl", 2, tail_law="energy-pumping")


@pytest.mark.slow
def test_energy_budget_balances_power_and_friction_only_dissipates(tmp_path):
    # climb-tail-fl's first two strides; without friction the motors' work is the energy gain
    sc = jb.scenario("climb-tail-fl")
    sc = sc.replace(config=dataclasses.replace(sc.config, duration=3.6, target_strides=2))
    budgets = {}
    for friction in (True, False):
        robot = jb.paper_robot(friction=friction, tail=sc.robot.tail)
        path = str(tmp_path / f"friction-{friction}.json")
        jb.save_params(path, sc.replace(robot=robot))
        budgets[friction] = _frontier.energy_budget(path)["strides"]
    for k in budgets[False]:
        work = abs(k["elbow"]) + abs(k["tail"])
        assert work > 1.0 and abs(k["friction"]) <= 1e-3 * work + 1e-3, k
    rough = [k for k in budgets[True] if k["duration"] > 0]
    assert len(rough) >= 2 and rough[0]["grasped"] and rough[1]["grasped"]
    for k in rough:
        assert k["friction"] < -0.5, k  # the joints' friction takes energy, never gives it
        # the energy residual is the friction torques' work, integrated joint by joint
        assert all(j <= 1e-6 for j in k["joints"]) and len(k["joints"]) == 3
        assert sum(k["joints"]) == pytest.approx(k["friction"], rel=0.01, abs=0.05)
        assert abs(k["tail"]) > 0.1 and k["impact"] <= 0.05, k
        if k["grasped"]:  # the handhold moved up the 0.6 rad member, and the lift is M g rise
            assert k["rise"] > 0 and k["lift"] == pytest.approx(5.031 * 9.81 * k["rise"], rel=1e-3)
