"""Gradients through grasps checked against finite differences of ``jaxbrach run``.

The expected derivatives are central differences of the simulator's forward output, obtained by
running ``jaxbrach run NAME --x64 --json`` with the parameter moved up and down (that path
applies overrides with its own code, not with ``jaxbrach.jacobian``). Float64 throughout
(tests/conftest.py). Step sizes: the smoothed Coulomb friction (scale 0.01 rad/s) makes the
outputs smooth but sharply curved in the parameters, so central differences need a relative
step near 1e-6 (at 1e-5 the truncation error on d/domega of climb-fl reaches 3e-3); each
derivative is checked at two steps, 1e-6 and 2e-6 relative.
"""

import contextlib
import dataclasses
import io
import json

import jax.numpy as jnp
import numpy as np
import pytest

import jaxbrach as jb
from jaxbrach import cli

WRT = ("lam1", "lam2", "alpha0", "nu0", "omega")
STEPS = (1e-6, 2e-6)  # relative finite-difference steps
TOL = 1e-3
# Overrides shared by `run` and `grad`: one horizon just past climb-fl's third grasp (4.14 s),
# and the same static settings for both scenarios so that each command compiles once. With them
# swing-up-fl grasps at 2.05 s, then strikes the bar at 2.56 s, which ends (freezes) its rollout.
OVERRIDES = ["--strides", "3", "--duration", "4.3"]
CASES = {"swing-up-fl": 1, "climb-fl": 3}  # strides made


def cli_json(*argv):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = cli.main(list(argv))
    assert rc == 0
    return json.loads(out.getvalue())


def base_value(name, param):
    sc = jb.scenario(name)
    source = sc.oscillator if param in ("alpha0", "nu0", "omega") else sc.controller
    return float(np.ravel(getattr(source, param))[0])


def finite_differences(name):
    """{param: {h: (d_lengths, d_times)}} from central differences of `jaxbrach run`."""
    result = {}
    for param in WRT:
        p0 = base_value(name, param)
        result[param] = {}
        for rel in STEPS:
            h = rel * max(abs(p0), 1.0)
            up, down = (
                cli_json("run", name, "--x64", "--json", *OVERRIDES, f"--{param}={p0 + s * h!r}") for s in (1, -1)
            )
            assert up["strides"] == down["strides"], f"{name}: strides change with {param}"
            result[param][rel] = tuple(
                (np.array(up[key]) - np.array(down[key])) / (2 * h) for key in ("stride_lengths", "grasp_times")
            )
    return result


@pytest.fixture(scope="module")
def checked():
    out = {}
    for name in CASES:
        grad = cli_json("grad", name, "--wrt", ",".join(WRT), "--x64", "--json", *OVERRIDES)
        run = cli_json("run", name, "--x64", "--json", *OVERRIDES)
        out[name] = (grad, run, finite_differences(name))
    return out


def relative_error(ad, fd):
    return np.abs(ad - fd) / np.abs(fd)


@pytest.mark.parametrize("name", list(CASES))
def test_grad_matches_central_differences_of_run(checked, name):
    grad, run, fd = checked[name]
    strides = CASES[name]
    assert grad["wrt"] == list(WRT) and grad["strides"] == run["strides"] == strides
    np.testing.assert_allclose(grad["stride_lengths"], run["stride_lengths"], rtol=1e-12)
    np.testing.assert_allclose(grad["grasp_times"], run["grasp_times"], rtol=1e-12)
    d_lengths = np.array(grad["d_stride_lengths"])  # (strides, len(WRT))
    d_times = np.array(grad["d_grasp_times"])
    assert d_lengths.shape == d_times.shape == (strides, len(WRT))
    for j, param in enumerate(WRT):
        for rel in STEPS:
            fd_lengths, fd_times = fd[param][rel]
            assert np.all(relative_error(d_lengths[:, j], fd_lengths) <= TOL), (param, rel, d_lengths[:, j], fd_lengths)
            assert np.all(relative_error(d_times[:, j], fd_times) <= TOL), (param, rel, d_times[:, j], fd_times)


@pytest.mark.slow
def test_step_end_reset_misses_the_event_time_term(checked):
    """The masked step-end reset's gradient is wrong; the located event's is right."""
    grad, _, fd = checked["swing-up-fl"]
    sc = jb.scenario("swing-up-fl")
    config = dataclasses.replace(sc.config, duration=4.3, target_strides=3, event="step_end")
    naive = jb.jacobian(config, sc.params(), jnp.zeros(2), WRT)
    assert int(naive.strides) == 1
    fd_lengths = np.array([fd[p][STEPS[0]][0][0] for p in WRT])
    fd_times = np.array([fd[p][STEPS[0]][1][0] for p in WRT])
    # located: every entry agrees with the central differences
    assert np.all(relative_error(np.array(grad["d_grasp_times"][0]), fd_times) <= TOL)
    assert np.all(relative_error(np.array(grad["d_stride_lengths"][0]), fd_lengths) <= TOL)
    # step end: the grasp time sits on the grid, so its gradient is identically zero ...
    np.testing.assert_array_equal(np.asarray(naive.jacobian.grasp_times[0]), 0.0)
    assert np.all(np.abs(fd_times) > 1e-5)
    # ... and the stride length misses the gripper's motion over dt*/dp: off by 24% in alpha0
    err = relative_error(np.asarray(naive.jacobian.stride_lengths[0]), fd_lengths)
    assert err[WRT.index("alpha0")] > 0.1, err


@pytest.mark.slow
def test_gradients_finite_for_random_initial_configurations(checked):
    """Reverse mode (jax.jacrev over checkpointed chunks) for 64 starting configurations: every
    derivative is finite, those of slots not reached are zero (their values nan) and the first
    row, the scenario's own start, equals forward mode's Jacobian from `jaxbrach grad`."""
    grad = checked["swing-up-fl"][0]
    sc = jb.scenario("swing-up-fl")
    config = dataclasses.replace(sc.config, duration=2.2, max_strides=2, checkpoint=True)
    rng = np.random.default_rng(3)
    q0 = np.stack([rng.uniform(-1.0, 1.0, 64), rng.uniform(-1.5, 1.5, 64)], axis=-1)
    q0[0] = sc.q0
    sens = jb.jacobian(config, sc.params(), q0, WRT, mode="reverse")
    made = np.arange(2) < np.asarray(sens.strides)[:, None]  # (64, 2)
    assert 16 <= made[:, 0].sum() and not made[:, 1].any()  # enough grasps for a meaningful check
    for key in ("stride_lengths", "grasp_times"):
        value = np.asarray(getattr(sens.values, key))
        d = np.asarray(getattr(sens.jacobian, key))
        assert d.shape == (64, 2, len(WRT))
        assert np.all(np.isfinite(d)) and np.all(np.isnan(value[~made]))
        np.testing.assert_array_equal(d[~made], 0.0)
        np.testing.assert_allclose(d[0, 0], grad["d_" + key][0], rtol=1e-9)
    for key in ("climb", "max_abs_torque"):
        assert np.all(np.isfinite(np.asarray(getattr(sens.jacobian, key))))


def test_with_parameters_scalars_and_schedules():
    params = jb.scenario("climb-fl").params()
    p = jb.with_parameters(params, {"lam2": 4.0, "alpha0": jnp.array([-1.7, -1.9]), "omega": 3.0})
    assert p.controller == jb.FeedbackLinearization(5.0, 4.0)
    np.testing.assert_array_equal(p.oscillator.alpha0, [-1.7, -1.9])
    np.testing.assert_array_equal(p.oscillator.nu0, [1.3, 1.3])  # last entry repeats
    np.testing.assert_array_equal(p.oscillator.omega, [3.0, 3.0])
    values = jb.get_parameters(p, ["lam2", "alpha0"])
    assert float(values["lam2"]) == 4.0 and values["alpha0"].shape == (2,)


@pytest.mark.parametrize(
    "wrt, message",
    [
        ("lam1,k0", "'k0' is not a parameter of FeedbackLinearization"),
        ("omega,omega", "omega given more than once"),
        ("lam1,,nu0", "'' is not a parameter"),
    ],
)
def test_grad_rejects_bad_wrt_before_compiling(capsys, wrt, message):
    assert cli.main(["grad", "swing-up-fl", "--wrt", wrt]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_api_rejects_bad_names_and_mode():
    sc = jb.scenario("swing-up-smc")
    with pytest.raises(jb.InputError, match="'lam2' is not a parameter of SlidingMode"):
        jb.jacobian(sc.config, sc.params(), jnp.zeros(2), ["lam2"])
    with pytest.raises(jb.InputError, match="mode='sideways'"):
        jb.jacobian(sc.config, sc.params(), jnp.zeros(2), ["k0"], mode="sideways")
    with pytest.raises(jb.InputError, match="wrt is empty"):
        jb.jacobian(sc.config, sc.params(), jnp.zeros(2), [])
