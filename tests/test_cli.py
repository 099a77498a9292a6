"""The ``jaxbrach`` command: ``list``, ``run --json``, overrides, input errors, figures.

In-process calls of ``jaxbrach.cli.main`` (one subprocess checks the installed console script).
Works with or without x64 enabled globally: ``run`` simulates in float32 unless ``--x64``.
"""

import json
import math
import os
import subprocess
import sys

import jax
import numpy as np
import pytest
from conftest import cli_call as call

from jaxbrach import cli

SEED_NAMES = (
    "swing-up-fl",
    "swing-up-fl-limited",
    "swing-up-fl-fast",
    "swing-up-smc",
    "climb-fl",
    "climb-smc",
    "swing-up-td",
    "brachiate-td",
    "climb-tail-fl",
)
KEYS = {
    "scenario": str,
    "strides": int,
    "grasp_times": list,
    "grasp_points": list,
    "stride_lengths": list,
    "max_abs_torque": float,
    "success": bool,
}


def run_json(*argv):
    code, out, err = call("run", *argv, "--json")
    assert code == 0, err
    lines = out.strip().splitlines()
    assert len(lines) == 1, out  # exactly one JSON object
    return json.loads(lines[0])


@pytest.fixture(scope="module")
def swing_up():
    return run_json("swing-up-fl")


def test_list_names_every_scenario_with_its_seed_result():
    code, out, _ = call("list")
    assert code == 0
    lines = out.strip().splitlines()
    seeds = [line for line in lines if line.split()[0] in SEED_NAMES]
    assert sorted(line.split()[0] for line in seeds) == sorted(SEED_NAMES)
    assert all("[seed:" in line for line in seeds)
    acrobot = [line for line in lines if "[realaigym:" in line]  # their acrobot tasks, for robustness
    assert sorted(line.split()[0] for line in acrobot) == ["realaigym-acrobot-riccati", "realaigym-acrobot-tvlqr"]
    assert all("[result:" in line for line in lines if line not in seeds + acrobot)  # the shipped results


def test_run_json_keys_types_and_seed_grasp_time(swing_up):
    rec = swing_up
    for key, kind in KEYS.items():
        assert isinstance(rec[key], kind), (key, rec[key])
    assert rec["scenario"] == "swing-up-fl"
    assert rec["failure"] is None and rec["success"] is True
    assert rec["strides"] == 1 == len(rec["grasp_times"]) == len(rec["grasp_points"]) == len(rec["stride_lengths"])
    assert rec["first_grasp_time"] == rec["grasp_times"][0]
    assert abs(rec["first_grasp_time"] - 2.2) <= 0.15 * 2.2  # the seed: bar at 2.2 s
    x, y = rec["grasp_points"][0]
    assert rec["stride_lengths"][0] == pytest.approx(math.hypot(x, y), rel=1e-5)  # from the origin
    assert abs(y) <= 0.0101  # on the horizontal member, within the 1 cm capture tolerance
    assert rec["max_abs_torque"] > 4.0  # unlimited FL swing-up needs more than the 4 N m motor


def test_torque_override_and_human_report():
    assert run_json("swing-up-fl", "--umax", "4")["max_abs_torque"] <= 4.0 + 1e-5
    code, out, _ = call("run", "swing-up-fl", "--umax", "4")
    assert code == 0
    assert out.startswith("swing-up-fl: 1 of 1 strides, success")
    assert "limit +-4 N m" in out


def _spec(*argv):
    return cli.run_scenario(argv)


def test_schedule_and_other_overrides_are_applied():
    spec = _spec(
        "climb-fl",
        "--alpha0",
        "1.57,-1.8",
        "--omega=3.5,3.25,3",
        "--q0",
        "-0.6,-1.2",
        "--strides",
        "3",
        "--impact",
        "arrest",
        "--swap",
        "relabel",
        "--slope",
        "0.05",
        "--lam2",
        "4",
        "--dt",
        "0.002",
        "--duration",
        "5",
    )
    params = spec.params()
    osc = params.oscillator
    np.testing.assert_allclose(osc.alpha0, [1.57, -1.8, -1.8], rtol=1e-6)  # last entry repeats
    np.testing.assert_allclose(osc.nu0, [1.3, 1.3, 1.3], rtol=1e-6)  # the scenario's value
    np.testing.assert_allclose(osc.omega, [3.5, 3.25, 3.0], rtol=1e-6)
    assert spec.q0 == (-0.6, -1.2)
    c = spec.config
    assert (c.target_strides, c.impact, c.swap, c.dt, c.duration) == (3, "arrest", "relabel", 0.002, 5.0)
    assert float(params.world.slope) == pytest.approx(0.05)
    assert float(params.controller.lam2) == 4.0 and float(params.controller.lam1) == 5.0


BAD = [
    (("nope",), "'nope'"),
    (("swing-up-fl", "--dt", "0"), "--dt=0"),
    (("swing-up-fl", "--dt", "-0.001"), "--dt=-0.001"),
    (("swing-up-fl", "--duration", "0"), "--duration=0"),
    (("swing-up-fl", "--duration", "nan"), "--duration=nan"),
    (("swing-up-fl", "--lam1", "0"), "--lam1=0"),
    (("swing-up-fl", "--lam2", "-5"), "--lam2=-5"),
    (("swing-up-smc", "--k0", "0"), "--k0=0"),
    (("swing-up-smc", "--eps", "-1"), "--eps=-1"),
    (("swing-up-fl", "--omega", "0"), "--omega=0"),
    (("climb-fl", "--omega", "3.5,-1"), "--omega=-1"),
    (("swing-up-fl", "--slope", "1.6"), "--slope=1.6"),
    (("swing-up-fl", "--slope", "-1.5708"), "--slope=-1.5708"),
    (("swing-up-fl", "--umax", "0"), "--umax=0"),
    (("swing-up-fl", "--umax", "inf"), "--umax=inf"),
    (("swing-up-fl", "--umax", "-4"), "--umax=-4"),
    (("swing-up-fl", "--q0", "0.1"), "--q0='0.1'"),
    (("swing-up-fl", "--q0", "1,2,3"), "--q0='1,2,3'"),
    (("swing-up-fl", "--q0", "nan,0"), "--q0=nan"),
    (("swing-up-fl", "--q0", "0,inf"), "--q0=inf"),
    (("swing-up-fl", "--q0", "a,b"), "--q0='a'"),
    (("swing-up-fl", "--alpha0", "x"), "--alpha0='x'"),
    (("swing-up-smc", "--lam2", "5"), "--lam2 does not apply to swing-up-smc"),
    (("swing-up-fl", "--k0", "3"), "--k0 does not apply to swing-up-fl"),
    (("climb-fl", "--eps", "0.01"), "--eps does not apply to climb-fl"),
    (("swing-up-td", "--c2", "0.1"), "--c2 does not apply to swing-up-td"),
    (("swing-up-fl", "--impact", "elastic"), "--impact='elastic'"),
    (("swing-up-fl", "--swap", "mirror"), "--swap='mirror'"),
    (("swing-up-fl", "--strides", "0"), "--strides='0'"),
    (("swing-up-fl", "--plot", "figure.pdf"), "--plot='figure.pdf'"),
    (("swing-up-fl", "--animate", "README.md/a.gif"), "is a file, so nothing can be written under it"),
]


@pytest.mark.parametrize("argv, needle", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input_is_one_line_exit_2(argv, needle):
    code, out, err = call("run", *argv)
    assert code == 2
    assert out == ""
    assert err.startswith("jaxbrach: error: ") and err.endswith("\n") and err.count("\n") == 1, err
    assert needle in err, err


def test_plot_and_animate_write_files(tmp_path):
    panels, gif = tmp_path / "run.png", tmp_path / "run.gif"
    rec = run_json("swing-up-fl", "--duration", "0.3", "--plot", str(panels), "--animate", str(gif))
    assert rec["strides"] == 0 and rec["failure"] == "timeout" and rec["first_grasp_time"] is None
    for path, magic in ((panels, b"\x89PNG"), (tmp_path / "run-configurations.png", b"\x89PNG"), (gif, b"GIF8")):
        assert path.read_bytes()[:4] == magic
        assert 1_000 < path.stat().st_size < 500_000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run-configurations.png", "run.gif", "run.png"]


def test_x64_runs_in_float64():
    before = jax.config.jax_enable_x64
    try:
        rec = run_json("swing-up-fl", "--x64", "--duration", "0.05")
        assert jax.config.jax_enable_x64
        assert rec["strides"] == 0 and rec["failure"] == "timeout"
    finally:
        jax.config.update("jax_enable_x64", before)


def test_console_script_bad_input_exits_2_without_traceback():
    script = os.path.join(os.path.dirname(sys.executable), "jaxbrach")
    argv = [script] if os.path.exists(script) else [sys.executable, "-m", "jaxbrach"]
    proc = subprocess.run([*argv, "run", "swing-up-fl", "--dt", "0"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip() == "jaxbrach: error: --dt=0 must be a positive finite number"
    assert "Traceback" not in proc.stderr
