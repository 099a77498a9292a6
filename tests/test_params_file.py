"""Parameter files: round trips, refusals naming the field, the CLI's --params / --save-params,
Monte-Carlo studies of a file, and the tuner's draw_batch / apply_draw / parse_axes.

Rollouts are short (2 s, one stride) and share compiles: the built-in round trip runs one batched
rollout per controller type; the Monte-Carlo study of a file is compared with the same study by
name and with a plain batched rollout of ``draw_batch`` + ``apply_draw``.
"""

import copy
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import cli_call as call

import jaxbrach as jb
from jaxbrach.studies import montecarlo as mc  # the study's draw stream and runner cache, tested stage by stage

NAME = "swing-up-fl-fast"  # grasps at about 1.5 s: a 2 s horizon makes a stride
SHORT = ("--duration", "2")
AXES = "mass=0.05,inertia=0.05,com=0.05,q0=0.016"


def run_json(*argv):
    code, out, err = call("run", *argv, "--json")
    assert code == 0, err
    return json.loads(out)


def same(a, b) -> bool:
    """Equal pytrees: same structure, every leaf bitwise equal (nan == nan)."""
    if jax.tree.structure(a) != jax.tree.structure(b):
        return False
    return all(
        np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b))
    )


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """``{name: path}``: every built-in scenario saved as a parameter file."""
    folder = tmp_path_factory.mktemp("params")
    paths = {}
    for name in jb.SCENARIOS:
        paths[name] = folder / f"{name}.json"
        jb.save_params(paths[name], jb.scenario(name))
    return paths


# ----------------------------------------------------------------------------- round trips


@pytest.mark.slow
def test_every_builtin_round_trips_to_the_same_rollout(saved):
    loaded = {name: jb.load_params(path) for name, path in saved.items()}
    for name, sc in loaded.items():
        orig = jb.scenario(name)
        assert (sc.name, sc.summary, sc.seed_result, sc.notes) == (
            orig.name,
            orig.summary,
            orig.seed_result,
            orig.notes,
        )
        assert sc.config == orig.config and sc.q0 == orig.q0 and sc.u_max == orig.u_max
        assert sc.world == orig.world and sc.provenance is None
    config = jb.SimConfig(duration=2.0)  # one compile per controller type, body and schedule length
    groups: dict = {}
    for n, sc in loaded.items():
        key = (jb.controller_kind(sc.controller), sc.robot.tail is not None, np.shape(sc.oscillator.omega))
        groups.setdefault(key, []).append(n)
    grasps = 0
    for names in groups.values():
        members = [jb.scenario(n) for n in names] + [loaded[n] for n in names]
        params = jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *[m.params() for m in members])
        q0 = np.array([m.q0 for m in members])
        s = jb.simulate(config, params, q0, params_batched=True)
        k = len(names)
        orig, back = (jax.tree.map(lambda x, sl=sl: np.asarray(x)[sl], s) for sl in (slice(0, k), slice(k, 2 * k)))
        assert same(orig, back), names
        grasps += int(orig.strides.sum())
    assert grasps > 0  # the compared rollouts get somewhere


def test_ladder_feedback_robot_and_provenance_round_trip(tmp_path):
    base = jb.scenario("swing-up-smc")
    robot = dataclasses.replace(
        jb.paper_robot(), elbow_viscous=0.2, links=(jb.paper_robot().links[0], jb.Link(1.3, 0.035, 0.5, 0.17))
    )
    feedback = jb.StrideFeedback(gain=jnp.arange(24.0).reshape(2, 3, 4) / 100, reference=jnp.ones((2, 4)))
    sc = base.replace(
        oscillator=jb.oscillator([0.0, 0.1], [-4.7, -4.2], [3.0, 3.1]),
        feedback=feedback,
        world=jb.ladder(0.6, 0.05, rungs=4),
        robot=robot,
        config=dataclasses.replace(base.config, max_swings=2, smooth_limit=True),
    )
    path = tmp_path / "x.json"
    jb.save_params(path, sc, provenance={"command": "test", "objective": 0.25, "seed": 3})
    doc = json.loads(path.read_text())
    assert doc["world"]["kind"] == "ladder" and doc["robot"]["links"][1]["mass"] == 1.3
    assert doc["sim"]["max_swings"] == 2 and doc["u_max"] == 4.0
    back = jb.load_params(path)
    assert back.provenance == {"command": "test", "objective": 0.25, "seed": 3}
    assert same(back.params(), sc.params()) and back.config == sc.config
    jb.save_params(tmp_path / "y.json", back)  # the provenance is written back
    assert json.loads((tmp_path / "y.json").read_text()) == doc
    jb.save_params(tmp_path / "z.json", base)
    assert "robot" not in json.loads((tmp_path / "z.json").read_text())  # absent: the paper's robot


def test_tail_round_trips_as_version_2_and_two_link_files_stay_version_1(tmp_path):
    base = jb.scenario("climb-fl")
    tail = jb.Link(mass=0.6, inertia=0.0015, length=0.5, com=0.5)
    law = jb.tail_law([0.4, 0.7], [0.1, -0.3], [0.0, 0.25], kp=18.0, kd=1.5)
    robot = dataclasses.replace(jb.paper_robot(tail=tail), tail_viscous=0.1)
    sc = base.replace(robot=robot, tail_controller=law, tail_u_max=4.5, q0=(0.0, 0.0, 0.2))
    jb.save_params(tmp_path / "tail.json", sc)
    doc = json.loads((tmp_path / "tail.json").read_text())
    assert doc["version"] == 2 and doc["robot"]["tail"] == {"mass": 0.6, "inertia": 0.0015, "length": 0.5, "com": 0.5}
    assert (
        doc["tail_controller"]["kind"] == "phase-locked" and doc["tail_u_max"] == 4.5 and doc["q0"] == [0.0, 0.0, 0.2]
    )
    back = jb.load_params(tmp_path / "tail.json")
    assert same(back.params(), sc.params()) and back.q0 == sc.q0
    config = dataclasses.replace(base.config, duration=1.0)
    assert same(
        jb.simulate(config, back.params(), np.array(back.q0)), jb.simulate(config, sc.params(), np.array(sc.q0))
    )
    jb.save_params(tmp_path / "two.json", base)
    two = json.loads((tmp_path / "two.json").read_text())
    assert two["version"] == 1 and "tail_controller" not in two and "tail_u_max" not in two
    # a version-1 file with a tail field is refused, naming it
    for field, edit in (
        ("tail_u_max", lambda d: d.update(tail_u_max=5.0)),
        ("robot.tail", lambda d: d.update(robot=doc["robot"])),
    ):
        bad = copy.deepcopy(two)
        edit(bad)
        (tmp_path / "bad.json").write_text(json.dumps(bad))
        with pytest.raises(jb.InputError, match=rf"bad.json: {field}: a field of version 2 in a version-1 file"):
            jb.load_params(tmp_path / "bad.json")
    bad = copy.deepcopy(doc)
    bad["tail_controller"]["kind"] = "energy"
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(jb.InputError, match=r'tail_controller.kind: expected one of "phase-locked"'):
        jb.load_params(tmp_path / "bad.json")
    bad = copy.deepcopy(doc)
    bad["q0"] = [0.0, 0.0]
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(jb.InputError, match=r"q0 has shape \(2,\); it must end in 3"):
        jb.load_params(tmp_path / "bad.json")


def test_energy_pumping_tail_law_round_trips_and_names_a_missing_field(tmp_path):
    tail = jb.Link(mass=0.3, inertia=0.00075, length=0.5, com=0.5)
    law = jb.energy_tail_law([1.5, -0.5], [-20.0, -15.5], [0.1, 0.0], band=0.7, kp=15.0, kd=1.2)
    sc = jb.scenario("climb-fl").replace(
        robot=jb.paper_robot(tail=tail), tail_controller=law, tail_u_max=5.0, q0=(0.0, 0.0, 0.0)
    )
    jb.save_params(tmp_path / "energy.json", sc)
    doc = json.loads((tmp_path / "energy.json").read_text())
    assert doc["tail_controller"] == {
        "kind": "energy-pumping",
        "pump": [1.5, -0.5],
        "target": [-20.0, -15.5],
        "offset": [0.1, 0.0],
        "band": 0.7,
        "kp": 15.0,
        "kd": 1.2,
    }
    back = jb.load_params(tmp_path / "energy.json")
    assert type(back.tail_controller) is jb.EnergyPumpingTail and same(back.params(), sc.params())
    del doc["tail_controller"]["target"]
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(jb.InputError, match="tail_controller.target"):
        jb.load_params(tmp_path / "bad.json")


def test_save_refuses_what_a_file_cannot_hold(tmp_path):
    sc = jb.scenario("climb-fl")
    cases = [
        (sc.replace(config=dataclasses.replace(sc.config, output="trace")), "config.output='trace'"),
        (sc.replace(u_max=-1.0), "u_max=-1"),
        (sc.replace(robot=jax.tree.map(lambda x: np.full(3, x), sc.robot)), "robot.links[0].mass has shape (3,)"),
    ]
    for bad, needle in cases:
        with pytest.raises(jb.InputError) as err:
            jb.save_params(tmp_path / "bad.json", bad)
        assert needle in str(err.value)
    with pytest.raises(jb.InputError, match="provenance"):
        jb.save_params(tmp_path / "bad.json", sc, provenance={"objective": float("nan")})
    assert not (tmp_path / "bad.json").exists()


# ----------------------------------------------------------------------------- refusals


def _edit(doc, path, value):
    """``doc`` with the field at dotted ``path`` set to ``value`` (``DELETE``: removed)."""
    doc = copy.deepcopy(doc)
    *parents, last = path.split(".")
    node = doc
    for key in parents:
        node = node[int(key)] if isinstance(node, list) else node[key]
    if value is DELETE:
        del node[last]
    else:
        node[last] = value
    return doc


DELETE = object()
REFUSED = [
    ("colour", "red", "colour: unknown field"),
    ("oscillator.nu1", [1.0], "oscillator.nu1: unknown field (allowed: alpha0, nu0, omega)"),
    ("oscillator.nu0", "x", 'oscillator.nu0: expected a list of numbers, got "x"'),
    ("oscillator.omega", [3.5, "fast"], 'oscillator.omega[1]: expected a number, got "fast"'),
    ("u_max", True, "u_max: expected a number, got true"),
    ("sim.target_strides", 1.5, "sim.target_strides: expected an integer, got 1.5"),
    ("controller.k0", DELETE, "controller.k0: missing (required)"),
    (
        "controller.kind",
        "pid",
        'controller.kind: expected one of "fl", "smc", "td", "plan", "replay", "switched-tracking"; got "pid"',
    ),
    ("sim", DELETE, "sim: missing (required)"),
    ("version", 6, "version: 6 is newer than this jaxbrach reads (5)"),
    ("schema", "other", 'schema: expected "jaxbrach.params"'),
    ("world.slope", 1.6, "world.slope=1.6 must be inside (-pi/2, pi/2)"),
    ("controller.eps", -0.1, "controller.eps=-0.1"),
    ("oscillator.omega", [0.0], "oscillator.omega=0"),
    ("sim.dt", 0.1, "sim: dt=0.1 s is too coarse"),
    ("sim.impact", "bounce", "sim: impact='bounce' is not one of: plastic, arrest"),
    ("q0", [0.1, 0.2, 0.3], "q0 has shape (3,); it must end in 2 (theta1, theta2)"),
    ("q0", [0.1, 0.2, 0.3, 0.4], "q0: expected two numbers (theta1, theta2), or three with a tail (theta3), got 4"),
    ("feedback", {"gain": [[[0.0] * 4] * 3], "reference": [[0.0] * 3]}, "feedback.reference has shape (1, 3)"),
    (
        "robot",
        {
            "links": [
                {"mass": 3.5, "inertia": 0.09, "length": 0.5, "com": 0.4},
                {"mass": 1.2, "inertia": 0.03, "length": 0.5, "com": 0.6},
            ]
        },
        "robot.links[1].com=0.6",
    ),
]


@pytest.mark.parametrize("field, value, needle", REFUSED, ids=[r[0] + "-" + r[2][:12] for r in REFUSED])
def test_bad_files_are_refused_naming_the_field(saved, tmp_path, field, value, needle):
    doc = json.loads(saved["climb-smc"].read_text())
    path = tmp_path / "params.json"
    path.write_text(json.dumps(_edit(doc, field, value)))
    with pytest.raises(jb.InputError) as err:
        jb.load_params(path)
    message = str(err.value)
    assert message.startswith(f"{path}: ") and needle in message, message
    assert "\n" not in message


def test_unreadable_files_are_refused(tmp_path):
    path = tmp_path / "params.json"
    for text, needle in (
        ('{"u_max": Infinity}', "Infinity is not JSON"),
        ("{", "not valid JSON"),
        ("[1]", "expected an object"),
    ):
        path.write_text(text)
        with pytest.raises(jb.InputError, match=needle):
            jb.load_params(path)
    with pytest.raises(jb.InputError, match="cannot read"):
        jb.load_params(tmp_path / "missing.json")


# ----------------------------------------------------------------------------- run / grad


def test_run_params_equals_run_name_and_overrides_win(saved, tmp_path):
    by_name = run_json(NAME, *SHORT)
    assert by_name["strides"] == 1
    assert run_json("--params", str(saved[NAME]), *SHORT) == by_name
    limited = run_json(NAME, *SHORT, "--umax", "3", "--omega", "3,3.2")
    from_file = run_json("--params", str(saved[NAME]), *SHORT, "--umax", "3", "--omega", "3,3.2")
    assert from_file == limited != by_name
    assert limited["max_abs_torque"] <= 3.0 + 1e-5 < by_name["max_abs_torque"]
    # --save-params writes the scenario that ran, overrides included
    start = tmp_path / "start.json"
    assert run_json(NAME, *SHORT, "--umax", "3", "--omega", "3,3.2", "--save-params", str(start)) == limited
    doc = json.loads(start.read_text())
    assert doc["u_max"] == 3.0 and doc["oscillator"]["omega"] == [3.0, 3.2] and doc["sim"]["duration"] == 2.0
    assert doc["provenance"]["command"].startswith(f"jaxbrach run {NAME} --duration 2")
    assert run_json("--params", str(start)) == limited


@pytest.mark.parametrize(
    "argv, needle",
    [
        (("run", NAME, "--params", "x.json"), "not both"),
        (("run",), "give a scenario NAME or --params"),
        (("grad", "--wrt", "lam1"), "give a scenario NAME or --params"),
        (("run", "--params", "missing.json"), "missing.json: cannot read"),
        (("run", NAME, "--save-params", "out.txt"), "--save-params='out.txt' must end in .json"),
    ],
)
def test_cli_source_errors_are_one_line_exit_2(argv, needle):
    code, out, err = call(*argv)
    assert code == 2 and needle in err and err.count("\n") == 1, err


# ----------------------------------------------------------------------------- Monte-Carlo, tuner API


@pytest.fixture(scope="module")
def studies(saved, tmp_path_factory):
    """The same 8-rollout study run from the file and by name (JSON documents)."""
    folder = tmp_path_factory.mktemp("mc")
    common = ["--n", "8", "--seed", "3", "--random", AXES, *SHORT, "--devices", "1", "--quiet"]
    docs = {}
    for label, source in (
        ("file", ["--params", str(saved[NAME])]),
        ("name", ["--scenario", NAME, "--controllers", "fl"]),
    ):
        path = folder / f"{label}.json"
        code, _, err = call("montecarlo", *source, *common, "--json", str(path))
        assert code == 0, err
        docs[label] = json.loads(path.read_text())
    return docs


def test_montecarlo_of_a_file_counts_as_by_name(studies, saved):
    by_file, by_name = studies["file"], studies["name"]
    assert by_file["study"]["controllers"] == ["fl"]  # the file's controller
    assert by_file["study"]["params_file"] == str(saved[NAME].resolve())
    assert by_file["study"]["params"] == json.loads(saved[NAME].read_text())
    assert by_file["results"] == by_name["results"]
    assert 0 < by_file["results"]["fl"]["random"]["successes"] <= 8


def test_montecarlo_params_conflicts_are_refused(saved):
    code, _, err = call("montecarlo", "--params", str(saved[NAME]), "--controllers", "smc", "--n", "8")
    assert code == 2 and "controllers=smc" in err and "FeedbackLinearization" in err, err
    code, _, err = call("montecarlo", "--params", str(saved[NAME]), "--scenario", NAME)
    assert code == 2 and "not both" in err


def test_draw_batch_and_apply_draw_are_the_studys_protocol(saved):
    sc = jb.load_params(saved[NAME])
    axes = jb.parse_axes(AXES)
    d = jb.draw_batch(sc, axes, 8, 3)
    study = jb.Study(scenario=NAME, design="random", axes=axes, n=8, seed=3, controllers=("fl",))
    assert same(d, mc.draws(study, np.arange(8)))
    assert same(d, jb.draw_batch(NAME, axes, 8, 3))
    assert np.asarray(d.q0).shape == (8, 2) and d.model_error
    params = jax.vmap(lambda dd: jb.apply_draw(sc.params(), dd))(d)
    assert same(params, jax.vmap(lambda dd: mc.sim_params(study, "fl", dd))(d))
    assert params.model is not None  # FL keeps the nominal model under model error
    smc = jb.scenario("swing-up-smc")
    assert jb.apply_draw(smc.params(), jax.tree.map(lambda x: x[0], d)).model is None  # model-free
    q0_only = jb.draw_batch(sc, jb.parse_axes("q0=0.016"), 2, 3)
    assert not q0_only.model_error and jb.apply_draw(sc.params(), q0_only).model is None


@pytest.mark.slow
def test_a_plain_batched_rollout_of_the_draws_counts_as_the_study(studies, saved):
    """The study's rollouts: ``rollout`` of ``apply_draw`` over the same draws counts the same successes."""
    sc = jb.load_params(saved[NAME])
    d = jb.draw_batch(sc, jb.parse_axes(AXES), 8, 3)
    config = dataclasses.replace(sc.config, duration=2.0)
    s = jax.jit(jax.vmap(lambda dd: jb.rollout(config, jb.apply_draw(sc.params(), dd), dd.q0)))(d)
    assert int(np.sum(s.success)) == studies["file"]["results"]["fl"]["random"]["successes"]


def test_parse_axes():
    assert jb.parse_axes(AXES) == (("mass", (0.05,)), ("inertia", (0.05,)), ("com", (0.05,)), ("q0", (0.016,)))
    assert jb.parse_axes("mass=0.1/0.25", "grid") == (("mass", (0.1, 0.25)),)
    assert jb.parse_axes("none") == ()
    for spec, needle in (
        ("mass", "must look like axis=size"),
        ("gravity=0.1", "unknown axis 'gravity'"),
        ("mass=x", "mass='x': sizes must be numbers"),
        ("", "at least one axis=size"),
    ):
        with pytest.raises(jb.InputError, match=needle):
            jb.parse_axes(spec)
    with pytest.raises(jb.InputError, match="design='diag'"):
        jb.parse_axes("mass=0.1", "diag")
    with pytest.raises(jb.InputError, match="one size"):
        jb.draw_batch(NAME, jb.parse_axes("mass=0.1/0.2", "grid"), 4, 0)
