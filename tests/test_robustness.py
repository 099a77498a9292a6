"""The robustness scorecard: scoring arithmetic, JSON shape, actuator and pulses, validation.

One tiny scorecard (climb-fl, one stride in 3 s, 2 levels per criterion (3 for the model's
factors, made odd as the leaderboard does), 2 repeats, 3 perturbation runs, FL and TD) is compiled once for the module; a subprocess with two forced CPU
devices scores FL on the same study alongside the other tests.
"""

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import two_device_process

import jaxbrach as jb
from jaxbrach.cli import main
from jaxbrach.studies import montecarlo as mc  # the study's draw stream and runner cache, tested stage by stage
from jaxbrach.studies import robustness as rb  # its level grid and scoring, tested alone
from jaxbrach.studies.montecarlo import runner  # its compile step, replaced by a sentinel

SIZES = dict(seed=3, repeats=2, perturbation_runs=3, levels=2, duration=3.0, target_strides=1)

_TWO_DEVICES = f"""
import json, jax
jax.config.update("jax_enable_x64", True)
import jaxbrach as jb
assert len(jax.devices()) == 2, jax.devices()
doc = jb.robustness("climb-fl", controllers=("fl",), chunk=8, **{SIZES!r})
print(json.dumps({{"devices": doc["run"]["devices"], "scores": doc["scores"]}}))
"""


@pytest.fixture(scope="module")
def two_devices():
    yield from two_device_process(_TWO_DEVICES)


@pytest.fixture(scope="module")
def doc(two_devices):  # start the subprocess first, so it runs alongside
    return jb.robustness("climb-fl", controllers=("fl", "td"), **SIZES)


@pytest.mark.slow
def test_json_shape_and_scores_follow_the_level_counts(doc):
    json.dumps(doc)  # JSON-ready
    assert set(doc["scores"]) == {"fl", "td"}
    assert doc["run"]["rollouts"] == 24 + 2 * 2 + 2 * 2 + 2 + 2 + 3
    for card in doc["scores"].values():
        crit = card["criteria"]
        assert list(crit) == list(jb.CRITERIA)
        for name, c in crit.items():
            levels = c["levels"]
            wins = np.array([e["successes"] for e in levels])
            runs = np.array([e["runs"] for e in levels])
            assert np.all((0 <= wins) & (wins <= runs))
            if name == "perturbation":
                assert runs.tolist() == [3]
                expect, ci = wins.sum() / 3, jb.wilson(wins.sum(), 3)
            elif name in ("velocity_noise", "torque_noise"):
                assert runs.tolist() == [2, 2]
                expect, ci = np.mean(2 * wins > runs), jb.wilson(wins.sum(), runs.sum())
            else:
                assert set(runs.tolist()) == {1}
                expect, ci = np.mean(wins == runs), jb.wilson(int(np.sum(wins == runs)), len(levels))
            assert c["score"] == pytest.approx(expect)
            assert (c["ci_low"], c["ci_high"]) == pytest.approx(ci)
            assert c["ci_low"] <= c["score"] <= c["ci_high"]
        model = crit["model"]["levels"]
        # factors: levels=2 made odd (0.75, 1, 1.25) as their get_par_list does, m1r1's 1.25 off the
        # link; rotor and friction shifts: linspace(first, last, levels) as theirs
        assert len(model) == 5 * 3 - 1 + 5 * 2
        assert [e["value"] for e in model if e["parameter"] == "cf2"] == pytest.approx([-0.2, 0.2])
        assert [e["value"] for e in model if e["parameter"] == "m1r1"] == pytest.approx([0.75, 1.0])
        assert card["total"] == pytest.approx(np.mean([c["score"] for c in crit.values()]))


@pytest.mark.slow
def test_td_scores_below_fl_on_model_error(doc):
    # TD's target dynamics are reverse-time symmetric: from rest it never swings up, whatever
    # the plant, while FL climbs the nominal robot (whose levels are in the sweep)
    fl, td = (doc["scores"][k]["criteria"]["model"]["score"] for k in ("fl", "td"))
    assert td < fl


@pytest.mark.slow
def test_one_and_two_devices_give_the_same_scores(doc, two_devices):
    out, err = two_devices.communicate(timeout=600)
    assert two_devices.returncode == 0, err[-2000:]
    other = json.loads(out)
    assert other["devices"] == 2
    assert other["scores"]["fl"] == doc["scores"]["fl"]


@pytest.mark.slow
def test_leaderboard_and_figure(doc, tmp_path):
    table = rb.leaderboard(doc).splitlines()
    assert table[0].startswith("| controller | model |") and table[0].endswith("| total |")
    assert [row.split("|")[1].strip() for row in table[2:]] == sorted(
        doc["scores"], key=lambda k: -doc["scores"][k]["total"]
    )
    path = jb.robustness_figure(doc, str(tmp_path / "card.png"))
    assert os.path.getsize(path) > 1000


def _by(levels, parameter):
    return {lv.value: lv.size for lv in levels if lv is not None and lv.parameter == parameter}


@pytest.fixture(scope="module")
def card():
    """The default card's study, levels and every rollout's draw (one compile for the module)."""
    study, levels = rb.robustness_study("climb-fl", controllers=("fl",))
    return study, levels, mc.draws(study, np.arange(study.total))


def test_the_leaderboard_grid_is_double_pendulums(card):
    study, levels, d = card
    assert (study.config.dt, study.config.duration) == (0.002, 10.0)  # sim_parameters.py
    heavy, light = jb.paper_robot().links
    # their get_par_list: 21 factors 0.75 .. 1.25 with the nominal; COM levels off the link left out
    m1r1 = _by(levels, "m1r1")
    assert list(m1r1) == pytest.approx(np.arange(0.75, 1.2 + 1e-9, 0.025)) and 1.0 in m1r1
    assert 1.225 * heavy.com > heavy.length  # the first one left out
    # their r2 is from the elbow: factor f on (l - com) gives com' = l - f (l - com)
    for f, size in _by(levels, "m2r2").items():
        assert light.com * (1 + size) == pytest.approx(light.length - f * (light.length - light.com))
    assert sorted(_by(levels, "Ir")) == pytest.approx(np.linspace(0, 1e-4, 21))
    assert sorted(_by(levels, "b1")) == pytest.approx(np.linspace(-0.1, 0.1, 21))
    assert sorted(_by(levels, "cf2")) == pytest.approx(np.linspace(-0.2, 0.2, 21))
    assert not _by(levels, "mass0")  # they do not vary m1
    # the drawn plants: shifted friction of either sign, the rotor
    assert float(np.min(d.robot.wrist_viscous)) == pytest.approx(0.02 - 0.1)
    assert float(np.max(d.robot.elbow_coulomb)) == pytest.approx(0.45 + 0.2)
    assert float(np.max(d.robot.rotor.inertia)) == pytest.approx(1e-4)
    assert float(np.min(d.robot.rotor.gear_ratio)) == mc.ROTOR_GEAR_RATIO
    torque = [lv.value for lv in levels if lv is not None and lv.criterion == "torque_noise"]
    assert max(torque) == pytest.approx(1.1)
    _, relative = rb.robustness_study("climb-fl", controllers=("fl",), form="relative")
    torque = [lv.value for lv in relative if lv is not None and lv.criterion == "torque_noise"]
    assert max(torque) == pytest.approx(1.1 * 5.0 / 6.0)  # climb-fl's 5 N m motor over their 6 N m
    assert sorted(_by(relative, "elbow_coulomb")) == pytest.approx([0, *np.linspace(0.75, 1.25, 21)])


def _short(duration=1.0):
    sc = jb.scenario("climb-fl")
    return dataclasses.replace(sc.config, duration=duration, target_strides=1), sc


def test_actuator_with_gain_one_is_the_ideal_sampled_data_actuator():
    config, sc = _short()
    key = jax.random.PRNGKey(1)
    runs = {
        k: jb.simulate(
            config,
            dataclasses.replace(sc.params(), disturbance=jb.Disturbance(key, dq_std=0.05, tau_std=0.1, response=k)),
            jnp.asarray(sc.q0),
        )
        for k in (None, 1.0, 0.5)
    }
    for a, b in zip(runs[None], runs[1.0]):
        if a is not None:
            np.testing.assert_array_equal(a, b)
    assert not np.array_equal(runs[None].final_q, runs[0.5].final_q)  # a slow actuator does act


def test_a_torque_pulse_is_an_untruncated_gaussian_about_its_centre():
    from jaxbrach.sim.disturbance import pulse_torque

    pulse = jb.Pulses(center=jnp.array([0.4]), width=jnp.array([0.05]), amplitude=jnp.array([3.0]))
    for t, expected in ((0.4, 3.0), (0.45, 3.0 * np.exp(-0.5)), (0.3, 3.0 * np.exp(-2.0)), (0.9, 3.0 * np.exp(-50.0))):
        np.testing.assert_allclose(float(pulse_torque(pulse, t)), expected, rtol=1e-6)  # no cut at 3 widths


def test_the_opt_in_slope_criterion_draws_the_member_and_leaves_the_card_alone():
    default, _ = rb.robustness_study("climb-fl", controllers=("fl",), **SIZES)
    assert "slope" not in dict(default.axes)  # the six criteria's study is unchanged
    study, levels = rb.robustness_study("climb-fl", controllers=("fl",), criteria=("slope",), **SIZES)
    assert dict(study.axes)["slope"] == (0.0, 0.05)
    chosen = [lv for lv in levels if lv is not None]
    assert [(lv.criterion, lv.value, lv.runs) for lv in chosen] == [("slope", 0.0, 2), ("slope", 0.05, 2)]
    start = sum(study.counts[:-1])  # the last point's rollouts: +-0.05 rad
    slope = np.asarray(mc.draws(study, np.arange(start, start + 2)).world.slope)
    assert np.all(np.abs(slope - 0.1) <= 0.05 + 1e-9) and np.all(slope != 0.1)
    with pytest.raises(jb.InputError, match="criteria=slopes: .*, slope$"):
        rb.robustness_study("climb-fl", criteria=("slopes",), **SIZES)


def test_a_tailed_robots_card_has_every_criterion_but_the_rotor():
    """A rotor is modelled on the two-link robot only: a tailed scenario's card leaves its level
    out of the model criterion, and keeps every other criterion and level of the two-link card."""
    tailed = {(lv.criterion, lv.axis, lv.size) for lv in rb.robustness_study("climb-tail-fl", **SIZES)[1]}
    two = {(lv.criterion, lv.axis, lv.size) for lv in rb.robustness_study("climb-fl", **SIZES)[1]}
    assert {a for _, a, _ in two - tailed} == {"rotor"} and tailed < two
    for axis in ("noise", "delay", "impulse", "torque_noise", "response", "pulses"):
        mc.validate_study(jb.Study(scenario="climb-tail-fl", n=1, design="random", axes=((axis, (0.01,)),)))


def test_drawn_pulses_follow_the_protocol(card):
    alone, _ = rb.robustness_study("climb-fl", controllers=("fl",), criteria=("perturbation",), **SIZES)
    assert alone.counts[-1] == 3 and sum(alone.counts[:-1]) == 0  # only the perturbation runs have rollouts
    study, _, d = card
    runs = study.counts[-1]  # the perturbation point is the last: its rollouts are the last ones
    p = jax.tree.map(lambda x: np.asarray(x)[-runs:], d.disturbance.pulses)
    center, width, amp = p.center, p.width, p.amplitude
    assert center.shape == (50, mc.PULSES)
    # three of double_pendulum's six times over the 10 s horizon: each next one 1 .. 1 + wiggle after the last
    gap = mc.PULSE_GAP
    gaps = np.diff(np.sort(center, axis=1), axis=1)
    assert np.all(gaps >= gap - 1e-6) and np.all(center >= gap - 1e-6)
    assert np.all(center <= study.config.duration - gap + 1e-6)
    assert np.all((0.05 <= width) & (width <= 0.1))
    assert np.all((0.5 <= np.abs(amp)) & (np.abs(amp) <= 5.0))


def test_bad_input_fails_before_compiling(monkeypatch, capsys, tmp_path):
    def no_compile(*args, **kwargs):
        raise AssertionError("compiled before validating")

    monkeypatch.setattr(runner, "_runner", no_compile)
    for change, text in (
        (dict(criteria=("model", "wind")), "wind"),
        (dict(repeats=0), "repeats=0"),
        (dict(perturbation_runs=-1), "perturbation_runs=-1"),
        (dict(levels=1), "levels=1"),
        (dict(form="absolute"), "absolute"),
    ):
        with pytest.raises(jb.InputError, match=text):
            jb.robustness("climb-fl", **{**SIZES, **change})
    with pytest.raises(jb.InputError, match="response=1.5"):
        mc.validate_study(mc.Study(axes=(("response", (1.5,)),)))
    with pytest.raises(jb.InputError, match="com0=0.25"):
        mc.validate_study(mc.Study(axes=(("com0", (0.25,)),)))
    with pytest.raises(jb.InputError, match="rotor=-1e-05"):
        mc.validate_study(mc.Study(axes=(("rotor", (-1e-5,)),)))
    with pytest.raises(jb.InputError, match="climb-tail-fl has a tail"):
        mc.validate_study(mc.Study("climb-tail-fl", controllers=("fl",), axes=(("rotor", (1e-4,)),)))
    with pytest.raises(jb.InputError, match="response=2.5"):
        config, sc = _short()
        jb.simulate(
            config,
            dataclasses.replace(sc.params(), disturbance=jb.Disturbance(jax.random.PRNGKey(0), response=2.5)),
            jnp.asarray(sc.q0),
        )
    missing = str(tmp_path / "none.json")
    assert main(["robustness", "--params", missing]) == 2
    assert main(["robustness", "--repeats", "0"]) == 2
    assert main(["robustness", "--criteria", "model,wind"]) == 2
    assert main(["robustness", "--scenario", "swing-up-fl", "--levels", "relative"]) == 2  # no motor limit
    assert main(["robustness", "--scenario", "realaigym-acrobot-tvlqr", "--dt", "0.001"]) == 2  # their protocol only
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 5 and missing in err[0] and "repeats=0" in err[1] and "wind" in err[2]
    assert "swing-up-fl has none" in err[3] and "drop --levels, --dt, --duration" in err[4]
