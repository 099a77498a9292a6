"""The tuning package: objective, its gradient on failed strides, resume, a tiny sweep, replay.

Every test shares one small task (2 strides, 3.2 s, dt = 4 ms), the one the tiny sweep builds,
so the rollout is compiled once per kind (values, forward-mode gradients, single replay).
"""

import dataclasses
import io
import json
import os
import shlex
from contextlib import redirect_stdout

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxbrach as jb
import tuning
from jaxbrach import cli
from tuning.__main__ import main as tuning_main
from tuning.__main__ import parse_slopes
from tuning._curriculum import Beam, curriculum  # the curriculum's levels, tested alone
from tuning._optimize import per_row  # the per-row optimiser step, tested alone

TASK = tuning.Task(space=tuning.space("fl", 2), strides=2, duration=3.2, u_max=5.0, dt=0.004)
SEED_Z = TASK.space.inverse(tuning.seed_values("fl", 2))


def _summary(strides, success, failure, margin, k=2):
    nan = jnp.full((k,), jnp.nan)
    return jb.Summary(
        strides=jnp.asarray(strides),
        grasp_times=nan,
        grasp_points=jnp.full((k, 2), jnp.nan),
        stride_lengths=nan,
        success=jnp.asarray(success),
        failure=jnp.asarray(failure),
        end_time=jnp.asarray(3.0),
        climb=jnp.asarray(0.0),
        max_abs_torque=jnp.asarray(5.0),
        best_margin=jnp.asarray(margin),
        swings=jnp.zeros((k,), jnp.int32),
        final_q=jnp.zeros(2),
        final_dq=jnp.zeros(2),
    )


def test_score_orders_outcomes():
    timeout, strike = jb.FAILURES.index("timeout"), jb.FAILURES.index("elbow_strike")
    j = lambda *a: float(tuning.score(TASK, _summary(*a), 0.1))  # noqa: E731
    assert j(1, False, timeout, -0.001) > j(1, False, timeout, -0.05) > j(0, False, timeout, -0.0001)
    assert j(1, False, timeout, -0.02) > j(1, False, strike, -0.02)  # strike penalty
    assert j(1, False, strike, -0.3) > j(0, False, timeout, -1e-6)  # a stride made beats none
    assert np.isfinite(j(0, False, jb.FAILURES.index("non_finite"), float("nan")))


def test_space_bounds_and_inverse():
    sp = TASK.space
    for z in (np.full(sp.dim, -40.0), np.full(sp.dim, 40.0), np.zeros(sp.dim)):
        v = sp.values(jnp.asarray(z, jnp.float32))
        for name, i in sp.entries:
            lo, hi, _ = tuning.BOUNDS[name]
            x = float(np.atleast_1d(v[name])[i])
            assert lo - 1e-6 * abs(lo) <= x <= hi + 1e-6 * abs(hi), (name, x)  # float32 rounding
    back = sp.values(jnp.asarray(SEED_Z))
    assert float(back["lam1"]) == pytest.approx(5.0, rel=1e-5)
    np.testing.assert_allclose(back["nu0"], [1.3, 1.3], rtol=1e-5)
    np.testing.assert_allclose(back["alpha0"], [-1.8, -1.8], rtol=1e-5)


@pytest.mark.slow
def test_gradient_finite_nonzero_on_failing_stride():
    """On 0.4 rad the seed's parameters fail the first stride (J = w exp(margin / scale) < 1):
    dJ/dz is finite and non-zero, and a small step along it raises J (an ascent direction).
    (J is only piecewise smooth here, since ``best_margin`` is a maximum over step ends, so a
    central difference matches the derivative only on a scale below the kinks.)"""
    slope = 0.4
    z = np.stack([SEED_Z, SEED_Z])
    g, value, success = tuning.gradients(TASK, z, [slope, slope])
    assert not success.any() and 0.0 < value[0] < 1.0  # no stride made
    assert np.all(np.isfinite(g)) and np.linalg.norm(g[0]) > 1e-2
    u = g[0] / np.linalg.norm(g[0])
    j, _ = tuning.values(TASK, np.stack([SEED_Z + 1e-3 * u, SEED_Z]), [slope, slope])
    assert j[1] == pytest.approx(value[0], abs=1e-6)
    assert j[0] > j[1]


@pytest.mark.slow
def test_resume_gives_the_uninterrupted_result(tmp_path):
    settings = tuning.Settings(iterations=4, lr=0.1, checkpoint_every=1)
    slopes = np.array([0.1, 0.4], np.float32)
    z0 = np.stack([SEED_Z, SEED_Z + 0.3])
    whole = tuning.gradient_tune(TASK, slopes, z0, settings, progress=False)
    path = str(tmp_path / "adam.npz")
    part = tuning.gradient_tune(
        TASK, slopes, z0, settings, checkpoint=path, fingerprint="t", progress=False, stop_after=2
    )
    assert part["iterations"] == 2 and not part["done"]
    resumed = tuning.gradient_tune(TASK, slopes, z0, settings, checkpoint=path, fingerprint="t", progress=False)
    assert resumed["iterations"] == 4
    for key in ("best_z", "best_value", "history"):
        np.testing.assert_array_equal(resumed[key], whole[key])
    assert np.all(np.diff(np.fmax.accumulate(whole["history"], axis=0), axis=0) >= 0)
    with pytest.raises(jb.InputError, match="different run"):
        tuning.gradient_tune(TASK, slopes, z0, settings, checkpoint=path, fingerprint="other", progress=False)


@pytest.mark.slow
def test_tiny_global_sweep_end_to_end_and_replay(tmp_path):
    out = str(tmp_path / "sweep")
    argv = [
        "sweep",
        "--search",
        "global",
        "--robust",
        "none",
        "--no-compare",
        "--holdout",
        "0",
        "--slopes",
        "0.1",
        "--strides",
        "2",
        "--restarts",
        "2",
        "--iterations",
        "3",
        "--dt",
        "0.004",
        "--duration",
        "3.2",
        "--file-dt",
        "0.004",
        "--out",
        out,
        "--json",
        "--quiet",
    ]
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert tuning_main(argv) == 0
    report = json.loads(buf.getvalue())
    for name in ("sweep.json", "sweep.csv", "sweep.md", "sweep.png", os.path.join("nominal", "adam.npz")):
        assert os.path.getsize(os.path.join(out, name)) > 0
    (res,) = report["results"]
    assert {
        "slope",
        "params",
        "strides",
        "mean_stride",
        "climb_rate",
        "max_abs_torque",
        "replay",
        "params_file",
    } <= set(res)
    assert res["replay"] == f"jaxbrach run --params {res['params_file']}"
    assert report["budget"]["rollouts_per_slope"] == 2 * 2 * 3
    # the tuner never returns worse than the seed's parameters, which it starts from
    assert res["objective"] >= res["seed_objective"] - 1e-5
    assert res["max_abs_torque"] <= 5.0 + 1e-5
    # the parameter file, through jaxbrach's own CLI, gives the same strides
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert cli.main(shlex.split(res["replay"])[1:] + ["--json"]) == 0
    run = json.loads(buf.getvalue())
    assert run["strides"] == res["strides"]
    np.testing.assert_allclose(run["stride_lengths"], res["stride_lengths"], atol=1e-6)
    # rerunning with the finished checkpoint resumes instead of retuning: same report
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert tuning_main(argv) == 0
    assert json.loads(buf.getvalue())["results"] == report["results"]


def test_cli_input_errors(capsys):
    assert parse_slopes("0.1:0.6:0.05")[-1] == pytest.approx(0.6)
    assert len(parse_slopes("0.1:0.6:0.05")) == 11
    assert tuning_main(["sweep", "--slopes", "0.1:x:0.1"]) == 2
    assert "tuning: error: --slopes" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # argparse's own one-line message names the choices
        tuning_main(["sweep", "--slopes", "0.1", "--controller", "pid"])
    assert "invalid choice: 'pid' (choose from 'fl', 'smc')" in capsys.readouterr().err


def test_continuation_centres_come_from_the_best_result_just_below():
    from tuning._arms import centers  # noqa: PLC0415 (the sweep's start points, tested alone)

    sp = TASK.space
    seed = SEED_Z
    a = {**tuning.seed_values("fl", 2), "lam1": 2.0}
    b = {**tuning.seed_values("fl", 2), "lam1": 9.0}
    previous = {
        "results": [{"slope": 0.1, "objective": 6.5, "params": a}, {"slope": 0.3, "objective": 3.0, "params": b}]
    }
    out = centers(sp, [0.05, 0.15, 0.3, 0.35, 0.5], previous, seed)
    lam1 = [float(sp.values(jnp.asarray(z))["lam1"]) for z in out]
    # 0.05: nothing below -> seed; 0.15: 0.1 within reach; 0.3 and 0.35: 0.1 is out of reach,
    # 0.3 is the best left; 0.5: nothing within 0.1 rad below -> seed
    np.testing.assert_allclose(lam1, [5.0, 2.0, 9.0, 9.0, 5.0], rtol=1e-4)


def _sweep_json(argv):
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert tuning_main(argv) == 0
    return json.loads(buf.getvalue())


@pytest.mark.slow
def test_tiny_curriculum_sweep_end_to_end_and_resume(tmp_path):
    """The default search, robust with stride feedback: a per-stride schedule tuned stride by
    stride (single-swing strides) on a training batch, written as parameter files at the file's
    step, replayed through ``jaxbrach run --params``, held out through the Monte-Carlo runner;
    and an interrupted curriculum resumed."""
    out = str(tmp_path / "sweep")
    argv = [
        "sweep",
        "--slopes",
        "0.1",
        "--strides",
        "2",
        "--beam",
        "2",
        "--fan",
        "4",
        "--restarts",
        "1",
        "--iterations",
        "2",
        "--samples",
        "2",
        "--generations",
        "2",
        "--population",
        "3",
        "--feedback",
        "--no-compare",
        "--holdout",
        "6",
        "--dt",
        "0.004",
        "--duration",
        "3.2",
        "--file-dt",
        "0.002",
        "--out",
        out,
        "--json",
        "--quiet",
    ]
    report = _sweep_json(argv)
    for name in (
        "sweep.json",
        "sweep.csv",
        "sweep.md",
        "sweep.png",
        "curriculum/gradient.npz",
        "curriculum/random.npz",
        "curriculum/adam-1.npz",
        "feedback/polish-gradient.npz",
        "feedback/polish-random.npz",
        "params/feedback-slope-0.10.json",
    ):
        assert os.path.getsize(os.path.join(out, name)) > 0
    task = report["task"]
    assert task["max_swings"] == 1 and task["search"] == "curriculum" and task["main_arm"] == "feedback"
    assert task["robust"] == "mass=0.05,inertia=0.05,com=0.05,q0=0.016" and task["holdout_seed"] != 0
    # the nominal curriculum, K (B F + R N + 2 B checks), then the polish, (B + G P) samples
    assert report["budget"]["rollouts_per_slope"] == 2 * (2 * 4 + 1 * 2 + 2 * 2 * 2) + (2 + 2 * 3) * 2
    (res,) = report["results"]
    assert len(res["params"]["nu0"]) == 2 and np.shape(res["params"]["gain"]) == (2, 3, 4)
    # the result is the better search's pick; the searches are compared on their own picks
    assert res["search"] in ("gradient", "random")
    assert res["objective"] == res[f"{res['search']}_objective"]
    assert jb.load_params(res["params_file"]).provenance["search"] == res["search"]
    sc = jb.load_params(res["params_file"])
    assert sc.config.dt == 0.002 and sc.config.max_swings == 1 and sc.feedback is not None
    run = json.loads(_run_json(res["replay"]))
    assert run["strides"] == res["strides"] and run["swings"] == res["swings"]
    assert all(n <= 1 for n in run["swings"])
    held = res["heldout"]
    assert held["n"] == 6 and 0 <= held["ci_low"] <= held["success_rate"] <= held["ci_high"] <= 1
    assert report["seed_heldout"]["n"] == 6
    assert _sweep_json(argv)["results"] == report["results"]  # finished checkpoints: same report

    # interrupted after level 1, then resumed: the uninterrupted beam, bit for bit
    task = tuning.Task(space=tuning.space("fl", 2), strides=2, duration=3.2, u_max=5.0, dt=0.004)
    sizes, settings = Beam(2, 4, 1), tuning.Settings(iterations=2, lr=0.03)
    slopes, center = np.array([0.1], np.float32), task.space.inverse(tuning.seed_values("fl", 2))
    whole = curriculum(task, slopes, center, sizes, settings, progress=False)
    folder = str(tmp_path / "cur")
    os.makedirs(folder)
    part = curriculum(
        task, slopes, center, sizes, settings, folder=folder, fingerprint="f", progress=False, stop_after=1
    )
    assert part["levels"] == 1
    resumed = curriculum(task, slopes, center, sizes, settings, folder=folder, fingerprint="f", progress=False)
    np.testing.assert_array_equal(resumed["beam_z"], whole["beam_z"])
    np.testing.assert_array_equal(resumed["beam_value"], whole["beam_value"])


@pytest.mark.slow
def test_polish_keeps_the_best_and_resumes_bit_for_bit(tmp_path):
    """The robust polish never returns worse than its start, and an interrupted one resumes to
    the uninterrupted result."""
    axes = jb.parse_axes("mass=0.05,q0=0.016")
    task = tuning.Task(
        space=tuning.space("fl", 1), strides=1, duration=1.6, u_max=5.0, dt=0.004, robust=axes, samples=3
    )
    slopes = np.array([0.1], np.float32)
    pert = tuning.perturbations(task, slopes, seed=0)
    start = np.random.default_rng(1).normal(0.0, 1.0, (1, 2, task.space.dim)).astype(np.float32)
    start_value, _ = tuning.values(task, start[0], np.full(2, 0.1, np.float32), pert=per_row(pert, 2))
    sizes = tuning.Polish(generations=3, population=4, keep=2)
    whole = tuning.polish(task, slopes, start, sizes, pert, seed=5, progress=False)
    assert whole["elite_value"][0, 0] >= start_value.max() and whole["elite_value"][0, 0] >= whole["elite_value"][0, 1]
    assert whole["rollouts"] == (2 + 3 * 4) * 3
    path = str(tmp_path / "polish.npz")
    part = tuning.polish(task, slopes, start, sizes, pert, seed=5, checkpoint=path, progress=False, stop_after=1)
    assert part["generations"] == 1
    resumed = tuning.polish(task, slopes, start, sizes, pert, seed=5, checkpoint=path, progress=False)
    np.testing.assert_array_equal(resumed["elite_z"], whole["elite_z"])
    np.testing.assert_array_equal(resumed["elite_value"], whole["elite_value"])


@pytest.mark.slow
def test_robust_objective_is_the_batch_mean_of_independent_rollouts():
    """The robust J equals the mean (and the CVaR the worst mean) of J + (K + 1) success over
    the Monte-Carlo draws, each rolled out on its own with the drawn plant, start and the
    nominal model."""
    axes = jb.parse_axes("mass=0.1,com=0.1,q0=0.02")
    # the seed's parameters make both strides (with more than one swing) on one of these draws
    task = tuning.Task(
        space=TASK.space, strides=2, duration=6.0, u_max=5.0, dt=0.004, robust=axes, samples=4, max_swings=None
    )
    pert = tuning.perturbations(task, [0.1], seed=3)
    batch = jax.tree.map(lambda x: x[0], pert)
    z = jnp.asarray(SEED_Z)
    value, summaries = tuning.evaluate(task, z, jnp.float32(0.1), batch)
    params, _ = tuning.candidate_params(task, z, jnp.float32(0.1))
    singles = []
    for i in range(4):
        d = jax.tree.map(lambda x: x[i], batch)
        p = jb.apply_draw(params, d)
        assert p.model is not None and float(p.robot.links[0].mass) != float(params.robot.links[0].mass)
        alone = jb.rollout(task.config(), p, d.q0)
        singles.append(float(tuning.score(task, alone, 0.1)) + 3.0 * float(alone.success))
    assert float(value) == pytest.approx(np.mean(singles), abs=1e-5)
    assert len(set(np.round(singles, 6))) > 1  # the draws matter
    assert 0 < np.mean(np.asarray(summaries.success)) < 1  # and the bonus separates them
    worst = dataclasses.replace(task, cvar=0.5)
    assert float(tuning.evaluate(worst, z, jnp.float32(0.1), batch)[0]) == pytest.approx(
        np.mean(sorted(singles)[:2]), abs=1e-5
    )


def test_robust_slope_draws_each_training_member():
    """``--robust ...,slope=s``: each training draw's member is its slope +- s (uniform, both
    ways), and a candidate on that draw runs on the drawn member, not the nominal one."""
    task = dataclasses.replace(TASK, robust=jb.parse_axes("slope=0.02,q0=0.016"), samples=16)
    pert = tuning.perturbations(task, [0.4], seed=5)  # one slope: each slope compiles its draws
    slopes = np.asarray(pert.world.slope)
    assert slopes.shape == (1, 16)
    offset = slopes - 0.4
    assert np.all(np.abs(offset) <= 0.02 + 1e-6) and offset.min() < -0.01 and offset.max() > 0.01
    d = jax.tree.map(lambda x: x[0, 3], pert)
    params, _ = tuning.candidate_params(task, jnp.asarray(SEED_Z), jnp.float32(0.4))
    assert float(jb.apply_draw(params, d).world.slope) == pytest.approx(float(slopes[0, 3]))
    assert float(params.world.slope) == pytest.approx(0.4)


def test_robust_spec_errors_before_compiling(capsys):
    assert tuning_main(["sweep", "--robust", "mass=2"]) == 2
    assert "mass" in capsys.readouterr().err
    assert tuning_main(["sweep", "--robust", "masses=0.1"]) == 2
    assert "masses" in capsys.readouterr().err
    assert tuning_main(["sweep", "--robust", "mass=0.05,slope=0.2", "--slopes", "0.1,1.4"]) == 2
    assert "slope=0.2" in capsys.readouterr().err  # 1.4 + 0.2 rad reaches pi/2
    assert tuning_main(["sweep", "--cvar", "1.5", "--slopes", "0.1"]) == 2
    assert "cvar=1.5" in capsys.readouterr().err


def _run_json(cmd):
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert cli.main(shlex.split(cmd)[1:] + ["--json"]) == 0
    return buf.getvalue()
