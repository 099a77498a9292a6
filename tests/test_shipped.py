"""The results shipped with the package (jaxbrach/data/scenarios/*.json): each is a named
scenario that loads, records where it came from, and replays what it claims."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

import jaxbrach as jb
from jaxbrach.cli import main

SHIPPED = jb.shipped()


def test_shipped_names_are_scenarios_listed_and_distinct_from_the_seeds():
    assert set(SHIPPED).isdisjoint(jb.SCENARIOS)
    assert jb.scenario_names() == [*jb.SCENARIOS, *SHIPPED]
    with pytest.raises(jb.InputError, match="choose one of"):
        jb.scenario("no-such-result")


def test_list_shows_every_scenario(capsys):
    assert main(["list"]) == 0
    names = [line.split()[0] for line in capsys.readouterr().out.splitlines()]
    assert names == [*jb.scenario_names(), *jb.REALAIGYM_SCENARIOS]  # RealAIGym's tasks: robustness only


@pytest.mark.skipif(not SHIPPED, reason="no shipped results")
@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_file_has_its_provenance(name):
    sc = jb.scenario(name)
    assert sc.name == name and sc.summary and sc.seed_result
    prov = sc.provenance
    for key in ("command", "commit", "created"):
        assert prov.get(key), f"{name}: provenance lacks {key}"
    assert prov["command"].startswith(("python -m tuning", "jaxbrach"))
    with open(SHIPPED[name]) as fh:
        json.load(fh)  # plain JSON, no NaN


@pytest.mark.skipif(not SHIPPED, reason="no shipped results")
def test_shipped_climbs_replay_their_strides():
    """Every shipped climb replays (float32, as `jaxbrach run NAME`) to its target strides with
    no failure, within its motor limits."""
    for name in SHIPPED:
        sc = jb.scenario(name)
        s = jb.simulate(sc.config, jb.cast(sc.params(), jnp.float32), jnp.asarray(sc.q0, jnp.float32))
        assert bool(s.success) and int(s.strides) == sc.config.target_strides, (name, int(s.failure))
        peaks = np.atleast_1d(np.asarray(s.max_abs_torque))
        assert peaks[0] <= sc.u_max + 1e-4, name


@pytest.mark.skipif(not SHIPPED, reason="no shipped results")
def test_a_study_of_a_shipped_result_runs_its_own_controller():
    """`jaxbrach montecarlo --scenario NAME` of a shipped result compares no other controllers:
    by default the study runs the file's own law (the seed's names run fl, smc and td)."""
    name = sorted(SHIPPED)[0]
    study = jb.Study(scenario=name)
    assert study.controllers == (jb.controller_kind(jb.scenario(name).controller),)
    assert jb.Study(scenario="climb-fl").controllers == ("fl", "smc", "td")
