"""What both command lines refuse, and how: one line ``PROG: error: ...`` naming the option (or
the file and its field), exit status 2, no traceback, nothing written, before anything compiles.

One row per class of failure: sizes that overflow a rollout or memory, output paths under a file
or in a folder that cannot be written, NaN in a parameter file, plan files that are missing,
junk, truncated or pickled, and bad values argparse itself refuses. Then: a final write that
fails saves the result to a fallback it names (or says the checkpoints keep it), the text report
has no empty seed line, and every subcommand's help guides (a description, examples, a default
or "required" for each option, no RST markup). In-process calls; nothing here simulates.
"""

import argparse
import contextlib
import errno
import io
import json
import os
import pickle
import re

import numpy as np
import pytest

import jaxbrach as jb
from jaxbrach import cli
from jaxbrach.cli import montecarlo as montecarlo_cli
from jaxbrach.cli import robustness as robustness_cli
from jaxbrach.cli.run import _report
from tuning import __main__ as tuning_cli
from tuning import plan as tuning_plan

MAINS = {"jaxbrach": cli.main, "tuning": tuning_cli.main}


def call(prog: str, argv):
    """Run ``prog`` (``jaxbrach`` or ``tuning``) in-process: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = MAINS[prog](list(argv))
        except SystemExit as exc:  # argparse's own errors
            code = exc.code
    return code, out.getvalue(), err.getvalue()


def _can_write(folder) -> bool:
    try:
        with open(os.path.join(folder, ".probe"), "w"):
            pass
    except OSError:
        return False
    os.remove(os.path.join(folder, ".probe"))
    return True


@pytest.fixture
def unwritable(tmp_path):
    """A folder that exists but cannot be written: a read-only folder, or where the tests run as
    root (who writes there anyway) /proc/self, which no one can write into."""
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        if not _can_write(locked):
            yield str(locked)
        elif os.path.isdir("/proc/self") and not _can_write("/proc/self"):
            yield "/proc/self"
        else:
            pytest.skip("no folder here refuses writes")
    finally:
        locked.chmod(0o755)


def _with_nan(text: str, section: str, field: str, value: str = "NaN") -> str:
    doc = json.loads(text)
    doc[section][field] = "@@"
    return json.dumps(doc, indent=1).replace('"@@"', value)


@pytest.fixture
def files(tmp_path, unwritable, monkeypatch):
    """The paths a row names, made in ``tmp_path``; the current folder is an empty ``cwd``."""
    params = tmp_path / "climb.json"
    jb.save_params(str(params), jb.scenario("climb-fl"))
    text = params.read_text()
    (tmp_path / "nan-lam1.json").write_text(_with_nan(text, "controller", "lam1"))
    (tmp_path / "nan-slope.json").write_text(_with_nan(text, "world", "slope"))
    (tmp_path / "file.txt").write_text("a regular file\n")
    (tmp_path / "junk.npz").write_text("not an archive\n")
    np.savez(tmp_path / "plan.npz", z=np.zeros(3))
    (tmp_path / "truncated.npz").write_bytes((tmp_path / "plan.npz").read_bytes()[:60])
    np.savez(tmp_path / "pickled.npz", fingerprint=np.array([{"a": 1}], dtype=object))
    (tmp_path / "raw.npz").write_bytes(pickle.dumps({"z": [0.0]}))
    (tmp_path / "cwd").mkdir()
    monkeypatch.chdir(tmp_path / "cwd")
    return {
        "tmp": str(tmp_path),
        "params": str(params),
        "file": str(tmp_path / "file.txt"),
        "locked": unwritable,
        "nan_lam1": str(tmp_path / "nan-lam1.json"),
        "nan_slope": str(tmp_path / "nan-slope.json"),
    }


HUGE = "1000000000"
REFUSALS = [
    # sizes that overflow a rollout's step count, int32 counts or memory
    ("jaxbrach", "run climb-fl --duration 1e9", ["--duration=1e+09", "at most 2,147,483,647 steps"]),
    ("jaxbrach", "run climb-fl --duration 1e6 --animate {tmp}/a.gif", ["--animate", "GiB of memory"]),
    ("jaxbrach", "grad climb-fl --wrt lam1 --duration 1e9", ["--duration=1e+09"]),
    ("jaxbrach", "montecarlo --n 3000000000", ["--n=3000000000", "rollouts per controller"]),
    ("jaxbrach", "robustness --repeats 1000000000000", ["--repeats=1000000000000", "rollouts per controller"]),
    ("tuning", "sweep --duration 1e9", ["--duration=1e+09", "steps of --dt"]),
    ("tuning", "sweep --slopes 0:1e9:1e-9", ["--slopes", "inside (-1.5, 1.5)"]),
    ("tuning", f"sweep --beam {HUGE}", ["--beam", "GiB of memory"]),
    ("tuning", f"sweep --samples {HUGE}", ["--samples", "GiB of memory"]),
    ("tuning", "sweep --holdout 1000000000000", ["--holdout=1000000000000"]),
    ("tuning", f"frontier --fan {HUGE}", ["--fan", "GiB of memory"]),
    ("tuning", f"stride --strides {HUGE}", ["--strides=1000000000", "at most 2,147,483,647 steps"]),
    ("tuning", f"bound {{params}} --knots {HUGE}", ["--knots", "GiB of memory"]),
    ("tuning", f"steep --steps {HUGE}", ["--steps x --refine"]),
    ("tuning", "steep --samples 8", ["--samples=8", "must divide"]),
    # an output path under a regular file
    ("jaxbrach", "run climb-fl --plot {file}/x.png", ["--plot=", "is a file, so nothing can be written under it"]),
    ("jaxbrach", "montecarlo --json {file}/x.json", ["--json=", "is a file"]),
    ("jaxbrach", "robustness --plot {file}", ["--plot=", "is a file, not a folder"]),
    ("jaxbrach", "demo --out {file}/figures", ["--out=", "is a file"]),
    ("jaxbrach", "bench --plot {file}/x.png", ["--plot=", "is a file"]),
    ("tuning", "sweep --out {file}", ["--out=", "is a file, not a folder"]),
    ("tuning", "stride --out {file}/stride", ["--out=", "is a file"]),
    ("tuning", "track {params} {tmp}/plan.npz --out {file}", ["--out=", "is a file"]),
    ("tuning", "ship {params} --name climb-x --summary s --result r --into {file}", ["--into=", "is a file"]),
    # an output folder that cannot be written
    ("jaxbrach", "run climb-fl --save-params {locked}/x.json", ["--save-params=", "not writable"]),
    ("jaxbrach", "montecarlo --json {locked}/x.json", ["--json=", "not writable"]),
    ("tuning", "frontier --out {locked}/frontier", ["--out=", "not writable"]),
    ("tuning", "bound {params} --out {locked}/bound", ["--out=", "not writable"]),
    # NaN in a parameter file: the file and the field
    ("jaxbrach", "run --params {nan_lam1}", ["nan-lam1.json", "controller.lam1", "NaN"]),
    ("jaxbrach", "montecarlo --params {nan_slope}", ["nan-slope.json", "world.slope", "NaN"]),
    ("tuning", "bound {nan_slope}", ["nan-slope.json", "world.slope", "NaN"]),
    # plan files: missing, junk, truncated, pickled
    ("tuning", "track {params} {tmp}/missing.npz", ["missing.npz", "no such file"]),
    ("tuning", "track {params} {tmp}/junk.npz", ["junk.npz", "not an .npz archive"]),
    ("tuning", "track {params} {tmp}/truncated.npz", ["truncated.npz", "truncated or damaged"]),
    ("tuning", "track {params} {tmp}/pickled.npz", ["pickled.npz", "fingerprint", "pickled"]),
    ("tuning", "track {params} {tmp}/raw.npz", ["raw.npz", "a pickle, which is never loaded"]),
    ("tuning", "track {tmp}/missing.json {tmp}/plan.npz", ["missing.json", "No such file"]),
    ("tuning", "track {params} {tmp}/plan.npz --retime 1.5", ["--retime=1.5", "a finite number in [0, 1]"]),
    # values argparse refuses: one line too
    ("jaxbrach", "montecarlo --n 1e9", ["argument --n: invalid int value: '1e9'"]),
    ("tuning", "sweep --controller pid", ["argument --controller: invalid choice: 'pid'"]),
]


def _tree(top: str) -> list[str]:
    return sorted(os.path.join(root, name) for root, dirs, names in os.walk(top) for name in dirs + names)


@pytest.mark.parametrize("prog, argv, needles", REFUSALS, ids=[f"{p} {a}" for p, a, _ in REFUSALS])
def test_refusal_is_one_line_exit_2_and_writes_nothing(files, prog, argv, needles):
    before = _tree(files["tmp"])
    code, out, err = call(prog, argv.format(**files).split())
    assert code == 2, err
    assert out == ""
    assert err.startswith(f"{prog}: error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, err
    assert _tree(files["tmp"]) == before  # nothing written, not even a folder


def _fails_to_write(path=None):
    """A stand-in for a writer (or a command's whole work) whose write fails: the disk is full."""

    def write(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", path)

    return write


class _Study:
    total, controllers = 1, ("fl",)


class _Result:
    study = _Study()

    def to_json(self):
        return {"study": {"controllers": ["fl"]}, "run": {"wall_s": 1.0, "devices": 1, "platform": "cpu", "chunk": 1}}


@pytest.mark.parametrize("command", ["montecarlo", "robustness"])
def test_failed_final_write_saves_the_result_to_a_fallback_it_names(tmp_path, monkeypatch, command):
    """The study (stubbed: nothing simulates) is done when its --json write fails: the result goes
    to a fallback file in the current folder, named in one line, and the exit status is 1."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(montecarlo_cli, "write_json", _fails_to_write())
    if command == "montecarlo":
        monkeypatch.setattr(montecarlo_cli, "run_study", lambda *args, **kwargs: _Result())
        monkeypatch.setattr(montecarlo_cli, "table", lambda doc: "the table")
    else:
        doc = {"scores": {"fl": 0.5}, "run": {"rollouts": 1, "wall_s": 1.0, "devices": 1, "platform": "cpu"}}
        monkeypatch.setattr(robustness_cli, "robustness", lambda *args, **kwargs: doc)
        monkeypatch.setattr(robustness_cli, "leaderboard", lambda doc: "the leaderboard")
    study = ["--random", "mass=0.05", "--n", "2"] if command == "montecarlo" else []
    code, out, err = call("jaxbrach", [command, *study, "--devices", "1", "--quiet", "--json", "study.json"])
    assert code == 1
    (fallback,) = [name for name in os.listdir(tmp_path) if name.startswith("study-unsaved-")]
    assert err == (
        f"jaxbrach: cannot write study.json (No space left on device); the result is saved in {tmp_path / fallback}\n"
    )
    assert "run" in json.loads((tmp_path / fallback).read_text())
    assert not (tmp_path / "study.json").exists()


LONG_WORK = [("sweep", tuning_cli, "sweep"), ("frontier", tuning_cli, "frontier"), ("bound", tuning_plan, "bound")]


@pytest.mark.parametrize("command, module, work", LONG_WORK, ids=[c for c, _, _ in LONG_WORK])
def test_failed_write_of_a_long_tuning_command_says_the_checkpoints_keep_it(files, monkeypatch, command, module, work):
    """The work (stubbed) fails to write its report: one line, exit 1, and how to resume."""
    out = os.path.join(files["tmp"], "out")
    report = os.path.join(out, f"{command}.json")
    monkeypatch.setattr(module, work, _fails_to_write(report))
    code, _, err = call("tuning", [command, "--out", out] + ([files["params"]] if command == "bound" else []))
    assert code == 1
    assert err == (
        f"tuning: error: {report}: No space left on device; the work so far is kept: rerun the same command "
        "to resume from the checkpoints in --out\n"
    )


def test_report_without_a_seed_result_has_no_seed_line():
    sc = jb.scenario("climb-fl").replace(seed_result="")
    rec = {"success": False, "failure": "timeout", "end_time": 1.0, "strides": 0, "max_abs_torque": 1.0, "climb": 0.0}
    text = _report(sc, rec)
    assert "seed reports" not in text and "\n\n" not in text
    assert "seed reports: six strides" in _report(jb.scenario("climb-fl"), rec)


def _subcommands(parser) -> dict:
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return action.choices


RST = re.compile(r"``|:(func|class|mod|data|meth|attr):")
PARSERS = {"jaxbrach": cli.build_parser, "tuning": tuning_cli.build_parser}


@pytest.mark.parametrize("prog", PARSERS)
def test_every_subcommand_has_a_description_examples_and_option_defaults(prog):
    parser = PARSERS[prog]()
    assert not RST.search(parser.format_help())
    for name, sub in _subcommands(parser).items():
        text = sub.format_help()
        assert sub.description and "examples:" in sub.epilog, name
        assert not RST.search(text), (name, RST.search(text))
        for action in sub._actions:
            if isinstance(action, argparse._HelpAction) or action.help == argparse.SUPPRESS:
                continue
            assert "default" in action.help or "required" in action.help, (name, action.dest, action.help)
