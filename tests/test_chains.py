"""The documented chains that regenerate shipped results, end to end at tiny sizes (slow tier):
``python -m tuning steep`` (climb, bound with a tail, tracking) and ``python -m tuning ship``."""

import json
import os

import jax
import pytest

import jaxbrach as jb
from tuning import steep_table
from tuning.__main__ import main as tuning_main


@pytest.mark.slow
def test_steep_chain_climbs_bounds_tracks_and_resumes(tmp_path, capsys):
    """One stride at 0.3 rad: the climb is found, the bound walks it (and a light tail) and
    re-solves it at 2x the steps, each re-solved plan is tracked and replays from its parameter
    file; a rerun resumes every stage from its checkpoints and reports the same."""
    jax.config.update("jax_enable_x64", True)
    out = str(tmp_path / "steep")
    argv = [
        "steep",
        "--slope",
        "0.3",
        "--tails",
        "0.04x0.5",
        "--strides",
        "1",
        "--beam",
        "4",
        "--fan",
        "16",
        "--step",
        "0.05",
        "--stop",
        "0.35",
        "--steps",
        "60",
        "--knots",
        "8",
        "--segments",
        "2",
        "--refine",
        "2",
        "--samples",
        "31",
        "--out",
        out,
        "--json",
        "--quiet",
    ]
    assert tuning_main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["climb"]["success"] and report["climb"]["strides"] == 1
    assert report["bound"]["steepest"] >= 0.3
    robots = {t["robot"]: t for t in report["tracked"]}
    assert set(robots) == {"two-link", "tail-0.04x0.5"}
    assert robots["two-link"]["confirmed"]
    for t in robots.values():
        if not t["confirmed"]:  # a tail not carried to its mass, or not confirmed at the finer step: not tracked
            assert "replays" not in t
            continue
        sc = jb.load_params(t["params_file"])
        assert jb.controller_kind(sc.controller) == "plan"
        tracked = [row for row in t["replays"] if row["law"] == "plan-tracking"]
        assert [row["dt"] for row in tracked] == [5e-4, 1e-3, 2e-3]
        assert all(row["success"] and row["strides"] == 1 and row["failure"] == "none" for row in tracked)
    rows = steep_table(report).splitlines()
    for label, t in robots.items():  # each robot's row: its walk's slopes and, where tracked, its replays
        (row,) = [r for r in rows if r.startswith(f"| {label} |")]
        assert f"| {report['bound']['steepest']:g} |" in row or label != "two-link"
        assert row.endswith("| 1, 1, 1 |") == t["confirmed"]
    with open(os.path.join(out, "steep.json")) as fh:
        assert json.load(fh) == report
    assert tuning_main(argv) == 0  # resumed: every stage from its checkpoint
    assert json.loads(capsys.readouterr().out) == report


def test_ship_makes_a_named_scenario_with_its_provenance(tmp_path):
    """A parameter file shipped into a folder loads under its new name, with the summary, the
    result and the provenance (command, commit) it was shipped with; bad names are refused."""
    src = str(tmp_path / "climb.json")
    jb.save_params(src, jb.scenario("climb-fl"), provenance=jb.provenance_now("jaxbrach run climb-fl --save-params"))
    folder = tmp_path / "shipped"
    assert (
        tuning_main(
            [
                "ship",
                src,
                "--name",
                "climb-test-0.1",
                "--summary",
                "a test climb",
                "--result",
                "6 strides",
                "--commit",
                "abc123",
                "--into",
                str(folder),
            ]
        )
        == 0
    )
    sc = jb.load_params(folder / "climb-test-0.1.json")
    assert (sc.name, sc.summary, sc.seed_result) == ("climb-test-0.1", "a test climb", "6 strides")
    assert sc.provenance["command"] == "jaxbrach run climb-fl --save-params" and sc.provenance["commit"] == "abc123"
    chain = ["--command", "python -m tuning steep --tails none", "--into", str(folder)]
    assert tuning_main(["ship", src, "--name", "climb-test-chain", "--summary", "x", "--result", "y", *chain]) == 0
    prov = jb.load_params(folder / "climb-test-chain.json").provenance
    assert prov["command"] == "python -m tuning steep --tails none"
    assert prov["step"] == "jaxbrach run climb-fl --save-params"  # the file's own command, one step of the chain
    assert (
        tuning_main(["ship", src, "--name", "Bad Name", "--summary", "x", "--result", "y", "--into", str(folder)]) == 2
    )
    assert (
        tuning_main(["ship", src, "--name", "climb-fl", "--summary", "x", "--result", "y", "--into", str(folder)]) == 2
    )
