"""Smoke run of the throughput benchmark at a tiny size (no timing assertions), and a check of
its NumPy peer implementation against jaxbrach's own dynamics and controller."""

import importlib.util
import json
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

import jaxbrach as jb

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("scipy") is None or importlib.util.find_spec("diffrax") is None,
    reason="benchmark extras (scipy, diffrax) not installed",
)


@pytest.fixture(scope="module")
def report():
    out = subprocess.run(
        [sys.executable, "-m", "jaxbrach", "bench", "--tiny", "--json"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout)


@pytest.mark.slow
def test_report_has_every_field_and_system(report):
    assert {"machine", "results", "ratios"} <= set(report)
    systems = {r["system"] for r in report["results"]}
    assert {"jaxbrach", "bare-rk4", "diffrax", "numpy", "scipy"} <= systems
    for r in report["results"]:
        assert {"system", "dtype", "batch", "rollout_steps_per_s", "compile_s", "peak_mem_mb"} <= set(r)
        assert r["dtype"] in ("float32", "float64")
        assert np.isfinite(r["rollout_steps_per_s"]) and r["rollout_steps_per_s"] > 0
        assert r["compile_s"] >= 0
    assert "jaxbrach/diffrax float32 B=2" in report["ratios"]


@pytest.fixture(scope="module")
def throughput():
    from jaxbrach.bench import throughput  # noqa: PLC0415 (its peers import scipy and diffrax)

    return throughput


@pytest.mark.slow
def test_plot_is_written(report, throughput, tmp_path):
    path = tmp_path / "throughput.png"
    throughput.plot(report, str(path))
    assert path.stat().st_size > 1000


def test_numpy_peer_matches_jaxbrach_vector_field(throughput):
    peer = throughput.NumpyPeer(jnp.float64)
    sc = jb.scenario("climb-fl")
    params = sc.params()
    rng = np.random.default_rng(3)
    q = rng.uniform(-2, 2, (8, 2))
    dq = rng.uniform(-3, 3, (8, 2))
    clock = rng.uniform(0, 2, 8)
    for support in (0, 1):
        c = jb.chain(params.robot, support)
        got = peer.field(peer._c(np.full(8, support)), clock, q[:, 0], q[:, 1], dq[:, 0], dq[:, 1])
        for k in range(8):
            terms = jb.model_terms(c, jnp.asarray(q[k]), jnp.asarray(dq[k]))
            osc = params.oscillator
            w = float(osc.omega[0])
            a = float(osc.alpha0[0]) * np.cos(w * clock[k]) + float(osc.nu0[0]) / w * np.sin(w * clock[k])
            da = float(osc.nu0[0]) * np.cos(w * clock[k]) - float(osc.alpha0[0]) * w * np.sin(w * clock[k])
            tau = jb.limit_torque(params.controller.torque(terms, q[k], dq[k], a, da, -w * w * a), params.u_max)
            acc = jb.acceleration(terms, tau)
            np.testing.assert_allclose([got[2][k], got[3][k]], np.asarray(acc), rtol=1e-10, atol=1e-10)
