"""The seed's experiments, run from the named scenarios, against the results the seed reports,
and the sensitivity of the climbs to what the seed leaves open (omega, the impact model).

Windows: swing-up-fl at 2.2 s +- 15 % with peak torque 7.7 N m +- 20 % and the grasp
0.6 m (+- 0.1 m) from the handhold; -limited in the same window with |tau| <= 4 N m; -fast and
-smc at 1.6 s +- 15 %; climb-fl >= 6 strides with |tau| <= 5 N m and no bar strike; climb-smc
>= 8 strides. Variants of one scenario are batched with vmap, one compile per variant family.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxbrach as jb

OMEGAS = (2.5, 3.0, 3.25, 3.5, 3.75, 4.0)  # rad/s; the seed gives none for climbing


def stack(trees):
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x, jnp.float64) for x in xs]), *trees)


def to_numpy(tree):
    return jax.tree.map(np.asarray, tree)


def run_batch(config, params_list, q0_list):
    return to_numpy(jb.simulate(config, stack(params_list), np.array(q0_list, dtype=float), params_batched=True))


def in_window(value, centre, fraction):
    return centre * (1 - fraction) <= value <= centre * (1 + fraction)


# --------------------------------------------------------------------------- swing-up


FL_SWING_UPS = ("swing-up-fl", "swing-up-fl-limited", "swing-up-fl-fast")


@pytest.fixture(scope="module")
def swing_ups():
    scenarios = [jb.scenario(name) for name in FL_SWING_UPS]
    config = scenarios[0].config
    assert all(s.config == config for s in scenarios)  # so one batch runs all three as defined
    batch = run_batch(config, [s.params() for s in scenarios], [s.q0 for s in scenarios])
    out = {name: jax.tree.map(lambda x, i=i: x[i], batch) for i, name in enumerate(FL_SWING_UPS)}
    smc = jb.scenario("swing-up-smc")
    out["swing-up-smc"] = to_numpy(jb.simulate(smc.config, smc.params(), np.asarray(smc.q0, float)))
    return out


def test_swing_up_fl(swing_ups):
    s = swing_ups["swing-up-fl"]
    assert bool(s.success) and int(s.strides) == 1
    assert in_window(float(s.grasp_times[0]), 2.2, 0.15), s.grasp_times
    assert in_window(float(s.max_abs_torque), 7.7, 0.20), s.max_abs_torque
    assert abs(float(np.linalg.norm(s.grasp_points[0])) - 0.6) <= 0.1, s.grasp_points
    assert float(s.grasp_points[0, 0]) > 0  # ahead of the handhold


def test_swing_up_fl_limited(swing_ups):
    s = swing_ups["swing-up-fl-limited"]
    assert jb.scenario("swing-up-fl-limited").u_max == 4.0
    assert bool(s.success)
    assert in_window(float(s.grasp_times[0]), 2.2, 0.15), s.grasp_times
    assert float(s.max_abs_torque) <= 4.0 + 1e-12
    # the limit is active: the unlimited swing-up needs more than 4 N m
    assert float(swing_ups["swing-up-fl"].max_abs_torque) > 4.0


@pytest.mark.parametrize("name", ["swing-up-fl-fast", "swing-up-smc"])
def test_fast_swing_ups(swing_ups, name):
    s = swing_ups[name]
    assert bool(s.success)
    assert in_window(float(s.grasp_times[0]), 1.6, 0.15), (name, s.grasp_times)


def test_swing_up_smc_respects_its_motor(swing_ups):
    assert float(swing_ups["swing-up-smc"].max_abs_torque) <= jb.scenario("swing-up-smc").u_max + 1e-12


# --------------------------------------------------------------------------- climbing


def omega_variants(name, impact):  # climb-smc here; climb-fl's twin is conftest.climb_fl_runs
    """The scenario with each omega in OMEGAS (its own oscillator otherwise), one batch."""
    sc = jb.scenario(name)
    config = dataclasses.replace(sc.config, impact=impact)
    params = []
    for omega in OMEGAS:
        osc = sc.oscillator
        params.append(
            dataclasses.replace(sc.params(), oscillator=dataclasses.replace(osc, omega=jnp.full_like(osc.omega, omega)))
        )
    return run_batch(config, params, [sc.q0] * len(OMEGAS))


def as_batch(runs):
    """conftest's per-run climb-fl summaries, stacked over OMEGAS like ``omega_variants``."""
    assert tuple(k for k in runs if k != "swing-up-fl") == OMEGAS
    return jax.tree.map(lambda *xs: np.stack(xs), *[runs[w] for w in OMEGAS])


@pytest.fixture(scope="module")
def climbs(climb_fl_runs):
    """``climbs(name, impact)``: climb-fl (batched in conftest, shared with test_rollout) or
    climb-smc over OMEGAS, with the plastic or the arrest impact, each run on first use."""
    cache = {}

    def get(name, impact="plastic"):
        if (name, impact) not in cache:
            runs = as_batch(climb_fl_runs(impact=impact)) if name == "climb-fl" else omega_variants(name, impact)
            cache[name, impact] = runs
        return cache[name, impact]

    return get


def scenario_entry(batch, name):
    """The batch entry that is the scenario as defined (its own omega and impact model)."""
    sc = jb.scenario(name)
    assert sc.config.impact == "plastic"
    omega = float(np.asarray(sc.oscillator.omega).reshape(-1)[0])
    assert np.all(np.asarray(sc.oscillator.omega) == omega)
    return jax.tree.map(lambda x: x[OMEGAS.index(omega)], batch)


def test_climb_fl(climbs):
    s = scenario_entry(climbs("climb-fl"), "climb-fl")
    assert int(s.strides) >= 6
    assert bool(s.success) and jb.FAILURES[int(s.failure)] == "none"  # no bar strike
    assert float(s.max_abs_torque) <= 5.0 + 1e-12
    # up the 0.1 rad member: every grasp is further along and higher than the last
    points = s.grasp_points[: int(s.strides)]
    along = points @ np.array([np.cos(0.1), np.sin(0.1)])
    assert np.all(np.diff(np.concatenate([[0.0], along])) > 0.1)
    assert float(s.climb) > 0.2


def test_climb_smc(climbs):
    s = scenario_entry(climbs("climb-smc"), "climb-smc")
    assert int(s.strides) >= 8
    assert bool(s.success) and jb.FAILURES[int(s.failure)] == "none"
    assert float(s.max_abs_torque) <= jb.scenario("climb-smc").u_max + 1e-12
    assert float(s.climb) > 0.2


def strides_by_omega(batch):
    return dict(zip(OMEGAS, batch.strides.tolist()))


def test_climb_fl_depends_on_omega(climbs):
    """Measured (docs/conventions.md): with the plastic impact, climb-fl makes its six strides only for
    omega in {3.5, 3.75} of the omegas tried; at 3.25 rad/s and below the first swing is too slow
    and the gripper strikes the bar short of the minimum stride; at 4.0 it stalls after 4."""
    plastic = climbs("climb-fl")
    counts = strides_by_omega(plastic)
    assert {w for w, n in counts.items() if n >= 6} == {3.5, 3.75}, counts
    assert counts[2.5] == counts[3.0] == counts[3.25] == 0
    slow = [jb.FAILURES[int(k)] for k in plastic.failure[:3]]
    assert slow == ["gripper_strike"] * 3
    assert 0 < counts[4.0] < 6


@pytest.mark.slow
def test_climb_fl_impact_model(climbs):
    """Measured: arrest (all velocity lost at each grasp) gives climb-fl the same omega window,
    but different strides: the grasps after the first differ, so the climb depends on the model."""
    plastic, arrest = climbs("climb-fl"), climbs("climb-fl", "arrest")
    counts = strides_by_omega(arrest)
    assert {w for w, n in counts.items() if n >= 6} == {3.5, 3.75}, counts
    ok = [OMEGAS.index(w) for w in (3.5, 3.75)]
    # identical up to the first grasp, different afterwards
    np.testing.assert_array_equal(arrest.grasp_times[ok, 0], plastic.grasp_times[ok, 0])
    assert np.all(np.abs(arrest.grasp_times[ok, 1:] - plastic.grasp_times[ok, 1:]) > 1e-4)
    assert np.all(np.abs(arrest.climb[ok] - plastic.climb[ok]) > 0.01)


@pytest.mark.slow
def test_climb_smc_depends_on_omega_and_impact_model(climbs):
    """Measured: with the plastic impact climb-smc makes its eight strides for omega in
    {3.0, 3.25, 3.5} only; with arrest it makes them for every omega from 2.5 to 4.0 rad/s."""
    plastic = strides_by_omega(climbs("climb-smc"))
    arrest = strides_by_omega(climbs("climb-smc", "arrest"))
    assert {w for w, n in plastic.items() if n >= 8} == {3.0, 3.25, 3.5}, plastic
    assert all(n >= 8 for n in arrest.values()), arrest
