"""Tuning with a tail: the space, the replayed parameter file, the frontier's report and CLI errors.

One tailed task (1 stride, 2.4 s, dt = 4 ms) shared by every test; its rollouts compile once.
"""

import json
import os

import jax.numpy as jnp
import numpy as np
import pytest

import jaxbrach as jb
import tuning
from tuning import _frontier
from tuning.__main__ import main as tuning_main
from tuning._space import TAIL_GAINS, TAIL_SCHEDULE, tail_robot

TAIL = _frontier.tail_of(0.6, 0.5)
TASK = tuning.Task(space=tuning.space("fl", 2, tail=TAIL), strides=1, duration=2.4, u_max=5.0, dt=0.004)


def test_tail_space_values_inverse_and_params():
    sp = TASK.space
    assert sp.gains == ("lam1", "lam2", "kp", "kd") and sp.schedule[-3:] == TAIL_SCHEDULE
    assert sp.dim == 4 + 6 * 2
    seed = tuning.seed_values("fl", 2, tail=True)
    back = sp.values(jnp.asarray(sp.inverse(seed)))
    for name in TAIL_SCHEDULE + TAIL_GAINS:
        np.testing.assert_allclose(np.atleast_1d(back[name]), np.broadcast_to(seed[name], np.shape(np.atleast_1d(back[name]))),
                                   rtol=1e-4, atol=1e-5)
    params = sp.params(back, 0.6, 5.0)
    assert params.robot.tail == jb.Link(*TAIL) and params.tail_u_max == 5.0
    assert isinstance(params.tail_controller, jb.PhaseLockedTail)
    # the equal-mass robot weighs what the two-link robot does
    two = sum(float(link.mass) for link in jb.paper_robot().links)
    equal = tail_robot(TAIL, equal_mass=True)
    assert sum(float(link.mass) for link in equal.links) + float(equal.tail.mass) == pytest.approx(two)


def test_tailed_result_replays_from_its_parameter_file(tmp_path):
    values = tuning.rounded(TASK.space, TASK.space.inverse(tuning.seed_values("fl", 2, tail=True)))
    rec = tuning.record(TASK, values, 0.6, str(tmp_path / "tail.json"))
    doc = json.loads((tmp_path / "tail.json").read_text())
    assert doc["version"] == 2 and doc["robot"]["tail"]["mass"] == 0.6 and doc["q0"] == [0.0, 0.0, 0.0]
    assert doc["tail_controller"]["amplitude"] == values["amplitude"]
    again = tuning.replay(rec["replay"])  # through the CLI's parser, as `jaxbrach run --params`
    assert int(again.strides) == rec["strides"] and jb.FAILURES[int(again.failure)] == rec["failure"]
    assert rec["max_abs_tail_torque"] <= 5.0 + 1e-5 and rec["max_abs_torque"] <= 5.0 + 1e-5
    # the score of the replay is the task's score of the same rollout (the file holds the tail law)
    assert rec["objective"] == pytest.approx(float(tuning.score(TASK, again, jnp.float32(0.6))))


def test_frontier_table_and_figure(tmp_path):
    rows = lambda made: [{"slope": s, "strides": 5 if ok else 2, "success": ok, "failure": "none" if ok else "multi_swing"}  # noqa: E731
                         for s, ok in zip((0.6, 0.9), made)]
    report = {"slopes": [0.6, 0.9], "strides": 5, "beam": 2, "fan": 2, "robots": [
        {"robot": "two-link", "tail": None, "equal_mass": False, "frontier": 0.6, "results": rows((True, False))},
        {"robot": "tail 0.6 kg x 0.5 m", "tail": dict(zip(("mass", "inertia", "length", "com"), TAIL)),
         "equal_mass": False, "frontier": None, "results": rows((False, False))}]}
    _frontier.write(report, str(tmp_path))
    md = (tmp_path / "frontier.md").read_text()
    assert "| two-link | 5 | 2 (multi swing) | **0.6 rad** |" in md and "**none**" in md
    assert os.path.getsize(tmp_path / "frontier.png") > 1000


def test_tail_cli_errors(capsys):
    assert tuning_main(["sweep", "--robot", "tail", "--tail-mass", "-1"]) == 2
    assert "tail robot.tail.mass=-1" in capsys.readouterr().err
    assert tuning_main(["sweep", "--equal-mass"]) == 2
    assert "--equal-mass needs --robot tail" in capsys.readouterr().err
    assert tuning_main(["sweep", "--robot", "tail", "--feedback"]) == 2
    assert "not supported for a robot with a tail" in capsys.readouterr().err
    assert tuning_main(["frontier", "--tails", "0.6"]) == 2
    assert "MASSxLENGTH" in capsys.readouterr().err
    assert tuning_main(["frontier", "--tails", "6x0.5"]) == 2
    assert "below the links' 4.731 kg" in capsys.readouterr().err
    assert tuning_main(["sweep", "--robot", "three-link"]) == 2
    assert "--robot='three-link' is not one of" in capsys.readouterr().err
