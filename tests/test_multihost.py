"""Several hosts: two local processes joined by ``jax.distributed`` give one process's statistics.

docs/multihost.md's recipe, run as two processes on 127.0.0.1 (a free port, gloo CPU
collectives, one CPU device each) standing in for two hosts; the same tiny study runs in this
process on one device with another chunk size and lane count, alongside them.
"""

import json
import os
import socket
import subprocess
import sys

import pytest

import jaxbrach as jb

STUDY = jb.Study(
    scenario="climb-fl", n=8, seed=3, axes=(("mass", (0.25,)),), controllers=("fl",), duration=3.0, target_strides=1
)
TIMEOUT_S = 240  # a bound on the whole exchange; under a light load it takes about 20 s

_HOST = f"""
import json, sys

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_cpu_collectives_implementation", "gloo")
process_id, port = int(sys.argv[1]), sys.argv[2]
jax.distributed.initialize(coordinator_address="127.0.0.1:" + port, num_processes=2, process_id=process_id,
                           coordinator_bind_address="127.0.0.1:" + port, initialization_timeout=60)

import jaxbrach as jb  # noqa: E402  (after initialize)

r = jb.run_study(jb.{STUDY!r}, chunk=16, lanes=4, progress=False)
print(json.dumps({{"devices": r.run["devices"], "processes": r.run["processes"], "results": r.results()}}))
"""


def _gloo_missing():
    """Why this jaxlib cannot join CPU processes with gloo, or None."""
    try:
        from jax._src.lib import _jax
    except ImportError as err:
        return f"jaxlib's extension module is not where this test looks for gloo ({err})"
    if not hasattr(_jax, "make_gloo_tcp_collectives"):
        return "this jaxlib has no gloo CPU collectives"
    return None


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def hosts():
    reason = _gloo_missing()
    if reason:
        pytest.skip(reason)
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}  # one CPU device per process
    env["JAX_PLATFORMS"] = "cpu"
    port = str(_free_port())
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _HOST, str(i), port],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        for i in range(2)
    ]
    yield procs
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait()


@pytest.mark.slow
def test_two_processes_give_the_counts_of_one(hosts):
    one = jb.run_study(STUDY, chunk=5, lanes=3, progress=False)  # while the two processes work
    expected = json.loads(json.dumps(one.results()))
    for i, proc in enumerate(hosts):
        try:
            out, err = proc.communicate(timeout=TIMEOUT_S)
        except subprocess.TimeoutExpired:
            pytest.fail(f"process {i} of 2 did not finish within {TIMEOUT_S} s")
        assert proc.returncode == 0, f"process {i}: {err[-3000:]}"
        doc = json.loads(out.strip().splitlines()[-1])
        assert (doc["devices"], doc["processes"]) == (2, 2)
        assert doc["results"] == expected  # every process holds the whole study's statistics
    counts = [(t.successes, t.n) for t in one.tallies["fl"]]
    assert counts[0] == (8, 8) and counts[1][0] < 8  # nominal grasps; the mass error costs some
