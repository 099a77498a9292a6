"""Every bad input to ``jaxbrach.simulate`` is refused eagerly with a one-line ``InputError``
that names the bad value, before anything is compiled.

"Before compiling" is checked without timing: the function that builds the compiled rollout
(``jaxbrach.sim.rollout._compiled``) and ``jax.jit`` are replaced by a sentinel that fails if it is
reached; a valid input does reach it (the control case), a bad one must not.
"""

import dataclasses
import math

import jax
import numpy as np
import pytest

import jaxbrach as jb
import jaxbrach.sim.rollout as rollout_module  # its compile entry, replaced by a sentinel

BASE = jb.scenario("swing-up-fl")


class CompileReached(Exception):
    """Raised by the sentinel: validation let the input through to compilation."""


@pytest.fixture
def no_compile(monkeypatch):
    def sentinel(*args, **kwargs):
        raise CompileReached

    monkeypatch.setattr(rollout_module, "_compiled", sentinel)
    monkeypatch.setattr(jax, "jit", sentinel)


def with_link(k, **changes):
    robot = jb.paper_robot()
    links = list(robot.links)
    links[k] = dataclasses.replace(links[k], **changes)
    return dataclasses.replace(robot, links=tuple(links))


def inputs(config=None, q0=(0.0, 0.0), dq0=None, **param_changes):
    params = dataclasses.replace(BASE.params(), **param_changes)
    return (config or BASE.config, params, np.asarray(q0, dtype=float), dq0)


def gain_numerator(hold, swing):
    """m1 lc1^2 + m2 (l1^2 - lc2^2) + I1 - I2 with ``hold`` at the handhold (seed eq. 9)."""
    lc1, lc2 = hold.com, swing.length - swing.com
    return hold.mass * lc1**2 + swing.mass * (hold.length**2 - lc2**2) + hold.inertia - swing.inertia


HEAVY_STIFF = with_link(0, inertia=1.0)  # fine with the heavy link holding, not the light one
LIGHT_STIFF = with_link(1, inertia=1.5)  # the reverse
CFG = BASE.config

# (id, inputs, substrings the message must contain)
BAD = [
    ("mass-zero", inputs(robot=with_link(0, mass=0.0)), ["robot.links[0].mass=0"]),
    ("mass-negative", inputs(robot=with_link(1, mass=-1.2)), ["robot.links[1].mass=-1.2"]),
    ("mass-nan", inputs(robot=with_link(1, mass=float("nan"))), ["robot.links[1].mass=nan"]),
    ("mass-batch", inputs(robot=with_link(0, mass=np.array([3.5, -2.0]))), ["robot.links[0].mass=-2"]),
    ("inertia-zero", inputs(robot=with_link(1, inertia=0.0)), ["robot.links[1].inertia=0"]),
    ("inertia-negative", inputs(robot=with_link(0, inertia=-0.09)), ["robot.links[0].inertia=-0.09"]),
    ("length-zero", inputs(robot=with_link(0, length=0.0)), ["robot.links[0].length=0"]),
    ("length-negative", inputs(robot=with_link(1, length=-0.5)), ["robot.links[1].length=-0.5"]),
    ("com-beyond-link", inputs(robot=with_link(0, com=0.6)), ["robot.links[0].com=0.6", "0.5"]),
    ("com-negative", inputs(robot=with_link(1, com=-0.1)), ["robot.links[1].com=-0.1"]),
    (
        "gain-light-holding",
        inputs(robot=HEAVY_STIFF),
        ["link 1 holding", f"{gain_numerator(HEAVY_STIFF.links[1], HEAVY_STIFF.links[0]):g}"],
    ),
    (
        "gain-heavy-holding",
        inputs(robot=LIGHT_STIFF),
        ["link 0 holding", f"{gain_numerator(LIGHT_STIFF.links[0], LIGHT_STIFF.links[1]):g}"],
    ),
    (
        "friction-negative",
        inputs(robot=dataclasses.replace(jb.paper_robot(), elbow_viscous=-0.1)),
        ["robot.elbow_viscous=-0.1"],
    ),
    (
        "coulomb-scale-zero",
        inputs(robot=dataclasses.replace(jb.paper_robot(), coulomb_scale=0.0)),
        ["robot.coulomb_scale=0"],
    ),
    ("q0-nan", inputs(q0=(float("nan"), 0.0)), ["q0=nan"]),
    ("q0-inf", inputs(q0=(0.0, float("inf"))), ["q0=inf"]),
    ("q0-batch-nan", inputs(q0=[[0.0, 0.0], [0.1, float("nan")]]), ["q0=nan"]),
    ("q0-shape", inputs(q0=(0.0, 0.0, 0.0)), ["q0", "(3,)"]),
    ("dq0-inf", inputs(dq0=np.array([0.0, -np.inf])), ["dq0=-inf"]),
    ("dt-zero", inputs(config=dataclasses.replace(CFG, dt=0.0)), ["dt=0"]),
    ("dt-negative", inputs(config=dataclasses.replace(CFG, dt=-1e-3)), ["dt=-0.001"]),
    ("dt-nan", inputs(config=dataclasses.replace(CFG, dt=float("nan"))), ["dt=nan"]),
    ("duration-zero", inputs(config=dataclasses.replace(CFG, duration=0.0)), ["duration=0"]),
    ("duration-negative", inputs(config=dataclasses.replace(CFG, duration=-2.0)), ["duration=-2"]),
    ("slope-too-steep", inputs(world=jb.Member(slope=1.6)), ["world.slope=1.6", "pi/2"]),
    ("slope-too-negative", inputs(world=jb.Member(slope=-2.0)), ["world.slope=-2", "pi/2"]),
    ("slope-vertical", inputs(world=jb.Member(slope=math.pi / 2)), [f"world.slope={math.pi / 2:g}"]),
    ("slope-nan", inputs(world=jb.Member(slope=float("nan"))), ["world.slope=nan"]),
    ("u-max-negative", inputs(u_max=-1.0), ["u_max=-1"]),
    ("u-max-zero", inputs(u_max=0.0), ["u_max=0"]),
    ("u-max-nan", inputs(u_max=float("nan")), ["u_max=nan"]),
    ("lam1-zero", inputs(controller=jb.FeedbackLinearization(0.0, 5.0)), ["controller.lam1=0"]),
    ("lam2-negative", inputs(controller=jb.FeedbackLinearization(5.0, -1.0)), ["controller.lam2=-1"]),
    ("smc-k0-zero", inputs(controller=jb.SlidingMode(k0=0.0)), ["controller.k0=0"]),
    ("smc-eps-negative", inputs(controller=jb.SlidingMode(eps=-0.01)), ["controller.eps=-0.01"]),
    ("td-lam2-nan", inputs(controller=jb.TargetDynamics(5.0, float("nan"))), ["controller.lam2=nan"]),
    ("omega-zero", inputs(oscillator=jb.oscillator(1.0, 0.0, 0.0)), ["oscillator.omega=0"]),
    ("omega-negative-in-schedule", inputs(oscillator=jb.oscillator(1.0, 0.0, [3.0, -3.0])), ["oscillator.omega=-3"]),
    ("alpha0-inf", inputs(oscillator=jb.oscillator(float("inf"), 0.0, 3.0)), ["oscillator.alpha0=inf"]),
    ("impact-name", inputs(config=dataclasses.replace(CFG, impact="elastic")), ["impact='elastic'", "plastic"]),
    ("swap-name", inputs(config=dataclasses.replace(CFG, swap="mirror")), ["swap='mirror'", "relabel"]),
    ("capture-tol-zero", inputs(world=jb.Member(capture_tol=0.0)), ["world.capture_tol=0"]),
    ("ladder-radius", inputs(world=jb.ladder(0.6, capture_radius=-0.03)), ["world.capture_radius=-0.03"]),
    ("ladder-one-rung", inputs(world=jb.Ladder(rungs=np.zeros((1, 2)))), ["world.rungs", "(1, 2)"]),
]


@pytest.mark.parametrize("args, expected", [case[1:] for case in BAD], ids=[case[0] for case in BAD])
def test_bad_input_is_refused_before_compiling(no_compile, args, expected):
    config, params, q0, dq0 = args
    with pytest.raises(jb.InputError) as err:
        jb.simulate(config, params, q0, dq0)
    message = str(err.value)
    assert "\n" not in message
    for text in expected:
        assert text in message, (text, message)


def test_a_valid_input_reaches_compilation(no_compile):
    """The control case: the sentinel is live, so the refusals above happened before it."""
    config, params, q0, dq0 = inputs()
    with pytest.raises(CompileReached):
        jb.simulate(config, params, q0, dq0)
    with pytest.raises(CompileReached):
        jb.simulate(config, params, np.zeros((3, 2)))


def test_the_gain_robots_are_bad_for_one_support_only():
    """The two robots above fail the eq. (9) condition with exactly one link holding."""
    for robot, bad in ((HEAVY_STIFF, 1), (LIGHT_STIFF, 0)):
        links = robot.links
        numerators = [gain_numerator(links[0], links[1]), gain_numerator(links[1], links[0])]
        assert numerators[bad] <= 0 < numerators[1 - bad]


def test_unknown_scenario_names_the_choices():
    with pytest.raises(jb.InputError) as err:
        jb.scenario("swing-down")
    assert "'swing-down'" in str(err.value) and "swing-up-fl" in str(err.value)
