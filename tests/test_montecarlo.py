"""Monte-Carlo studies: protocol determinism, chunk/device invariance, Wilson CI, validation, CLI.

One small study (climb-fl, one stride in 3 s, 4 grid points x 16 rollouts, FL only) is compiled
once for the module. In the slow tier a subprocess with two forced CPU devices runs the same study
with another chunk size and lane count, and another runs the command line with its defaults on a
nominal study.
"""

import dataclasses
import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest
from conftest import two_device_process

import jaxbrach as jb
from jaxbrach.cli import main
from jaxbrach.studies import montecarlo as mc  # the study's draw stream, tested stage by stage
from jaxbrach.studies.montecarlo import runner, scores  # the runner's compile cache and the tally's fixed point

STUDY = mc.Study(
    scenario="climb-fl",
    n=16,
    seed=7,
    axes=(("mass", (0.25,)), ("noise", (0.01,)), ("q0", (1.0,))),
    controllers=("fl",),
    duration=3.0,
    target_strides=1,
)
CHUNK, LANES = 40, 32  # 64 rollouts: two calls, the last one padded; lanes refilled

_TWO_DEVICES = f"""
import json, jax
jax.config.update("jax_enable_x64", True)
from jaxbrach import Study, run_study
assert len(jax.devices()) == 2, jax.devices()
r = run_study({STUDY!r}, chunk=64, lanes=16, progress=False)
print(json.dumps({{"devices": r.run["devices"], "results": r.results()}}))
"""


@pytest.fixture(scope="module")
def two_devices():
    yield from two_device_process(_TWO_DEVICES)


@pytest.fixture(scope="module")
def cli_defaults():
    """``jaxbrach montecarlo`` with no --devices on a nominal study of 50 rollouts, as a user runs it."""
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXBRACH_MONTECARLO_DEVICES")}
    argv = [
        "--scenario",
        "climb-fl",
        "--n",
        "50",
        "--controllers",
        "fl",
        "--duration",
        "3",
        "--strides",
        "1",
        "--quiet",
        "--json",
    ]
    proc = subprocess.Popen(
        [sys.executable, "-m", "jaxbrach", "montecarlo", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(env, JAX_PLATFORMS="cpu"),
    )
    yield proc
    if proc.poll() is None:
        proc.kill()


@pytest.fixture(scope="module")
def result():
    return mc.run_study(STUDY, chunk=CHUNK, lanes=LANES, progress=False)


def test_wilson_against_published_values():
    # Wilson 95 % intervals (z = 1.96) as tabulated in Newcombe (1998), Stat. Med. 17:857, table I
    low, high = mc.wilson(81, 263, z=1.96)
    assert low == pytest.approx(0.2553, abs=5e-5) and high == pytest.approx(0.3662, abs=5e-5)
    low, high = mc.wilson(0, 20, z=1.96)
    assert low == 0.0 and high == pytest.approx(0.1611, abs=5e-5)
    low, high = mc.wilson(15, 148, z=1.96)
    assert low == pytest.approx(0.0624, abs=5e-5) and high == pytest.approx(0.1605, abs=5e-5)


def test_protocol_is_a_pure_function_of_key_and_study():
    idx = np.arange(64)
    a, b = mc.draws(STUDY, idx), mc.draws(STUDY, idx)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y)
    order = np.random.default_rng(0).permutation(idx)  # any rows, in any order, in any call: the same draws
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(mc.draws(STUDY, order))):
        np.testing.assert_array_equal(np.asarray(x)[order], y)
    reseeded = mc.draws(dataclasses.replace(STUDY, seed=8), idx)
    assert not np.array_equal(a.robot.links[0].mass, reseeded.robot.links[0].mass)


def test_protocol_ranges():
    d = mc.draws(STUDY, np.arange(64))
    heavy, light = (np.asarray(link.mass) for link in d.robot.links)
    nominal, mass_pt, noise_pt, q0_pt = (slice(16 * k, 16 * k + 16) for k in range(4))
    np.testing.assert_array_equal(heavy[nominal], np.float64(3.499))
    assert np.all(np.abs(heavy[mass_pt] / 3.499 - 1) <= 0.25) and np.std(heavy[mass_pt] / 3.499) > 0.05
    assert np.all(np.abs(light[mass_pt] / 1.232 - 1) <= 0.25)
    assert not np.array_equal(heavy[mass_pt], light[mass_pt] * 3.499 / 1.232)  # links independent
    std = np.asarray(d.disturbance.q_std)
    np.testing.assert_array_equal(std[noise_pt], 0.01)
    np.testing.assert_array_equal(std[nominal], 0.0)
    q0 = np.asarray(d.q0)
    np.testing.assert_array_equal(q0[nominal], 0.0)
    q = q0[q0_pt]
    assert np.std(q[:, 0]) > 0.3 and np.std(q[:, 1]) > 0.5
    # independent geometry: elbow and gripper below the 0.1 rad member, 0.5 m links
    phi = 0.1
    elbow = 0.5 * np.stack([np.sin(q[:, 0]), -np.cos(q[:, 0])], -1)
    grip = elbow + 0.5 * np.stack([np.sin(q[:, 0] + q[:, 1]), -np.cos(q[:, 0] + q[:, 1])], -1)
    normal = np.array([-np.sin(phi), np.cos(phi)])
    assert np.all(elbow @ normal <= -0.02 + 1e-9) and np.all(grip @ normal <= -0.02 + 1e-9)
    assert np.all(np.abs(q[:, 1]) <= 0.9 * np.pi)


def test_protocol_perturbs_a_tail_and_leaves_the_links_draws_alone():
    # a tailed robot's draws: the links' factors are the two-link robot's, bit for bit; the tail's
    # mass, inertia, friction and motor limit have their own, within the sizes; its COM stays
    axes = jb.parse_axes("mass=0.05,inertia=0.1,friction=0.2,torque=0.1,q0=0.016")
    tailed, two = (jb.draw_batch(jb.scenario(name), axes, 64, 3) for name in ("climb-tail-fl", "climb-fl"))
    for a, b in zip(tailed.robot.links, two.robot.links):
        for field in ("mass", "inertia", "com"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    np.testing.assert_array_equal(tailed.u_max, two.u_max)
    assert two.tail_u_max is None
    nominal = jb.scenario("climb-tail-fl").robot
    for value, base, size in (
        (tailed.robot.tail.mass, nominal.tail.mass, 0.05),
        (tailed.robot.tail.inertia, nominal.tail.inertia, 0.1),
        (tailed.robot.tail_viscous, nominal.tail_viscous, 0.2),
        (tailed.robot.tail_coulomb, nominal.tail_coulomb, 0.2),
    ):
        ratio = np.asarray(value) / base
        assert np.all(np.abs(ratio - 1) <= size + 1e-12) and np.std(ratio) > size / 4
    np.testing.assert_array_equal(tailed.robot.tail.com, nominal.tail.com)
    tail_limit = np.asarray(tailed.tail_u_max) / 5.0
    assert np.all((tail_limit >= 0.9) & (tail_limit <= 1.0)) and not np.array_equal(
        tail_limit, np.asarray(tailed.u_max) / 5.0
    )
    params = mc.apply_draw(jb.scenario("climb-tail-fl").params(), jax.tree.map(lambda x: x[0], tailed))
    assert float(params.tail_u_max) == pytest.approx(float(tailed.tail_u_max[0]))


def test_runner_matches_core_rollouts(result):
    d = mc.draws(STUDY, np.arange(STUDY.total))
    params = jax.vmap(lambda dd: mc.sim_params(STUDY, "fl", dd))(d)
    s = jb.simulate(STUDY.config, params, d.q0, params_batched=True)
    success, failure = np.asarray(s.success), np.asarray(s.failure)
    for p, tally in enumerate(result.tallies["fl"]):
        sel = slice(16 * p, 16 * p + 16)
        assert tally.n == 16
        assert tally.successes == int(success[sel].sum())
        np.testing.assert_array_equal(tally.failures, np.bincount(failure[sel], minlength=len(jb.FAILURES)))
        t = np.asarray(s.grasp_times)[sel, 0]
        t = t[np.isfinite(t)]
        assert tally.counts["first_grasp"] == t.size
        if t.size:
            assert tally.mean("first_grasp") == pytest.approx(t.mean(), abs=1e-6)
    nominal = result.tallies["fl"][0]
    assert nominal.successes == 16  # the scenario itself grasps (at about 2.6 s)
    assert sum(t.n - t.successes for t in result.tallies["fl"]) > 0  # the perturbations matter


@pytest.mark.slow
def test_rollouts_at_a_fixed_point_end_early_with_the_horizons_record():
    # target dynamics from rest never leaves rest (the robot hangs at q = 0 whatever its masses):
    # the runner ends those rollouts at their first block, with the record the horizon gives
    study = dataclasses.replace(STUDY, axes=(("mass", (0.25,)),), controllers=("td",), n=8)
    r = mc.run_study(study, chunk=16, lanes=8, block=50, progress=False)
    d = mc.draws(study, np.arange(study.total))
    params = jax.vmap(lambda dd: mc.sim_params(study, "td", dd))(d)
    s = jb.simulate(study.config, params, d.q0, params_batched=True)
    for p, tally in enumerate(r.tallies["td"]):
        sel = slice(8 * p, 8 * p + 8)
        np.testing.assert_array_equal(
            tally.failures, np.bincount(np.asarray(s.failure)[sel], minlength=len(jb.FAILURES))
        )
        assert tally.successes == 0 and tally.failures[jb.FAILURES.index("timeout")] == 8
        torque = np.asarray(s.max_abs_torque)[sel]
        assert tally.sums["peak_torque"] == int(np.sum(np.rint(torque.astype(np.float64) * scores._FIXED)))
    info = r.run["per_controller"]["td"]
    assert info["settled"] == study.total
    assert info["rollout_steps"] == 50 * study.total  # one block each, not the 3000-step horizon


@pytest.mark.slow
def test_same_counts_for_other_chunk_size_lanes_and_two_devices(two_devices, result):
    out, err = two_devices.communicate(timeout=300)
    assert two_devices.returncode == 0, err[-2000:]
    other = json.loads(out.strip().splitlines()[-1])
    assert other["devices"] == 2
    assert other["results"] == json.loads(json.dumps(result.results()))


@pytest.mark.slow
def test_cli_defaults_to_every_core_and_runs_a_nominal_study_once(cli_defaults, result):
    out, err = cli_defaults.communicate(timeout=300)
    assert cli_defaults.returncode == 0, err[-2000:]
    assert "nominal study" in err and "all 50 rollouts would be the same" in err
    doc = json.loads(out)
    assert doc["run"]["devices"] == os.cpu_count()  # re-executed with that many host devices
    assert doc["study"]["n"] == 1 and doc["study"]["n_requested"] == 50
    (nominal,) = doc["results"]["fl"].values()
    assert (nominal["n"], nominal["successes"]) == (1, 1)  # climb-fl grasps at about 2.6 s
    assert nominal["ci_low"] == pytest.approx(mc.wilson(1, 1)[0])
    assert "n_requested" not in result.to_json()["study"]  # a perturbed study runs every rollout


def test_slope_axis_moves_only_the_member():
    """``--random slope=0.02``: the member's slope uniform within +-0.02 rad of the file's, both
    ways, the plant untouched; the start is checked against the drawn member."""
    d = jb.draw_batch("climb-robust-0.3", jb.parse_axes("slope=0.02,q0=0.016"), 200, 11)
    offset = np.asarray(d.world.slope) - 0.3
    assert np.all(np.abs(offset) <= 0.02 + 1e-6)
    assert offset.min() < -0.015 and offset.max() > 0.015 and abs(offset.mean()) < 0.004  # U(-0.02, 0.02)
    for link, nominal in zip(d.robot.links, jb.scenario("climb-robust-0.3").robot.links):
        np.testing.assert_array_equal(
            np.asarray(link.mass), np.full(200, float(nominal.mass), np.asarray(link.mass).dtype)
        )
    q = np.asarray(d.q0)  # elbow and gripper below each rollout's own member (0.5 m links)
    elbow = 0.5 * np.stack([np.sin(q[:, 0]), -np.cos(q[:, 0])], -1)
    grip = elbow + 0.5 * np.stack([np.sin(q[:, 0] + q[:, 1]), -np.cos(q[:, 0] + q[:, 1])], -1)
    phi = np.asarray(d.world.slope)
    normal = np.stack([-np.sin(phi), np.cos(phi)], -1)
    assert np.all(np.sum(elbow * normal, -1) <= -0.02 + 1e-6) and np.all(np.sum(grip * normal, -1) <= -0.02 + 1e-6)


@pytest.mark.parametrize(
    ("spec", "scenario", "words"),
    [
        ("slope=-0.02", "climb-robust-0.3", ["slope=-0.02", ">= 0", "rad"]),
        ("slope=1.1", "climb-robust-0.5", ["slope=1.1", "pi/2", "< 1.07"]),
    ],
)
def test_bad_slope_sizes_are_refused_with_the_allowed_range(spec, scenario, words):
    with pytest.raises(jb.InputError) as err:
        jb.draw_batch(scenario, jb.parse_axes(spec), 4, 0)
    assert all(w in str(err.value) for w in words), str(err.value)


def test_bad_studies_fail_before_compiling(monkeypatch):
    def no_compile(*args, **kwargs):
        raise AssertionError("compiled before validating")

    monkeypatch.setattr(runner, "_runner", no_compile)
    bad = [
        dict(n=-5),
        dict(n=0),
        dict(axes=(("gravity", (0.1,)),)),
        dict(axes=(("mass", (1.0,)),)),
        dict(axes=(("mass", (-0.1,)),)),
        dict(axes=(("com", (0.25,)),)),  # the heavy link's COM would leave the 0.5 m link
        dict(axes=(("slope", (1.6,)),)),
        dict(design="random", axes=(("mass", (0.1, 0.2)),)),
        dict(controllers=("fl", "pid")),
        dict(scenario="nope"),
        dict(duration=-1.0),
    ]
    for change in bad:
        with pytest.raises(jb.InputError):
            mc.run_study(dataclasses.replace(STUDY, **change), progress=False)
    with pytest.raises(jb.InputError, match="no torque limit"):
        mc.run_study(mc.Study(scenario="swing-up-fl", axes=(("torque", (0.5,)),)), progress=False)
    with pytest.raises(jb.InputError, match="chunk"):
        mc.run_study(STUDY, chunk=0, progress=False)


def test_cli_errors_are_one_line(capsys):
    assert main(["montecarlo", "--n", "-3"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "n=-3" in err
    assert main(["montecarlo", "--grid", "mass=1.5"]) == 2
    assert "mass=1.5" in capsys.readouterr().err
    assert main(["montecarlo", "--devices", "0"]) == 2
    assert "--devices=0" in capsys.readouterr().err


def test_cli_json_shape(result, tmp_path):
    path = tmp_path / "mc.json"
    argv = [
        "montecarlo",
        "--scenario",
        "climb-fl",
        "--n",
        "16",
        "--seed",
        "7",
        "--controllers",
        "fl",
        "--grid",
        "mass=0.25,noise=0.01,q0=1",
        "--duration",
        "3",
        "--strides",
        "1",
        "--chunk",
        str(CHUNK),
        "--lanes",
        str(LANES),
        "--devices",
        "1",
        "--quiet",
        "--json",
        str(path),
    ]
    assert main(argv) == 0
    doc = json.loads(path.read_text())
    assert set(doc) == {"study", "results", "run"}
    assert {"wall_s", "devices", "chunk"} <= set(doc["run"])
    assert list(doc["results"]) == ["fl", "paired"]
    assert list(doc["results"]["fl"]) == ["nominal", "mass=0.25", "noise=0.01", "q0=1"]
    for r in doc["results"]["fl"].values():
        assert {"n", "successes", "rate", "ci_low", "ci_high", "failures"} <= set(r)
        assert r["ci_low"] <= r["rate"] <= r["ci_high"]
        assert set(r["failures"]) == {
            "gripper_strike",
            "elbow_strike",
            "non_finite",
            "timeout",
            "multi_swing",
            "tail_strike",
        }
    flat = json.dumps(doc["results"])
    assert "wall" not in flat and "chunk" not in flat and "devices" not in flat
    assert doc["results"] == json.loads(json.dumps(result.results()))  # same seed, same numbers


@pytest.mark.slow
def test_studies_differing_only_in_numbers_share_one_compile():
    # with share_compile the runner takes the scenario's numbers as arguments: a second study of
    # another file of the same shape (another slope, gain and schedule) reuses the compile, with
    # its own numbers
    base = jb.scenario("climb-fl").replace(
        config=dataclasses.replace(jb.scenario("climb-fl").config, duration=3.0, target_strides=1)
    )
    other = base.replace(
        world=jb.Member(slope=0.2),
        controller=jb.FeedbackLinearization(lam1=4.0, lam2=6.0),
        oscillator=jb.oscillator(-1.7, 1.4, 3.6),
    )
    studies = [
        mc.Study(scenario=sc, n=24, seed=5, design="random", axes=(("mass", (0.2,)), ("q0", (0.05,))))
        for sc in (base, other)
    ]
    before = len(runner._RUNNERS)
    results = [mc.run_study(st, progress=False, share_compile=True) for st in studies]
    assert len(runner._RUNNERS) == before + 1
    for st, r in zip(studies, results):
        d = mc.draws(st, np.arange(st.total))
        params = jax.vmap(lambda dd: mc.sim_params(st, "fl", dd))(d)
        s = jb.simulate(st.config, params, d.q0, params_batched=True)
        (tally,) = r.tallies["fl"]
        assert tally.successes == int(np.asarray(s.success).sum())
        np.testing.assert_array_equal(tally.failures, np.bincount(np.asarray(s.failure), minlength=len(jb.FAILURES)))
    assert results[0].tallies["fl"][0].failures.tolist() != results[1].tallies["fl"][0].failures.tolist()
