"""AcroMonk: its hardware logs (read, cut into strides, malformed files refused by file and line),
the rotor term against its derivation and off by default bit for bit, torque replay through a
rollout against the log replay, and the identification's gradient against finite differences.
The full ``jaxbrach identify`` run (about 2 minutes) is in the slow tier."""

import dataclasses
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import cli_call as call

import jaxbrach as jb
from jaxbrach.acromonk import identify as idf
from jaxbrach.acromonk import replay as rp
from jaxbrach.acromonk.logs import parse_log
from jaxbrach.acromonk.robot import URDF_OFFSETS

DATA = pathlib.Path(__file__).parent / "data"
LOGS = pathlib.Path(jb.__file__).parent / "data" / "acromonk" / "logs"


def test_every_log_loads_with_its_strides_and_holding_hooks():
    logs = jb.acromonk_logs()
    assert sorted(logs) == sorted(jb.LOG_NAMES) and len(logs) == 9
    for name, log in logs.items():
        rows = len((LOGS / f"{name}.csv").read_text().splitlines()) - 1
        assert len(log.time) == rows  # nothing dropped
        expected = 5 if "5x" in name else 1
        assert len(log.segments) == expected
        assert [s.support for s in log.segments] == [k % 2 for k in range(expected)]
    # a BF swing starts by two bars 0.34 m apart: the free hook about 0.34 m behind, and the
    # even strides read the same in the model's frame (elbow angle's sign flipped)
    log = logs["BF_tvlqr_5x"]
    for k in (1, 2):
        t, q, dq, tau = log.model_frame(log.stride(k))
        gap = 2 * jb.acromonk_robot().links[0].length * np.cos(q[0, 1] / 2)
        assert q[0, 1] < -1.8 and abs(gap - 0.34) < 0.03 and t[0] == 0.0  # after the kickback
    seg = log.stride(2)
    np.testing.assert_array_equal(log.model_frame(seg)[1][:, 1], -log.elbow[seg.start : seg.stop])
    np.testing.assert_array_equal(log.model_frame(seg)[3], -log.torque[seg.start : seg.stop])


GOOD = (LOGS / "ZB_tvlqr_1x.csv").read_text()


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda s: s[: len(s) - 40], r"bad\.csv:246: \d+ fields, the header has 23 \(truncated row\?\)"),
        (lambda s: s.replace("\n", "\nfoo,", 1), r"bad\.csv:2: 24 fields, the header has 23"),
        (
            lambda s: "\n".join(s.splitlines()[:5] + ["x" + s.splitlines()[5][1:]] + s.splitlines()[6:]),
            r"bad\.csv:6: 'x",
        ),
        (lambda s: s.replace("meas_time", "time", 1), r"bad\.csv:1: missing column\(s\) meas_time"),
        (lambda s: "", r"bad\.csv:1: empty file"),
        (lambda s: s.splitlines()[0], r"bad\.csv:2: no data rows"),
    ],
)
def test_malformed_logs_are_refused_naming_file_and_line(edit, message):
    with pytest.raises(jb.InputError, match=message):
        parse_log(edit(GOOD), "bad.csv")


def test_time_running_backwards_and_nan_measurements_are_refused():
    lines = GOOD.splitlines()
    header = lines[0].split(",")
    row = lines[10].split(",")
    row[header.index("meas_time")] = "-1.0"
    with pytest.raises(jb.InputError, match=r"bad\.csv:11: meas_time runs backwards"):
        parse_log("\n".join(lines[:10] + [",".join(row)] + lines[11:]), "bad.csv")
    row = lines[10].split(",")
    row[header.index("elbow_meas_tau")] = "nan"
    with pytest.raises(jb.InputError, match=r"bad\.csv:11: elbow_meas_tau is nan"):
        parse_log("\n".join(lines[:10] + [",".join(row)] + lines[11:]), "bad.csv")
    with pytest.raises(jb.InputError, match=r"nowhere\.csv: cannot read"):
        jb.read_log("nowhere.csv")


def test_rotor_adds_its_kinetic_energy_in_both_support_configurations():
    # derivation: the rotor's rate is the stator link's absolute rate plus N times the elbow's
    # rate relative to the stator (physical link 0): dth1 + N dth2 while link 0 holds; while
    # link 1 holds link 0 swings at dth1 + dth2 and the elbow turns by -dth2: dth1 + (1 - N) dth2
    plain = jb.acromonk_robot()
    with_rotor = dataclasses.replace(plain, rotor=jb.Rotor(inertia=2e-5, gear_ratio=6.0))
    q, dq = jnp.array([0.3, -1.1]), jnp.array([1.7, -2.9])
    for support, rate in ((0, dq[0] + 6 * dq[1]), (1, dq[0] - 5 * dq[1])):
        extra = jb.energy(with_rotor, q, dq, support) - jb.energy(plain, q, dq, support)
        np.testing.assert_allclose(extra, 0.5 * 2e-5 * rate**2, rtol=1e-12)
    jb.validate_robot(with_rotor)
    with pytest.raises(jb.InputError, match=r"robot\.rotor\.gear_ratio=0 must be a positive"):
        jb.validate_robot(dataclasses.replace(plain, rotor=jb.Rotor(inertia=1e-5, gear_ratio=0.0)))


def bitwise_check(names):
    # tests/data/bitwise_reference.npz: jb.simulate of each scenario for 3 s, float64, computed
    # with the code before the rotor term existed (commit bcd478b)
    reference = np.load(DATA / "bitwise_reference.npz")
    for name in names:
        sc = jb.scenario(name)
        s = jb.simulate(dataclasses.replace(sc.config, duration=3.0), sc.params(), np.asarray(sc.q0, dtype=float))
        for path, leaf in jax.tree_util.tree_leaves_with_path(s):
            np.testing.assert_array_equal(np.asarray(leaf), reference[name + jax.tree_util.keystr(path)])


def test_without_a_rotor_the_shipped_results_are_bitwise_those_of_the_code_before_it():
    bitwise_check(["climb-fl"])  # a model-based controller: the rotor-free model in plant and controller


@pytest.mark.slow
def test_without_a_rotor_every_reference_scenario_is_bitwise_that_of_the_code_before_it():
    bitwise_check(["climb-smc", "swing-up-fl-limited", "climb-tail-fl", "climb-plan-0.85625"])


@pytest.mark.slow
def test_torque_replay_through_a_rollout_matches_the_log_replay():
    log = jb.acromonk_log("BF_tvlqr_1x")
    seg = log.stride(1)
    t, q, dq, tau = log.model_frame(seg)
    first, last = 100, 160  # 0.36 s of the swing, no bar within reach
    times, torques = t[first:last] - t[first], tau[first:last]
    robot = jb.acromonk_robot()
    expected = rp.replay(
        robot, 0, jnp.asarray(q[first]), jnp.asarray(dq[first]), jnp.diff(times), jnp.asarray(torques[:-1])
    )
    ctrl = jb.TorqueReplay(time=jnp.asarray(times), torque=jnp.asarray(torques)[:, None])
    sc = jb.acromonk_scenario()
    dt = 1e-4
    config = jb.SimConfig(dt=dt, duration=float(times[-1]) + dt / 2, output="trace", decimate=1)
    params = dataclasses.replace(sc.params(), controller=ctrl, u_max=jnp.inf)
    _, trace = jb.rollout(config, params, jnp.asarray(q[first]), jnp.asarray(dq[first]))
    grid = np.arange(1, trace.q.shape[0] + 1) * dt
    at_log = np.stack([np.interp(times[1:], grid, np.asarray(trace.q)[:, k]) for k in range(2)], axis=-1)
    # the rollout's grid switches the torque up to dt late: an error of order dt, not more
    np.testing.assert_allclose(at_log, np.asarray(expected), atol=2e-3)
    assert np.max(np.abs(np.asarray(expected) - q[first + 1 : last])) > 0.01  # the windows do move


@pytest.mark.slow
def test_four_substeps_per_logged_interval_are_converged():
    log = jb.acromonk_log("ZB_tvlqr_1x")  # the slowest log: 10-21 ms between samples
    w = rp.make_windows([(log, log.stride(1))], 0.5, 0.5)
    coarse = rp.predict(jb.acromonk_robot(), w)
    fine = rp.predict(jb.acromonk_robot(), w, substeps=16)
    assert float(jnp.max(jnp.abs(coarse - fine) * w.mask[..., None])) < 1e-5


def test_the_fit_loss_derivatives_equal_finite_differences():
    # forward mode, as Levenberg-Marquardt takes the fit's Jacobian; one compile gives the loss too
    log = jb.acromonk_log("ZF_pd_1x")
    w = rp.make_windows([(log, log.stride(1))], 0.05, 1.0)  # four 0.05 s windows
    z = jnp.linspace(-0.3, 0.3, len(idf.PARAMETERS))
    along = jax.jit(lambda z, v: jax.jvp(lambda x: idf.loss(x, w), (z,), (v,)))
    eps = 1e-6
    # one parameter of each kind (log, shift, soft), the rotor, the sensor offsets, and a direction mixing all
    names = ("inertia1", "com0", "elbow_coulomb", "rotor_inertia", "shoulder_offset", "elbow_offset")
    directions = [jnp.zeros_like(z).at[list(idf.PARAMETERS).index(n)].set(1.0) for n in names]
    directions.append(jnp.asarray(np.random.default_rng(0).normal(size=len(z))))
    for v in directions:
        fd = (along(z + eps * v, v)[0] - along(z - eps * v, v)[0]) / (2 * eps)
        derivative = along(z, v)[1]
        np.testing.assert_allclose(derivative, fd, rtol=1e-5, atol=1e-10)
        assert abs(float(derivative)) > 1e-6


def test_the_reports_goals_name_each_miss_and_where_the_limits_are_shown():
    from jaxbrach.cli.identify import report_text

    def cells(e25, s25, e5, s5):
        return {"0.25": {"elbow_rms": e25, "shoulder_rms": s25}, "0.5": {"elbow_rms": e5, "shoulder_rms": s5}}

    held_out = {
        "A": {"urdf": cells(0.3, 0.1, 0.5, 0.2), "identified": cells(0.02, 0.01, 0.05, 0.041)},
        "B": {"urdf": cells(0.3, 0.1, 0.5, 0.2), "identified": cells(0.31, 0.01, 0.03, 0.02)},
    }
    g = idf.goal_checks(held_out, seconds=130.0)
    a, b = g["held_out"]["A"], g["held_out"]["B"]
    assert a["elbow_rms"]["met"] and not a["shoulder_rms"]["met"]  # 0.05 meets its goal, 0.041 misses 0.04
    assert b["elbow_rms"]["met"] and b["shoulder_rms"]["met"]
    assert not g["all_met"] and not g["fit_within_goal"] and "What limits it" in idf.LIMITS
    assert not g["identified_better_everywhere"]  # B's elbow at 0.25 s: 0.31 against the URDF's 0.3
    report = {"horizons": ["0.25", "0.5"], "held_out": held_out, "train": {}, "goals": g, "seconds": 130.0}
    report |= {"parameters": {"mass0": 1.0}, "determined": {"urdf": {"mass1": 0.6}, "identified": {"mass1": 0.7}}}
    text = report_text(report)
    assert "elbow <= 0.05 rad met on every log" in text and "shoulder <= 0.04 rad missed on A (0.041)" in text
    g = idf.goal_checks({"B": held_out["B"] | {"identified": cells(0.02, 0.01, 0.03, 0.02)}}, seconds=60.0)
    assert g["all_met"] and g["identified_better_everywhere"] and g["fit_within_goal"] and g["limits"] is None


def test_identify_refuses_an_output_folder_under_a_file(tmp_path):
    (tmp_path / "file").write_text("")
    code, _, err = call(*["identify", "--out", str(tmp_path / "file" / "out")])
    assert code == 2 and "--out" in err and err.count("\n") == 1
    code, _, err = call(*["identify"])
    assert code == 2 and "--out" in err


@pytest.mark.slow
def test_identify_writes_a_loadable_robot_better_than_the_urdf_on_every_held_out_log(tmp_path):
    code, out, _ = call(*["identify", "--out", str(tmp_path), "--json"])
    assert code == 0
    report = json.loads(out)
    assert report == json.loads((tmp_path / "report.json").read_text())
    for log, robots in report["held_out"].items():
        for h in idf.HORIZONS:
            for angle in ("elbow_rms", "shoulder_rms"):
                assert robots["identified"][h][angle] < robots["urdf"][h][angle], (log, h, angle)
    assert report["goals"]["identified_better_everywhere"] and set(report["goals"]["held_out"]) == set(idf.HELD_OUT)
    sc = jb.load_params(tmp_path / "identified.json")
    assert sc.robot.rotor is not None and sc.robot.rotor.gear_ratio == 6.0
    assert report["seconds"] < 120


def test_studies_of_the_ladder_refuse_the_member_axes(tmp_path):
    path = tmp_path / "urdf.json"
    jb.save_params(path, jb.acromonk_scenario(name="acromonk-urdf"))
    for axis in ("q0=0.1", "slope=0.05"):
        code, _, err = call(*["montecarlo", "--params", str(path), "--n", "2", "--random", axis])
        assert code == 2 and f"axis '{axis.split('=')[0]}'" in err and "ladder" in err and err.count("\n") == 1


@pytest.mark.slow
def test_run_and_montecarlo_fly_the_tvlqr_stride_on_the_ladder_like_the_hardware(tmp_path):
    path = tmp_path / "urdf.json"
    jb.save_params(path, jb.acromonk_scenario(name="acromonk-urdf"))
    code, out, _ = call(*["run", "--params", str(path), "--json"])
    run = json.loads(out)
    # the hardware's BF TVLQR strides last 1.939-1.944 s (BF_tvlqr_1x, BF_tvlqr_5x), 0.34 m apart
    assert code == 0 and run["strides"] == 1 and abs(run["first_grasp_time"] - 1.94) < 0.1
    assert abs(run["stride_lengths"][0] - 0.34) < 0.03
    code, out, _ = call(
        *["montecarlo", "--params", str(path), "--n", "2", "--devices", "1", "--random", "capture=0.0", "--json", "-"]
    )
    study = json.loads(out)
    assert code == 0
    row = study["results"]["plan"]["random"]
    assert row["successes"] == row["n"] >= 1  # a study without a perturbation runs the nominal rollout once
    np.testing.assert_allclose(row["first_grasp_s"]["mean"], run["first_grasp_time"], rtol=1e-5)
    code, out, _ = call(
        *["montecarlo", "--params", str(path), "--n", "2", "--devices", "1", "--random", "mass=0.05,capture=0.3"]
    )
    assert code == 0 and "plan" in out


def test_closed_loop_refuses_a_folder_without_identify_output(tmp_path):
    code, _, err = call(*["closed-loop", "--identified", str(tmp_path)])
    assert code == 2 and "identified.json" in err and err.count("\n") == 1
    jb.save_params(tmp_path / "identified.json", jb.acromonk_scenario())
    code, _, err = call(*["closed-loop", "--identified", str(tmp_path)])
    assert code == 2 and "report.json" in err and err.count("\n") == 1


@pytest.mark.slow
def test_the_urdf_robot_flies_each_logged_tvlqr_stride_to_the_bar_near_the_hardware_time():
    from jaxbrach.acromonk import closed_loop as cl

    flights = cl.fly(jb.acromonk_robot())
    assert [f["stride"] for f in flights] == [
        "BF_tvlqr_1x stride 1",
        "BF_tvlqr_5x stride 1",
        "BF_tvlqr_5x stride 3",
        "BF_tvlqr_5x stride 5",
    ]
    for f in flights:
        log = jb.acromonk_log(f["stride"].split()[0])
        seg = log.stride(int(f["stride"].split()[-1]))
        # the release is the log's first swing row; the hardware's swing lasts 1.94 s
        np.testing.assert_array_equal(f["release"][:2], [log.shoulder[seg.start], log.elbow[seg.start]])
        assert 1.93 < f["hardware_time"] < 1.95
        assert f["grasped"] and abs(f["sim_time"] - f["hardware_time"]) < 0.15
        # the simulated grasp: the free hook within the capture radius of the bar 0.34 m ahead
        # (angles from the downward vertical, counter-clockwise; both links 0.31465 m hook to elbow)
        q1, q2 = np.asarray(f["sim_grasp"][:2]) - np.asarray(URDF_OFFSETS)
        length = 0.31465
        hook = length * np.array([np.sin(q1) + np.sin(q1 + q2), -np.cos(q1) - np.cos(q1 + q2)])
        assert np.hypot(*(hook - [0.34, 0.0])) < 0.031
