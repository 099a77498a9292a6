"""``jaxbrach frontier``: its refusals, the limit shares, and the figure and table from a saved JSON
(no rollouts in the fast tier; the measured run is in docs/frontier.md)."""

import json

import pytest

from jaxbrach.cli import main
from jaxbrach.studies import frontier as fr


def _study(successes, failures, torque=0.5, n=100):
    return {
        "n": n,
        "successes": successes,
        "rate": successes / n,
        "ci_low": max(0.0, successes / n - 0.1),
        "ci_high": min(1.0, successes / n + 0.1),
        "failures": failures,
        "limits": fr.limit_shares(failures, n),
        "torque_limit_share": torque,
        "wall_s": 1.0,
    }


DOC = {
    "settings": {"protocol": fr.PROTOCOL, "slope_error": 0.02, "n": 100, "seed": 9, "failures": []},
    "provenance": {"command": "jaxbrach frontier (hand-written)", "created": "2026-12-20", "commit": "abc"},
    "rows": [
        {
            "scenario": "climb-robust-0.1",
            "robot": "two links",
            "law": "robust oscillator law",
            "slope": 0.1,
            "protocol": _study(99, {"timeout": 1}),
            "plus_slope": _study(90, {"gripper_strike": 4, "timeout": 6}),
        },
        {
            "scenario": "climb-plan-0.85625",
            "robot": "two links",
            "law": "tracked plan (TVLQR)",
            "slope": 0.85625,
            "protocol": _study(50, {"gripper_strike": 30, "timeout": 15, "multi_swing": 5}, torque=1.0),
            "plus_slope": _study(40, {"gripper_strike": 45, "elbow_strike": 5, "timeout": 10}, torque=1.0),
        },
    ],
}


def test_limit_shares_group_the_failure_reasons():
    shares = fr.limit_shares({"gripper_strike": 30, "tail_strike": 2, "timeout": 10, "multi_swing": 5}, 100)
    assert shares == pytest.approx({"clearance": 0.32, "timing": 0.15, "non_finite": 0.0})
    assert fr.binding_limit(DOC["rows"][0]["plus_slope"]) == "timing"
    assert fr.binding_limit(DOC["rows"][1]["plus_slope"]) == "clearance"
    assert fr.binding_limit(_study(100, {})) == "none"


def test_figure_and_table_from_a_saved_json(tmp_path, capsys):
    saved = tmp_path / "frontier.json"
    saved.write_text(json.dumps(DOC))
    png = tmp_path / "figs" / "frontier.png"
    assert main(["frontier", "--from", str(saved), "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert png.stat().st_size > 10_000
    rows = [line for line in out.splitlines() if line.startswith("| `climb")]
    assert len(rows) == 2
    assert "| 50.0 % [40.0, 60.0] | 40.0 % [30.0, 50.0] |" in rows[1] and "| clearance | 100 % |" in rows[1]
    assert "gripper_strike 45, timeout 10, elbow_strike 5" in rows[1]


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--scenarios", "climb-fl"], ["--scenarios=climb-fl", "climb-robust-0.1"]),
        (["--n", "0"], ["n=0"]),
        (["--slope-error", "-0.02"], ["slope_error=-0.02", "> 0"]),
        (["--plot", "out.gif"], ["--plot"]),
        (["--from", "/nonexistent/frontier.json"], ["--from=/nonexistent/frontier.json"]),
    ],
)
def test_bad_input_is_one_line_before_anything_runs(argv, words, capsys):
    assert main(["frontier", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and all(w in err for w in words), err
