"""``python -m tuning harden``: a plan law tuned over perturbed robots by Adam (reverse mode through
the closed loop) and by the elitist ES, on one budget; its files hold what it reports, its
gradient is the finite difference of its objective, bad options are refused before any work.
The tuning runs compile closed-loop rollouts (30-45 s on a fresh 2-core machine): slow tier."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxbrach as jb
import tuning
from tuning.__main__ import main as tuning_main
from tuning._harden import Hardening, closed_loop, harden

SMALL = Hardening(budget=12, samples=2, population=2, keep=2, points=2, curve=4, holdout=4)


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory):
    """The shipped 0.85625 rad plan's law on its first stride only (2 s at 2 ms): small enough to
    differentiate through in seconds, and its first stride is the plan's own."""
    sc = jb.scenario("climb-plan-0.85625")
    short = sc.replace(config=dataclasses.replace(sc.config, dt=2e-3, duration=2.0, target_strides=1))
    path = str(tmp_path_factory.mktemp("plan") / "plan.json")
    jb.save_params(path, short)
    return path


def _spends_its_budget_and_keeps_its_best(report, method, points):
    """``points``: the rollouts spent at each point of the curve after the start."""
    r = report["methods"][method]
    assert r["rollouts"] == points[-1]
    curve = r["curve"]
    assert [p["rollouts"] for p in curve] == [0, *points]
    trained = [p["train_j"] for p in curve[1:]]
    assert trained == sorted(trained) and r["train_j"] == trained[-1]  # the best by training J, never worse


@pytest.fixture(scope="module")
def retimed_file(plan_file, tmp_path_factory):
    """``plan_file``'s law re-timed by the state (``retime=0.5``)."""
    sc = jb.load_params(plan_file)
    path = str(tmp_path_factory.mktemp("retimed") / "plan.json")
    jb.save_params(path, sc.replace(controller=dataclasses.replace(sc.controller, retime=0.5)))
    return path


@pytest.fixture(scope="module")
def es_report(retimed_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("harden")
    return harden(retimed_file, SMALL, out=str(out), methods=("es",), progress=False), out


@pytest.mark.slow
def test_the_es_spends_its_budget_and_keeps_its_best(es_report):
    report, out = es_report
    # 3 generations of 2 candidates x 2 draws; the points: the first generation past each half
    _spends_its_budget_and_keeps_its_best(report, "es", [8, 12])
    assert json.loads((out / "harden.json").read_text())["methods"].keys() == {"es"}
    assert (out / "harden.png").stat().st_size > 10_000


@pytest.mark.slow
def test_the_file_is_the_tuned_law_and_its_study_holds_it_out(es_report, retimed_file):
    """The written law differs from the start only in its torque knots and a scale per stride on
    its gains (its re-timing kept); the Monte-Carlo study of the file (`jaxbrach montecarlo
    --params`) gives the held-out count the report states."""
    report, _ = es_report
    start, r = jb.load_params(retimed_file), report["methods"]["es"]
    tuned = jb.load_params(r["params_file"])
    gain, before = np.asarray(tuned.controller.gain), np.asarray(start.controller.gain)
    rows = np.arange(len(before))
    largest = np.abs(before).reshape(len(before), -1).argmax(axis=1)
    scale = gain.reshape(len(gain), -1)[rows, largest] / before.reshape(len(before), -1)[rows, largest]
    np.testing.assert_allclose(gain, before * scale[:, None, None, None], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(tuned.controller.reference, start.controller.reference)
    np.testing.assert_array_equal(tuned.controller.duration, start.controller.duration)
    assert tuned.controller.retime == start.controller.retime == 0.5
    assert tuned.controller.torque.shape == start.controller.torque.shape
    assert tuned.provenance["method"] == "es" and tuned.provenance["rollouts"] == r["rollouts"]
    study = jb.Study(scenario=tuned, n=4, seed=SMALL.holdout_seed, design="random", axes=jb.parse_axes(SMALL.robust))
    (tally,) = jb.run_study(study, progress=False, share_compile=True).tallies["plan"]
    assert tally.successes == r["heldout"]["successes"]


def test_a_delay_among_the_draws_gets_the_studys_buffer(plan_file):
    """The config a tuner's rollouts of delayed draws need keeps the buffer the Monte-Carlo study
    keeps for the same axes; without a delay the config is left as it is."""
    sc = jb.load_params(plan_file)
    config, delayed = sc.config, jb.parse_axes("q0=0.016,delay=0.04")
    buffered = jb.draw_config(config, delayed)
    assert buffered.max_delay_steps == round(0.04 / config.dt) + 1 == 21
    assert buffered.max_delay_steps == jb.Study(scenario=sc, axes=delayed).config.max_delay_steps
    assert jb.draw_config(config, jb.parse_axes("q0=0.016")) is config
    task = tuning.Task(space=tuning.space("fl", 2), strides=2, duration=3.2, u_max=5.0, dt=0.004, robust=delayed)
    assert task.config().max_delay_steps == round(0.04 / 0.004) + 1  # the robust sweep's rollouts too


@pytest.mark.slow
def test_the_tuners_rollouts_of_delayed_draws_are_the_studys(plan_file, tmp_path):
    """With a delay among its perturbations, harden's own rollouts of its held-out draws (the
    curve's start) climb as many as the Monte-Carlo study of the same draws (the held-out
    figure); in the scenario's own config (no buffer) the delay would not act, and fewer fail."""
    delayed = dataclasses.replace(SMALL, robust="q0=0.016,delay=0.1", curve=16, holdout=16)
    report = harden(plan_file, delayed, out=str(tmp_path), methods=("es",), progress=False)
    climbed = report["start"]["heldout"]["successes"]
    assert round(report["start"]["curve"] * 16) == climbed
    sc, axes = jb.load_params(plan_file), jb.parse_axes(delayed.robust)
    draws = jb.draw_batch(sc, axes, 16, delayed.holdout_seed)
    summaries, _, zero = closed_loop(sc, draws)
    unbuffered = summaries(zero, draws, sc.config)
    assert int(np.sum(unbuffered.success)) != climbed  # these draws tell a delay from none


def test_cli_refuses_bad_options_before_any_work(plan_file, tmp_path, capsys):
    out = str(tmp_path / "o")
    refused = {
        "--method='adam'": ["--method", "adam"],
        "--budget=8 must be an integer >= 256": ["--budget", "8"],
        "--sigma1=0.5 must be <= --sigma0=0.3": ["--sigma1", "0.5"],
        "--samples=0": ["--samples", "0"],
        "--lr": ["--lr", "-1"],
        "unknown": ["--robust", "mass=0.05,wind=1"],
        "--holdout-seed=7 must differ from --seed": ["--seed", "7", "--holdout-seed", "7"],
    }
    for message, extra in refused.items():
        assert tuning_main(["harden", plan_file, "--out", out, *extra]) == 2, extra
        assert message in capsys.readouterr().err, extra
    not_a_plan = str(tmp_path / "fl.json")
    jb.save_params(not_a_plan, jb.scenario("climb-fl"))
    assert tuning_main(["harden", not_a_plan, "--out", out]) == 2
    assert "is not a plan-tracking law" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
@pytest.mark.parametrize("retime", [0.0, 1.0])
def test_the_gradient_is_the_finite_difference_of_the_objective(plan_file, retime):
    """Reverse mode through the closed loop (checkpointed, grasps included) against a central
    difference of the same objective along a random direction, in float64; the clock law and
    the law re-timed by the state."""
    sc = jb.load_params(plan_file)
    sc = sc.replace(controller=dataclasses.replace(sc.controller, retime=retime))
    train = jb.draw_batch(sc, jb.parse_axes(SMALL.robust), 2, 0)
    _, objective, zero = closed_loop(sc, train, jnp.float64)
    reverse = dataclasses.replace(sc.config, checkpoint=True)
    grad = jax.grad(lambda theta: objective(theta, reverse)[0])(zero)
    rng = np.random.default_rng(3)
    direction = jax.tree.map(lambda x: jnp.asarray(rng.normal(size=x.shape)), zero)
    along = jax.jit(lambda t: objective(jax.tree.map(lambda z, d: z + t * d, zero, direction), sc.config)[0])
    h = 1e-5
    difference = (along(h) - along(-h)) / (2 * h)
    derivative = sum(jnp.vdot(g, d) for g, d in zip(jax.tree.leaves(grad), jax.tree.leaves(direction)))
    assert abs(float(derivative)) > 1e-6  # the direction moves the objective
    np.testing.assert_allclose(float(derivative), float(difference), rtol=1e-4)


@pytest.mark.slow
def test_adam_spends_its_budget_and_keeps_its_best(plan_file, tmp_path):
    report = harden(plan_file, SMALL, out=str(tmp_path), methods=("gradient",), progress=False)
    _spends_its_budget_and_keeps_its_best(report, "gradient", [6, 12])  # 6 steps of 2 draws
