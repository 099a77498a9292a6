"""RealAIGym's acrobot task and its robustness_v2 scorecard, in jaxbrach.

The task is ``leaderboard/acrobot/robustness_v2`` of DFKI's ``double_pendulum`` (BSD-3,
``jaxbrach/data/realaigym/LICENSE``): their design C.1 acrobot (``model_1.0`` with the rotor
inertia, damping and Coulomb friction set to 0 and the elbow limited to 6 N m, as
``sim_parameters.py`` sets them), RK4 at 2 ms for 10 s from rest, success when the final state is
within (0.35, 0.35, 1.0, 1.0) of the upright. Their controllers are rebuilt from their code on
their iLQR trajectory (``data/trajectories/design_C.1/model_1.1/acrobot/ilqr_1/trajectory.csv``,
vendored): ``tvlqr`` (``con_ilqr_tvlqr.py``: TVLQR of the trajectory, Q, R, Qf as they set them,
their 40-piece cubic fits of reference, torque and gains; LQR once within (0.1, 0.1, 0.5, 0.5) of
the goal) and ``riccati`` (``con_ilqr_riccati_lqr.py``: the trajectory's own iLQR gains at the
nearest sample; LQR within (0.05, 0.05, 0.1, 0.1)).
"""

from __future__ import annotations

import dataclasses
import functools
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from ..control.oscillator import oscillator
from ..control.switched import SwitchedTracking
from ..core.errors import InputError
from ..physics.acrobot import Acrobot, AcrobotBody, FreeWorld
from ..sim.config import TIMEOUT, SimConfig, SimParams, validate
from ..sim.disturbance import Disturbance, Pulses
from ..sim.rollout import rollout
from .montecarlo.draws import _pulses

TRAJECTORY = (
    pathlib.Path(__file__).parent.parent / "data" / "realaigym" / "design_C.1_model_1.1_acrobot_ilqr_1_trajectory.csv"
)
DT, T_FINAL, TORQUE_LIMIT = 0.002, 10.0, 6.0  # s, s, N m (sim_parameters.py)
GOAL = (np.pi, 0.0, 0.0, 0.0)
EPSILON = (0.35, 0.35, 1.0, 1.0)  # benchmark_controller.py: the final state's box
GEAR_RATIO = 6.0  # model_parameters.yml's gr: the rotor-inertia sweep acts through it
LQR_Q, LQR_R = np.diag((0.97, 0.93, 0.39, 0.26)), 0.11  # both entries' top LQR (R: the elbow's entry)
PUBLISHED = {  # the leaderboard's scores (RealAIGym acrobot robustness_v2)
    "tvlqr": {
        "model": 0.481,
        "velocity_noise": 0.190,
        "torque_noise": 1.0,
        "torque_response": 0.952,
        "delay": 0.238,
        "perturbation": 0.780,
        "total": 0.607,
    },
    "riccati": {"total": 0.138},
}


def design_c1() -> Acrobot:
    """Their design C.1 acrobot (``identified_parameters/design_C.1/model_1.0``) as the
    leaderboard simulates it: rotor inertia, damping and Coulomb friction 0."""
    return Acrobot(
        m1=0.5234602302310271,
        m2=0.6255677234174437,
        l1=0.2,
        l2=0.3,
        r1=0.2,
        r2=0.25569305436052964,
        I1=0.031887199591513114,
        I2=0.05086984812807257,
        gr=GEAR_RATIO,
    )


def _trajectory():
    data = np.loadtxt(TRAJECTORY, delimiter=",", skiprows=1)
    return data[:, 0], data[:, 1:5], data[:, 6], data[:, 11:15]  # T, X, elbow torque, elbow's iLQR gains


def _linearised(robot: Acrobot, x, u):
    """Continuous ``A`` (4, 4) and elbow ``B`` (4,) of ``xdot = (dq, qdd)`` at ``x``, ``u``."""

    def f(x, u):
        terms = AcrobotBody.terms(robot, x[:2], x[2:])
        return jnp.concatenate([x[2:], AcrobotBody.acceleration(terms, u)])

    return jax.jacfwd(f, 0)(x, u), jax.jacfwd(f, 1)(x, u)


@jax.jit  # one compile: eager, the linearisations and the backward scan dispatch op by op
def tvlqr_gains(robot: Acrobot, x, u, dt: float, q, r: float, qf):
    """Their ``iterative_riccati``: backward Riccati of the Euler-discretised linearisation along
    ``x`` (N, 4), ``u`` (N,); the elbow's gains (N, 4), the last row 0 as theirs."""
    a, b = jax.vmap(lambda xi, ui: _linearised(robot, xi, ui))(jnp.asarray(x), jnp.asarray(u))
    a = jnp.eye(4) + dt * a
    b = dt * b

    def back(p, ab):
        ai, bi = ab
        k = (bi @ p @ ai) / (r + bi @ p @ bi)
        return q + ai.T @ p @ (ai - jnp.outer(bi, k)), k

    _, k = jax.lax.scan(back, jnp.asarray(qf), (a[:-1], b[:-1]), reverse=True)
    return jnp.concatenate([k, jnp.zeros((1, 4), k.dtype)])


def piecewise_cubic(t, y, at, pieces: int = 40):
    """Their ``InterpolateVector``: least-squares cubics on ``pieces`` equal runs of samples, each
    evaluated from the first run whose last time is ``>= at``; all-zero columns stay 0."""
    t, y = np.asarray(t), np.asarray(y).reshape(len(t), -1)
    runs = np.array_split(np.arange(len(t)), pieces)
    ends = np.array([t[r[-1]] for r in runs])
    piece = np.minimum(np.searchsorted(ends, at, side="left"), pieces - 1)
    out = np.zeros((len(at), y.shape[1]))
    for k, run in enumerate(runs):  # per piece, not per time step: centred, scaled for conditioning
        centre, scale = t[run].mean(), np.ptp(t[run]) or 1.0
        coef = np.linalg.lstsq(np.vander((t[run] - centre) / scale, 4), y[run], rcond=None)[0]
        mine = piece == k
        out[mine] = np.vander((at[mine] - centre) / scale, 4) @ coef
    return np.where(np.any(y != 0, axis=0), out, 0.0)


def care(a, b, q, r: float):
    """The stabilising solution ``S`` of ``A'S + SA - S b b' S / r + Q = 0`` (scipy's
    ``solve_continuous_are``, here from the Hamiltonian's stable invariant subspace)."""
    h = np.block([[a, -np.outer(b, b) / r], [-q, -a.T]])
    w, v = np.linalg.eig(h)
    stable = v[:, w.real < 0]
    s = np.real(stable[4:] @ np.linalg.inv(stable[:4]))
    return 0.5 * (s + s.T)


def _lqr(robot: Acrobot):
    a, b = (np.asarray(m, dtype=float) for m in jax.jit(_linearised)(robot, jnp.asarray(GOAL), jnp.asarray(0.0)))
    s = care(a, b, LQR_Q, LQR_R)
    return b @ s / LQR_R, s


def controller(name: str, robot: Acrobot | None = None) -> SwitchedTracking:
    """``"tvlqr"`` or ``"riccati"`` (module docstring), sampled on the 2 ms grid of the clock."""
    robot = design_c1() if robot is None else robot
    t, x, u, k_ilqr = _trajectory()
    max_t, traj_dt = t[-1], t[1] - t[0]
    rows = int(round(max_t / DT)) + 1  # samples at 0, 2, ..., 6000 ms of their clock min(t, max_t)
    clock = np.minimum(np.arange(rows) * DT, max_t)
    if name == "tvlqr":
        q = np.diag([0.64, 0.56, 0.13, 0.037])
        with jax.enable_x64(True):
            gains = tvlqr_gains(robot, x, u, traj_dt, q, 0.82, 100.0 * q)
        table = piecewise_cubic(t, np.column_stack([x, u, gains]), clock)
        reference, torque, gain, box = table[:, :4], table[:, 4], table[:, 5:], (0.1, 0.1, 0.5, 0.5)
    elif name == "riccati":
        n = np.round(clock / traj_dt).astype(int)  # TrajectoryController: the nearest sample
        reference, torque, gain, box = x[n], u[n], -k_ilqr[n], (0.05, 0.05, 0.1, 0.1)
    else:
        raise ValueError(f"controller {name!r}: choose tvlqr or riccati")
    with jax.enable_x64(True):
        lqr_gain, lqr_cost = _lqr(robot)
    return SwitchedTracking(
        duration=(rows - 1) * DT,
        reference=jnp.asarray(reference),
        torque=jnp.asarray(torque),
        gain=jnp.asarray(gain),
        goal=jnp.asarray(GOAL),
        switch_box=jnp.asarray(box),
        lqr_gain=jnp.asarray(lqr_gain),
        lqr_cost=jnp.asarray(lqr_cost),
        cost_cut=1000.0,
        u_limit=TORQUE_LIMIT,
    )


MODEL_PARAMETERS = ("Ir", "m1r1", "I1", "b1", "cf1", "m2r2", "m2", "I2", "b2", "cf2")  # their mpar_vars


def _par_list(x0: float, low: float, high: float, n: int):
    """Their ``get_par_list``: ``linspace(low, high, n) x0`` (n made odd, so the nominal is in it)."""
    n = n + 1 if n % 2 == 0 else n
    return np.linspace(low, high, n) * x0 if x0 != 0 else np.linspace(0.0, high, n) * x0


def leaderboard_levels(robot: Acrobot, levels: int = 21, repeats: int = 10, perturbation_runs: int = 50):
    """Every level of benchmark_controller.py: ``[(criterion, parameter, value, runs, plant, noise)]``
    with ``plant`` the Acrobot fields a model level sets and ``noise`` the disturbance's."""
    m1r1, m2r2 = robot.m1 * robot.r1, robot.m2 * robot.r2
    sweeps = {
        "Ir": np.linspace(0.0, 1e-4, levels),
        "m1r1": _par_list(m1r1, 0.75, 1.25, levels),
        "I1": _par_list(robot.I1, 0.75, 1.25, levels),
        "b1": np.linspace(-0.1, 0.1, levels),
        "cf1": np.linspace(-0.2, 0.2, levels),
        "m2r2": _par_list(m2r2, 0.75, 1.25, levels),
        "m2": _par_list(robot.m2, 0.75, 1.25, levels),
        "I2": _par_list(robot.I2, 0.75, 1.25, levels),
        "b2": np.linspace(-0.1, 0.1, levels),
        "cf2": np.linspace(-0.2, 0.2, levels),
    }
    field = {"m1r1": ("r1", robot.m1), "m2r2": ("r2", robot.m2)}  # m r varies r (their benchmarker)
    out = []
    for par in MODEL_PARAMETERS:
        for v in sweeps[par]:
            name, divide = field.get(par, (par, 1.0))
            out.append(("model", par, float(v), 1, {name: float(v) / divide}, {}))
    for v in np.linspace(0.0, 0.5, levels):
        out.append(("velocity_noise", None, float(v), repeats, {}, {"dq_std": float(v)}))
    for v in np.linspace(0.0, 1.1, levels):
        out.append(("torque_noise", None, float(v), repeats, {}, {"tau_std": float(v)}))
    for v in np.linspace(0.1, 2.0, levels):
        out.append(("torque_response", None, float(v), 1, {}, {"response": float(v)}))
    for v in np.linspace(0.0, 0.04, levels):  # their Simulator delays by int(delay / dt) steps
        out.append(("delay", None, float(v), 1, {}, {"delay_steps": int(v / DT)}))
    out.append(("perturbation", None, 5.0, perturbation_runs, {}, {"pulses": 5.0}))
    return out


@jax.jit
def _draws(seed, amplitudes):
    """Rollout ``i``'s key ``fold_in(PRNGKey(seed), i)`` and its pulses of largest amplitude ``amplitudes[i]``."""
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(seed), i))(jnp.arange(len(amplitudes)))
    uniforms = jax.vmap(lambda k: jax.random.uniform(jax.random.fold_in(k, 1), (6, 5)))(keys)
    return keys, jax.vmap(lambda s, u: _pulses(s, u, T_FINAL))(amplitudes, uniforms)


def _batch(robot: Acrobot, rows, seed: int):
    """The plants and disturbances of every rollout of ``rows`` (each level ``runs`` times)."""
    expanded = [row for row in rows for _ in range(row[3])]
    n = len(expanded)
    fields = {f.name: np.full(n, float(getattr(robot, f.name))) for f in dataclasses.fields(robot)}
    noise = {k: np.zeros(n) for k in ("dq_std", "tau_std", "pulses")}
    noise["response"], noise["delay_steps"] = np.ones(n), np.zeros(n, np.int32)
    for i, (_, _, _, _, plant, dist) in enumerate(expanded):
        for k, v in plant.items():
            fields[k][i] = v
        for k, v in dist.items():
            noise[k][i] = v
    keys, pulses = _draws(seed, jnp.asarray(noise["pulses"]))
    disturbance = Disturbance(
        key=keys,
        q_std=jnp.zeros(n),
        dq_std=jnp.asarray(noise["dq_std"]),
        tau_std=jnp.asarray(noise["tau_std"]),
        delay_steps=jnp.asarray(noise["delay_steps"]),
        impulse_time=jnp.full(n, jnp.inf),
        impulse_dq=jnp.zeros((n, 2)),
        response=jnp.asarray(noise["response"]),
        pulses=Pulses(*(jnp.asarray(x) for x in (pulses.center, pulses.width, pulses.amplitude))),
    )
    return Acrobot(**{k: jnp.asarray(v) for k, v in fields.items()}), disturbance, expanded


def task(name: str = "tvlqr") -> tuple[SimConfig, SimParams]:
    """The leaderboard's simulation of controller ``name``: 2 ms, 10 s, the 6 N m elbow, from rest."""
    config = SimConfig(dt=DT, duration=T_FINAL, max_delay_steps=20, decimate=50)
    params = SimParams(
        robot=design_c1(),
        controller=controller(name),
        world=FreeWorld(),
        oscillator=oscillator(0.0, 0.0, 1.0),
        u_max=TORQUE_LIMIT,
    )
    return config, params


@functools.partial(jax.jit, static_argnums=0)
def _rollouts(config: SimConfig, params: SimParams, robots, disturbances):
    q0 = jnp.zeros(2, jnp.result_type(float))

    def one(robot, d):
        return rollout(config, dataclasses.replace(params, robot=robot, disturbance=d), q0)

    return jax.vmap(one)(robots, disturbances)


def in_goal(final_q, final_dq):
    """Their ``check_goal_success``: ``wrap_angles_top`` of the final state within :data:`EPSILON`."""
    q1 = np.mod(final_q[..., 0], 2 * np.pi)
    q2 = np.mod(final_q[..., 1] + np.pi, 2 * np.pi) - np.pi
    y = np.stack([q1, q2, final_dq[..., 0], final_dq[..., 1]], axis=-1)
    return np.all(np.abs(y - np.asarray(GOAL)) < np.asarray(EPSILON), axis=-1)


def run_levels(name: str, rows, seed: int = 0):
    """Run ``rows`` (:func:`leaderboard_levels`' entries) for controller ``name`` in float64;
    return ``[(row, successes)]`` per level."""
    with jax.enable_x64(True):
        config, params = task(name)
        robots, disturbances, expanded = _batch(params.robot, rows, seed)
        validate(config, dataclasses.replace(params, robot=robots, disturbance=disturbances))
        summary = _rollouts(config, params, robots, disturbances)
        ok = (np.asarray(summary.failure) == TIMEOUT) & in_goal(
            np.asarray(summary.final_q), np.asarray(summary.final_dq)
        )
    out, i = [], 0
    for row in rows:
        out.append((row, int(ok[i : i + row[3]].sum())))
        i += row[3]
    return out


SCENARIOS = {
    "realaigym-acrobot-tvlqr": "tvlqr",
    "realaigym-acrobot-riccati": "riccati",
}  # RealAIGym's acrobot with each of their controllers (module docstring)
SUMMARIES = {  # name -> (summary, published result), as `jaxbrach list` prints them
    "realaigym-acrobot-tvlqr": (
        "RealAIGym's acrobot (design C.1), their TVLQR of their iLQR swing-up; `jaxbrach robustness --scenario` only",
        "robustness_v2 total 0.607",
    ),
    "realaigym-acrobot-riccati": (
        "RealAIGym's acrobot (design C.1), their iLQR Riccati gains; `jaxbrach robustness --scenario` only",
        "robustness_v2 total 0.138",
    ),
}


def scorecard(scenario: str, *, seed: int = 0, repeats: int = 10, perturbation_runs: int = 50, criteria=None) -> dict:
    """The leaderboard's scorecard of ``scenario`` (a key of :data:`SCENARIOS`), its protocol
    exactly (:func:`leaderboard_levels`); the document of :func:`~jaxbrach.robustness`, with the
    published scores beside ours under ``"published"``."""
    import time

    from .robustness import CRITERIA, card

    if scenario not in SCENARIOS:
        raise InputError(f"scenario {scenario!r} is not a RealAIGym task; choose from: {', '.join(SCENARIOS)}")
    criteria = tuple(criteria or CRITERIA)
    name = SCENARIOS[scenario]
    rows = [r for r in leaderboard_levels(design_c1(), 21, repeats, perturbation_runs) if r[0] in criteria]
    t0 = time.perf_counter()
    results = run_levels(name, rows, seed)
    wall = time.perf_counter() - t0
    by_criterion: dict = {}
    for (criterion, parameter, value, runs, _, _), wins in results:
        entry = {"value": value, "successes": wins, "runs": runs}
        if parameter is not None:
            entry["parameter"] = parameter
        by_criterion.setdefault(criterion, []).append(entry)
    return {
        "scores": {name: card(by_criterion)},
        "published": {name: PUBLISHED[name]},
        "run": dict(
            scenario=scenario,
            controllers=[name],
            seed=seed,
            repeats=repeats,
            perturbation_runs=perturbation_runs,
            levels=21,
            criteria=list(criteria),
            rollouts=sum(r[3] for r in rows),
            duration_s=T_FINAL,
            dt_s=DT,
            success="final state within (0.35, 0.35, 1.0, 1.0) of the upright",
            wall_s=wall,
            devices=1,
            platform=jax.default_backend(),
        ),
    }
