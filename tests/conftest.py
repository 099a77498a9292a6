"""Shared test set-up for the jaxbrach suite.

Precision policy (whole suite): float64 is enabled globally, here, at import time, before any
test module creates a JAX array, so physics checks can use tolerances such as 1e-10 and the
rollout tests compare results to 1e-12. Tests that check float32 behaviour do so explicitly:
``jaxbrach.cast(params, jnp.float32)`` and a float32 ``q0`` (the rollout state follows q0's dtype).

Hypothesis runs without a deadline (the first example of a property compiles) and with a fixed
example budget so the suite's run time is predictable.
"""

import os
import pathlib

import jax

jax.config.update("jax_enable_x64", True)

# Compiled programs are kept on disk, in the checkout's .pytest_cache: the two xdist workers, the
# test modules and the command-line subprocesses compile many of the same rollouts. The cache
# key is the program and the compiler, so a changed program compiles anew.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(pathlib.Path(__file__).parents[1] / ".pytest_cache" / "jax"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update(
    "jax_persistent_cache_min_compile_time_secs", float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"])
)

import contextlib  # noqa: E402
import dataclasses  # noqa: E402
import io  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

import jaxbrach as jb  # noqa: E402

settings.register_profile("jaxbrach", deadline=None, max_examples=40, derandomize=True)
settings.load_profile("jaxbrach")

CLIMB_OMEGAS = (2.5, 3.0, 3.25, 3.5, 3.75, 4.0)  # rad/s; the seed gives no omega for climbing


@pytest.fixture(scope="session")
def climb_fl_runs():
    """``get(impact, swap, dtype)``: one batched run, under climb-fl's config, of the swing-up-fl
    scenario and of climb-fl with each omega in ``CLIMB_OMEGAS``; a dict of per-run summaries
    (numpy) keyed ``"swing-up-fl"`` and by omega. Shared by test_rollout and test_scenarios so
    each (impact, swap, dtype) compiles once per test run."""
    cache = {}
    swing, climb = jb.scenario("swing-up-fl"), jb.scenario("climb-fl")

    def get(impact="plastic", swap="physical", dtype="float64"):
        key = (impact, swap, dtype)
        if key not in cache:
            members = [swing.params()] + [
                dataclasses.replace(
                    climb.params(),
                    oscillator=dataclasses.replace(
                        climb.oscillator, omega=jnp.full_like(climb.oscillator.omega, omega)
                    ),
                )
                for omega in CLIMB_OMEGAS
            ]
            params = jb.cast(jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *members), dtype)
            q0 = np.array([swing.q0] + [climb.q0] * len(CLIMB_OMEGAS), dtype=dtype)
            config = dataclasses.replace(climb.config, impact=impact, swap=swap)
            batch = jax.tree.map(np.asarray, jb.simulate(config, params, q0, params_batched=True))
            labels = ["swing-up-fl", *CLIMB_OMEGAS]
            cache[key] = {label: jax.tree.map(lambda x, i=i: x[i], batch) for i, label in enumerate(labels)}
        return cache[key]

    return get


def cli_call(*argv):
    """Run the jaxbrach command in-process: (exit code, stdout, stderr)."""
    from jaxbrach import cli  # noqa: PLC0415

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli.main(list(argv))
        except SystemExit as exc:  # argparse's own errors
            code = exc.code
    return code, out.getvalue(), err.getvalue()


def two_device_process(script: str):
    """Start ``python -c script`` with two forced CPU devices (stdout, stderr piped, text); a
    generator for a fixture: it yields the process and kills it if it is still running at the end."""
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    proc = subprocess.Popen(
        [sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    yield proc
    if proc.poll() is None:
        proc.kill()


def rk4_energy_run(robot, q0, dq0, support, tau, dt=1e-3, steps=10_000):
    """Energy at start and after ``steps`` RK4 steps (s ``dt``) of the robot under constant
    ``tau`` (0 for the passive robot), from ``(q0, dq0)`` (any number of coordinates)."""
    n = q0.shape[0]

    def f(y):
        q, dq = y[:n], y[n:]
        return jnp.concatenate([dq, jb.forward_dynamics(robot, q, dq, tau, support)])

    def rk4(y, _):
        k1 = f(y)
        k2 = f(y + 0.5 * dt * k1)
        k3 = f(y + 0.5 * dt * k2)
        k4 = f(y + dt * k3)
        return y + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4), None

    y0 = jnp.concatenate([q0, dq0])
    y1, _ = jax.lax.scan(rk4, y0, None, length=steps)
    return jb.energy(robot, y0[:n], y0[n:], support), jb.energy(robot, y1[:n], y1[n:], support), y1


def pytest_collection_modifyitems(config, items):
    """Groups for pytest-xdist (``make test`` runs ``-n 2 --dist loadgroup``): a test module is one
    group, so its module-scoped set-up compiles once on one worker; each notebook is a group of
    its own (they are independent and the longest tests). The notebooks are collected first, so
    the longest work starts first and the other worker takes the modules meanwhile."""
    notebooks = "tests/test_notebooks.py"
    for item in items:
        module = item.nodeid.split("::")[0]
        alone = module == notebooks and "quick_mode" in item.nodeid
        item.add_marker(pytest.mark.xdist_group(item.nodeid if alone else module))
    items.sort(key=lambda item: not item.nodeid.startswith(notebooks))
