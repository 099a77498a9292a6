"""The law-free bound (tuning.plan): its rules read the member as the rollout's world does, the
single-swing residual, and a solve from the tailed climb's own trace that survives finer steps."""

import dataclasses
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxbrach as jb
from tuning.__main__ import main as tuning_main
from tuning.plan import bound, bound_table, tails, walk  # the walk's steps (tilt) and the hung tail, tested one by one
from tuning.plan import problem as pb  # the plan's residuals and their Jacobian, tested alone

SLOPE = 0.6


@pytest.fixture(scope="module")
def tail_climb():
    """climb-tail-fl at 1 ms, float64, traced every step, and its bound problem."""
    sc = jb.scenario("climb-tail-fl")
    params = jb.cast(sc.params(), jnp.float64)
    config = dataclasses.replace(sc.config, output="trace", decimate=1, dt=1e-3)
    summary, trace = jb.simulate(config, params, jnp.asarray(sc.q0, jnp.float64))
    assert int(summary.strides) == 5
    problem = pb.Problem(robot=params.robot, q0=jnp.asarray(sc.q0, jnp.float64), u_max=jnp.asarray([5.0, 5.0]))
    return params, trace, problem


@pytest.mark.slow
def test_rules_read_the_member_as_the_world_does(tail_climb):
    """Over every stride of the traced climb, the bound's handhold-relative guard and heights
    equal the rollout's Member world evaluated at the trace's global handhold."""
    params, trace, problem = tail_climb
    world = params.world
    body = jb.body_of(params.robot)
    for k in range(5):
        idx = np.flatnonzero(np.asarray(trace.stride) == k)
        c = body.chain(params.robot, int(np.asarray(trace.support)[idx[0]]))
        path = jnp.concatenate([trace.q[idx], trace.dq[idx]], axis=1)
        r = pb.rules(problem, body, c, path, world.slope, k)
        handhold = trace.handhold[idx[0]]
        p = jax.vmap(lambda q: body.points(c, q))(trace.q[idx])
        guard, _ = world.guard(handhold + p.gripper, handhold, k)
        np.testing.assert_allclose(r.guard, guard, atol=1e-12)
        np.testing.assert_allclose(r.striker_heights[0], world.height(handhold + p.elbow), atol=1e-12)
        np.testing.assert_allclose(r.striker_heights[1], world.height(handhold + p.tail_tip), atol=1e-12)
        # the trace's last sample of a stride is the step before the grasp: just below the guard
        assert -0.02 < float(r.guard[-1]) < 0.0


def test_single_swing_residual():
    """A second forward swing (rate up, down past -SWING_RATE, up) costs; one back-swing then one
    forward swing does not."""
    problem = pb.Problem(robot=jb.paper_robot(), q0=jnp.zeros(2), u_max=jnp.asarray([5.0]), steps=4)

    def second(rates):
        n = len(rates)
        r = pb.StrideRules(
            guard=jnp.full(n, -1.0).at[-1].set(0.0),
            guard_rate=jnp.ones(n),
            along=jnp.full(n, 0.5),
            gripper_height=jnp.full(n, -1.0),
            striker_heights=jnp.full((1, n), -1.0),
            theta_rate=jnp.asarray(rates),
        )
        return float(jnp.max(pb.stride_residuals(problem, r, 2.0)))

    assert second([-1.0, -0.5, 0.5, 1.0, 1.0]) == 0.0
    assert second([0.5, -0.5, 0.5, 1.0, 1.0]) == pytest.approx(0.5 - pb.SWING_RATE + pb.RATE_MARGIN)


def test_margins_are_what_a_plan_keeps_inside_the_rules():
    """Each margin moves its own rule by its own amount, metre for metre: the elbow's clearance,
    the grasp's reach beyond the least stride and its rate up through the member, and theta's rate
    inside the single-swing rule; the defaults cost nothing on a path that meets the rules."""
    n = 6
    r = pb.StrideRules(
        guard=jnp.full(n, -1.0).at[-1].set(0.0),
        guard_rate=jnp.full(n, 0.1),
        along=jnp.full(n, 0.13),
        gripper_height=jnp.full(n, -0.005),
        striker_heights=jnp.asarray([[-0.05, -0.021, -0.02, -0.019, -0.001, -0.001]]),
        theta_rate=jnp.asarray([1.0, 1.0, 0.1, 0.5, 0.3, 0.3]),
    )

    def residuals(margins):
        problem = pb.Problem(
            robot=jb.paper_robot(), q0=jnp.zeros(2), u_max=jnp.asarray([5.0]), steps=n - 1, margins=margins
        )
        return np.asarray(pb.stride_residuals(problem, r, 2.0))

    tight = residuals(pb.Margins())
    roomy = residuals(pb.Margins(clearance=0.02, along=0.05, rise=0.3, rate=0.2))
    assert pb.Margins().clearance == pb.MARGIN and np.all(tight == 0.0)
    # the grasp's four (guard, rise, reach, theta's rate), then per sample: early grasps, the gripper, strikers, swings
    grasp, early, ahead, struck, second = np.split(roomy, [4, 4 + n, 4 + 2 * n, 4 + 3 * n])
    np.testing.assert_allclose(grasp, [0.0, 0.3 - 0.1, 0.1 + 0.05 - 0.13, 0.0], atol=1e-12)
    np.testing.assert_allclose(struck, [0, 0.0, 0.0, 0.001, 0.019, 0.019], atol=1e-12)
    np.testing.assert_allclose(second, [0, 0, -pb.SWING_RATE + 0.2 - 0.1, 0, 0, 0], atol=1e-12)
    assert np.all(early == 0.0) and np.all(ahead == 0.0)  # the gripper's margin is not the strikers'
    with pytest.raises(jb.InputError, match=r"margins.rise=-0.1 m/s must be in \[0, 2\)"):
        pb.Margins(rise=-0.1).validate()


@pytest.fixture(scope="module")
def one_stride(tmp_path_factory):
    """``bound`` on the tailed climb's first stride: the file, the settings and the report."""
    tmp_path = tmp_path_factory.mktemp("one-stride")
    sc = jb.scenario("climb-tail-fl")
    path = str(tmp_path / "one-stride.json")
    jb.save_params(path, dataclasses.replace(sc, config=dataclasses.replace(sc.config, target_strides=1)))
    settings = dict(step=0.05, min_step=0.05, stop=0.65, refine=2, out=str(tmp_path / "bound"), progress=False)
    return path, settings, bound(path, **settings)


@pytest.mark.slow
def test_bound_solves_the_climb_survives_finer_steps_and_resumes(one_stride):
    """``bound`` on the tailed climb's first stride: the torque history fitted to the climb
    solves at the file's 0.6 rad (largest residual below FEASIBLE) within 5 N m, solves again at
    2x the steps with its torques nearly unchanged, and a rerun resumes from the checkpoint
    without solving again."""
    path, settings, report = one_stride
    out = settings["out"]
    assert report["start_slope"] == SLOPE and report["strides"] == 1 and report["robot"] == "tail"
    assert report["solves"][0]["largest_residual"] < pb.FEASIBLE
    assert len(report["solves"]) == 2 and report["steepest"] in (SLOPE, 0.65)
    refined = report["refined"]
    assert refined["residual_after"] < pb.FEASIBLE and refined["torque_change"] < 0.5
    assert all(max(row["peak_torque"]) <= 5.0 + 1e-6 for row in report["per_stride"])
    assert all(row["stride"] >= 0.1 and row["clearance"] >= pb.MARGIN - 1e-9 for row in report["per_stride"])
    saved = np.load(f"{out}/plan.npz", allow_pickle=False)
    assert saved["a:u"].shape == (1, 40, 2) and float(saved["a:slope"]) == report["steepest"]
    again = bound(path, **settings)
    assert again["solves"] == report["solves"] and again["steepest"] == report["steepest"]
    with open(f"{out}/bound.json") as fh:
        assert json.load(fh) == again
    text = bound_table(again)
    assert f"**{again['steepest']:g} rad**" in text and "at 2x the steps" in text and text.count("\n| 1 |") == 1


@pytest.mark.slow
def test_a_margin_confirms_the_plan_turned_down(one_stride, tmp_path):
    """``margin``: the walk resumes from its checkpoint (no new solve) and the steepest plan is
    confirmed that far below its slope, at the finer step, into ``refined.npz``."""
    path, settings, report = one_stride
    out = shutil.copytree(settings["out"], tmp_path / "bound")  # the fixture's refined plan stays for the others
    turned = bound(path, **{**settings, "out": str(out)}, margin=0.05)
    assert turned["solves"] == report["solves"] and turned["settings"]["margin"] == 0.05
    refined = turned["refined"]
    assert refined["slope"] == pytest.approx(report["steepest"] - 0.05) and refined["residual_after"] < pb.FEASIBLE
    saved = np.load(out / "refined.npz", allow_pickle=False)
    assert float(saved["a:slope"]) == refined["slope"] and int(saved["a:steps"]) == 2 * 300


@pytest.mark.slow
def test_a_plan_with_margins_keeps_them(tmp_path):
    """Solved with 0.5 N m of headroom and 2 cm of clearance, a two-link climb's first stride
    (climb-robust-0.3's) keeps both, at the walk's step and at the finer one (the report's peaks
    and clearances, read from the solved path), and the report records them."""
    sc = jb.scenario("climb-robust-0.3")
    path = str(tmp_path / "one-stride.json")
    jb.save_params(path, dataclasses.replace(sc, config=dataclasses.replace(sc.config, target_strides=1)))
    margins = pb.Margins(clearance=0.02, headroom=0.5)
    report = bound(path, step=0.05, stop=0.3, refine=2, out=str(tmp_path / "b"), progress=False, margins=margins)
    assert report["solves"][0]["largest_residual"] < pb.FEASIBLE and report["refined"]["residual_after"] < pb.FEASIBLE
    (row,) = report["per_stride"]
    assert 4.4 < max(row["peak_torque"]) <= 4.5 + 1e-6 and row["at_limit"] == [0.0]  # the headroom binds
    assert row["clearance"] >= 0.02 - 1e-6
    assert report["settings"]["margins"] == dataclasses.asdict(margins)
    saved = np.load(tmp_path / "b" / "refined.npz", allow_pickle=False)
    u = pb.unpack(dataclasses.replace(walk.problem_of(jb.load_params(path)), steps=600), saved["a:z"]).u
    assert float(np.max(np.abs(u))) <= 4.5 + 1e-6  # the confirmed plan too


def test_bound_refuses_what_it_cannot_read(tmp_path):
    """A ladder, unlimited motors and a bad step count are refused before anything compiles."""
    sc = jb.scenario("climb-tail-fl")
    ladder = str(tmp_path / "ladder.json")
    jb.save_params(ladder, dataclasses.replace(sc, world=jb.ladder(0.4)))
    with pytest.raises(jb.InputError, match="member"):
        bound(ladder, out=str(tmp_path / "a"), progress=False)
    free = str(tmp_path / "free.json")
    jb.save_params(free, dataclasses.replace(sc, tail_u_max=float("inf")))
    with pytest.raises(jb.InputError, match="finite motor limits"):
        bound(free, out=str(tmp_path / "b"), progress=False)
    good = str(tmp_path / "good.json")
    jb.save_params(good, sc)
    with pytest.raises(jb.InputError, match="multiple of"):
        bound(good, steps=301, out=str(tmp_path / "c"), progress=False)
    with pytest.raises(jb.InputError, match="give at least one tail"):
        bound(good, walk_two_link=False, out=str(tmp_path / "d"), progress=False)


@pytest.mark.slow
def test_block_jacobian_is_the_full_one():
    """The stride-by-stride Jacobian equals forward mode over every entry of the plan (tailed
    robot, three strides, so the first, a middle and the last stride's columns are all read)."""
    tail = jb.Link(mass=0.3, inertia=0.3 * 0.05**2, length=0.5, com=0.5)
    problem = pb.Problem(
        robot=jb.cast(jb.paper_robot(tail=tail), jnp.float64),
        q0=jnp.zeros(3),
        u_max=jnp.asarray([5.0, 5.0]),
        strides=3,
        knots=2,
        segments=2,
        steps=4,
    )
    size = 3 * 2 * 2 + 3 + (3 * 2 - 1) * 6
    z = jnp.asarray(np.random.default_rng(0).normal(size=size))
    r, j = pb.linearise(z, jnp.asarray(SLOPE), problem)
    np.testing.assert_array_equal(r, pb.residual(z, jnp.asarray(SLOPE), problem))
    np.testing.assert_allclose(j, jax.jacfwd(pb.residual)(z, jnp.asarray(SLOPE), problem), rtol=1e-12, atol=1e-12)
    # a tilt turns theta1 of every later stride's starts by the whole angle, the first stride's by its share
    x = pb.unpack(problem, jnp.asarray(walk.tilt(problem, z, 0.1))).x - pb.unpack(problem, z).x
    np.testing.assert_allclose(x[:, 0], [0.05, 0.1, 0.1, 0.1, 0.1], atol=1e-15)
    np.testing.assert_array_equal(x[:, 1:], 0.0)


def test_bound_command_reports_bad_input_in_one_line(tmp_path, capsys):
    """``python -m tuning bound`` on a missing file or a bad step: exit 2 and one line naming it."""
    from tuning.__main__ import main

    assert main(["bound", str(tmp_path / "missing.json"), "--out", str(tmp_path / "o")]) == 2
    assert "missing.json: cannot read" in capsys.readouterr().err
    good = str(tmp_path / "good.json")
    jb.save_params(good, jb.scenario("climb-tail-fl"))
    assert main(["bound", good, "--step", "0", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tuning: error: --step=0 must be a positive") and err.count("\n") == 1
    assert main(["bound", good, "--margin", "-0.01", "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err == "tuning: error: --margin=-0.01 rad must be in [0, 0.2)\n"
    assert main(["bound", good, "--rate-margin", "2", "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err == "tuning: error: --rate-margin=2.0 rad/s must be in [0, 2)\n"
    assert main(["bound", good, "--tails-only", "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err == (
        "tuning: error: --tails-only walks the tails alone: give them with --tails MASSxLENGTH\n"
    )


@pytest.mark.slow
def test_tails_hang_from_the_two_link_plan_grow_and_walk(tmp_path):
    """``bound(..., tails=...)`` on a two-link climb's stride: the tail hung from the two-link
    plan hangs straight down below the elbow at every segment start, is carried to its mass at
    the file's slope through solved plans, walks the slope, keeps its tip below the member, and
    a rerun resumes from the tail's checkpoint (the same report, no growth or walk again); the
    tail walked alone (the two-link robot not walked up) is the same tail."""
    sc = jb.scenario("climb-tail-fl")  # without its tail: one single-swing stride at 0.6 rad
    # Coulomb friction smoothed over 0.3 rad/s (not 0.01): a light tail's joint is stiff to RK4
    # (coulomb / (coulomb_scale * inertia), 1/s) at 300 steps per stride otherwise
    robot = dataclasses.replace(sc.robot, tail=None, coulomb_scale=0.3)
    path = str(tmp_path / "two-link.json")
    jb.save_params(
        path,
        dataclasses.replace(
            sc,
            robot=robot,
            tail_controller=None,
            q0=(0.0, 0.0),
            config=dataclasses.replace(sc.config, target_strides=1),
        ),
    )
    slope = SLOPE
    settings = dict(
        step=0.05,
        min_step=0.05,
        stop=slope + 0.05,
        refine=2,
        tails=[(0.04, 0.5)],
        out=str(tmp_path / "b"),
        progress=False,
    )
    report = bound(path, **settings)
    (tail,) = report["tails"]
    assert tail["tail"] == dict(mass=0.04, inertia=0.04 * 0.05**2, length=0.5, com=0.5)
    assert tail["mass_reached"] == 0.04 and tail["growth"][0]["mass"] == pytest.approx(0.04 * pb.HANG_SHARE)
    solved = [g for g in tail["growth"] if g["largest_residual"] < pb.FEASIBLE]
    assert [g["mass"] for g in solved][-1] == 0.04 and all(a["mass"] < b["mass"] for a, b in zip(solved, solved[1:]))
    assert tail["steepest"] in (slope, slope + 0.05) and tail["refined"]["residual_after"] < pb.FEASIBLE
    assert all(
        row["clearance"] >= pb.MARGIN - 1e-9 and max(row["peak_torque"]) <= 5.0 + 1e-6 for row in tail["per_stride"]
    )
    # the hung start: the tail vertical below the elbow wherever a segment starts
    two = walk.problem_of(jb.load_params(path))
    tailed = tails.with_tail(two, jb.Link(mass=0.01, inertia=1e-5, length=0.5, com=0.5), 5.0)
    saved = np.load(tmp_path / "b" / "plan.npz", allow_pickle=False)
    x = pb.unpack(tailed, jnp.asarray(tails.hang_tail(two, saved["a:z"], tailed))).x
    body = jb.body_of(tailed.robot)
    p = jax.vmap(lambda q: body.points(body.chain(tailed.robot, 0), q))(x[:, :3])  # one stride: link 0 holds
    np.testing.assert_allclose(p.tail_tip - p.elbow, np.broadcast_to([0.0, -0.5], p.elbow.shape), atol=1e-12)
    again = bound(path, **settings)
    assert again["tails"] == report["tails"]
    assert (tmp_path / "b" / "tails.png").stat().st_size > 0
    assert "| tail 0.04 kg x 0.5 m | 0.04 |" in bound_table(again)
    alone = bound(path, **{**settings, "out": str(tmp_path / "alone")}, walk_two_link=False)

    def untimed(entry):  # the solves' wall times differ from run to run
        if isinstance(entry, dict):
            return {k: untimed(v) for k, v in entry.items() if k != "seconds"}
        return [untimed(v) for v in entry] if isinstance(entry, list) else entry

    assert untimed(alone["tails"]) == untimed(report["tails"]) and alone["steepest"] is None
    assert not (tmp_path / "alone" / "plan.npz").exists() and not (tmp_path / "alone" / "refined.npz").exists()
    assert f"| two-link | - | not walked: solved at {slope:g} | - |" in bound_table(alone)


@pytest.mark.slow
def test_track_replays_the_refined_plan_from_its_parameter_file(one_stride, tmp_path, capsys):
    """``python -m tuning track`` on the bound's re-solved plan: the parameter file it writes
    climbs the planned stride through ``jaxbrach run --params`` at 0.5, 1 and 2 ms, grasping
    within 10 ms of the planned time; from a start 0.03 rad off the plan the feedback brings the
    grasp closer to the planned time than the plan's torques alone; a plan of another file is
    refused in one line."""
    path, settings, report = one_stride
    plan = f"{settings['out']}/refined.npz"
    out = str(tmp_path / "track")
    assert tuning_main(["track", path, plan, "--out", out, "--samples", "61", "--quiet"]) == 0
    assert "| plan-tracking | 2 | 1 | none |" in capsys.readouterr().out
    with open(f"{out}/track.json") as fh:
        track = json.load(fh)
    (duration,) = track["planned_durations"]
    tracked = [r for r in track["replays"] if r["law"] == "plan-tracking"]
    assert [r["dt"] for r in tracked] == [5e-4, 1e-3, 2e-3] and track["slope"] == report["steepest"]
    assert all(r["success"] and r["strides"] == 1 and abs(r["end_time"] - duration) < 0.01 for r in tracked)
    assert all(r["max_abs_torque"] <= 5.0 and r["max_abs_tail_torque"] <= 5.0 for r in tracked)
    sc = jb.load_params(track["params_file"])
    assert jb.controller_kind(sc.controller) == "plan" and sc.controller.gain.shape == (1, 61, 2, 6)
    off = jnp.asarray(sc.q0, jnp.float32) + jnp.asarray([0.03, 0.0, 0.0], jnp.float32)
    alone = sc.replace(controller=dataclasses.replace(sc.controller, gain=jnp.zeros_like(sc.controller.gain)))
    late = [
        abs(float(jb.simulate(s.config, jb.cast(s.params(), jnp.float32), off).grasp_times[0]) - duration)
        for s in (sc, alone)
    ]
    assert late[0] < late[1], late
    other = str(tmp_path / "other.json")
    jb.save_params(other, jb.load_params(path).replace(name="other"))
    assert tuning_main(["track", other, plan, "--out", out]) == 2
    assert "is not a plan solved from" in capsys.readouterr().err
