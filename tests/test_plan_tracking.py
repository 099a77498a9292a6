"""The plan-tracking law (jaxbrach.PlanTracking) and its gains (tuning.plan.track): the law against a
NumPy evaluation of its formula, its re-timing by the state against a plan that is a straight line
in state space, its checks, its parameter file, and the Riccati gains against the batch
least-squares solution of the same LQR problem."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import jaxbrach as jb
from jaxbrach.control.plan import MAX_SHIFT, _row_at
from jaxbrach.core.numerics import wrap_angle
from tuning.plan import problem as pb  # the plan's problem and its steps, to linearise by hand
from tuning.plan import tvlqr as _track  # the Riccati recursion and saltation matrix, tested alone

S, K, R, M, N = 2, 5, 7, 2, 3  # strides, torque knots, samples, motors, coordinates


@pytest.fixture(scope="module")
def law():
    rng = np.random.default_rng(0)
    return jb.PlanTracking(
        duration=jnp.asarray([1.2, 1.7]),
        torque=jnp.asarray(rng.normal(size=(S, K, M))),
        reference=jnp.asarray(rng.normal(size=(S, R, 2 * N))),
        gain=jnp.asarray(rng.normal(size=(S, R, M, 2 * N))),
    )


def _expected(law, q, dq, stride, clock):
    """The law's formula in NumPy: knots and samples interpolated by np.interp, angles wrapped."""
    k = min(stride, S - 1)
    frac = min(max(clock / float(law.duration[k]), 0.0), 1.0)
    ff = [np.interp(frac, np.linspace(0, 1, K), np.asarray(law.torque)[k, :, j]) for j in range(M)]
    grid = np.linspace(0, 1, R)
    ref = np.array([np.interp(frac, grid, np.asarray(law.reference)[k, :, i]) for i in range(2 * N)])
    gain = np.array([[np.interp(frac, grid, np.asarray(law.gain)[k, :, j, i]) for i in range(2 * N)] for j in range(M)])
    err = np.concatenate([(np.asarray(q) - ref[:N] + np.pi) % (2 * np.pi) - np.pi, np.asarray(dq) - ref[N:]])
    return np.asarray(ff) - gain @ err


@pytest.mark.parametrize("stride,clock", [(0, 0.0), (0, 0.37), (1, 1.1), (1, 2.5), (4, 0.8)])
def test_plan_law_is_its_formula(law, stride, clock):
    """Feed-forward plus gain times the wrapped state error, at knots' and samples' interpolation,
    the last sample held past the planned duration, the last stride's entries beyond it."""
    rng = np.random.default_rng(stride)
    q, dq = rng.normal(size=N), rng.normal(size=N)
    got = law.motor_torques(jnp.asarray(q), jnp.asarray(dq), jnp.int32(stride), jnp.asarray(clock))
    np.testing.assert_allclose(got, _expected(law, q, dq, stride, clock), rtol=1e-12, atol=1e-12)
    # on the plan, the feed-forward alone; a whole turn of an angle changes nothing
    k = min(stride, S - 1)
    frac = min(clock / float(law.duration[k]), 1.0)
    on = jax.vmap(lambda col: jnp.interp(frac, jnp.linspace(0, 1, R), col), in_axes=1)(law.reference[k])
    turned = on[:N].at[2].add(2 * np.pi)
    np.testing.assert_allclose(
        law.motor_torques(turned, on[N:], stride, clock), jb.knot_torque(law.torque[k], frac), atol=1e-12
    )


def _clock_only(law, q, dq, stride, clock):
    """The law read at its clock alone, as it was before re-timing (its own interpolation,
    ``_row_at``, so that the torques can agree bit for bit)."""
    k = jnp.minimum(stride, S - 1)
    frac = jnp.clip(clock / law.duration[k], 0.0, 1.0)
    planned = _row_at(law.reference[k], frac)[0]
    error = jnp.concatenate([wrap_angle(q - planned[:N]), dq - planned[N:]])
    return jb.knot_torque(law.torque[k], frac) - _row_at(law.gain[k], frac)[0] @ error


_torques = jax.jit(lambda law, q, dq, stride, clock: law.motor_torques(q, dq, stride, clock))


@given(st.integers(0, 2**32 - 1))
def test_retime_zero_is_the_clock_law_bit_for_bit(law, seed):
    """Any state, far off the plan or on it, any stride and clock: ``retime=0`` gives the clock
    law's torques exactly (every shipped plan's result stays what it was)."""
    rng = np.random.default_rng(seed)
    q, dq = rng.normal(scale=3.0, size=N), rng.normal(scale=10.0, size=N)
    stride, clock = rng.integers(0, 4), rng.uniform(-0.2, 2.0)
    args = (jnp.asarray(q), jnp.asarray(dq), jnp.int32(stride), jnp.asarray(clock))
    assert law.retime == 0.0
    np.testing.assert_array_equal(_torques(law, *args), jax.jit(_clock_only)(law, *args))


@pytest.fixture(scope="module")
def line_law(law):
    """The law of a plan whose planned states run on a straight line, ``x(frac) = a + b frac``."""
    rng = np.random.default_rng(3)
    a, b = rng.uniform(-0.5, 0.5, size=(S, 1, 2 * N)), rng.uniform(-1.0, 1.0, size=(S, 1, 2 * N))
    line = a + b * np.linspace(0.0, 1.0, R)[None, :, None]
    return dataclasses.replace(law, reference=jnp.asarray(line)), a[:, 0], b[:, 0]


@pytest.mark.parametrize(
    "retime, shift, read", [(1.0, 0.06, 0.06), (1.0, -0.08, -0.08), (0.5, 0.06, 0.03), (1.0, 0.3, MAX_SHIFT)]
)
def test_retimed_law_reads_the_plan_where_the_state_is(line_law, retime, shift, read):
    """The state on the planned line ``shift`` of a stride ahead of its clock: the law with
    ``retime`` reads the plan at ``retime * shift`` ahead (the nearest planned state, for 1),
    at most ``MAX_SHIFT``; its torque is the NumPy formula's at that clock."""
    law, a, b = line_law
    law = dataclasses.replace(law, retime=retime)
    stride, frac0 = 1, 0.4
    x = a[stride] + b[stride] * (frac0 + shift)
    clock = frac0 * float(law.duration[stride])
    got = law.motor_torques(jnp.asarray(x[:N]), jnp.asarray(x[N:]), stride, clock)
    expected = _expected(law, x[:N], x[N:], stride, (frac0 + read) * float(law.duration[stride]))
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-10)
    clock_law = _expected(law, x[:N], x[N:], stride, clock)
    assert np.max(np.abs(got - clock_law)) > 1e-3  # the clock alone reads another point


def test_retimed_law_at_a_rest_sample_is_finite_and_differentiable(law):
    """A plan at rest (every sample alike: no direction along it) is read at the clock, and the
    law's gradient there is finite."""
    still = dataclasses.replace(law, reference=jnp.broadcast_to(law.reference[:, :1], law.reference.shape), retime=1.0)
    q, dq = jnp.full(N, 0.3), jnp.full(N, -0.2)
    clock = jnp.asarray(0.5)
    np.testing.assert_array_equal(
        still.motor_torques(q, dq, 0, clock), dataclasses.replace(still, retime=0.0).motor_torques(q, dq, 0, clock)
    )
    grads = jax.jit(jax.grad(lambda q, c: jnp.sum(still.motor_torques(q, dq, 0, c)), argnums=(0, 1)))(q, clock)
    assert all(np.all(np.isfinite(g)) for g in grads)


@pytest.mark.parametrize("retime", [-0.1, 1.5, float("nan"), float("inf")])
def test_retime_outside_0_1_is_refused(law, retime):
    with pytest.raises(jb.InputError, match=rf"controller\.retime={retime:g} must be a finite number in \[0, 1\]"):
        dataclasses.replace(law, retime=retime).validate("controller")


def test_plan_law_checks_its_shapes_and_the_robot(law):
    tailed = jb.paper_robot(tail=jb.Link(1.0, 0.0025, 0.5, 0.5))
    sc = jb.scenario("climb-tail-fl").replace(controller=law, tail_controller=None, robot=tailed)
    with pytest.raises(jb.InputError, match="must share S"):
        dataclasses.replace(law, duration=jnp.ones(3)).validate("controller")
    with pytest.raises(jb.InputError, match=r"gain of shape \(S, 7, 2, 6\)"):
        dataclasses.replace(law, gain=law.gain[:, :, :1]).validate("controller")
    with pytest.raises(jb.InputError, match="controller.duration"):
        jb.simulate(
            sc.config, sc.replace(controller=dataclasses.replace(law, duration=-law.duration)).params(), jnp.zeros(3)
        )
    with pytest.raises(jb.InputError, match="this robot has 1 motor"):  # a tailed plan on the two-link robot
        jb.simulate(sc.config, sc.replace(robot=jb.paper_robot()).params(), jnp.zeros(2))
    with pytest.raises(jb.InputError, match="drives the tail motor itself"):
        jb.simulate(
            sc.config, sc.replace(tail_controller=jb.scenario("climb-tail-fl").tail_controller).params(), jnp.zeros(3)
        )


def test_plan_law_round_trips_its_parameter_file(law, tmp_path):
    sc = jb.scenario("climb-tail-fl").replace(
        controller=law, tail_controller=None, robot=jb.paper_robot(tail=jb.Link(1.0, 0.0025, 0.5, 0.5))
    )
    path = str(tmp_path / "plan.json")
    jb.save_params(path, sc)
    back = jb.load_params(path)
    assert jb.controller_kind(back.controller) == "plan" and back.tail_controller is None
    for field in ("duration", "torque", "reference", "gain"):
        np.testing.assert_array_equal(getattr(back.controller, field), getattr(law, field))
    # at retime 0 the field is left out and the file stays as old as its contents (a tailed robot's: 2)
    doc = json.loads(open(path).read())
    assert "retime" not in doc["controller"] and doc["version"] == 2 and back.controller.retime == 0.0
    jb.save_params(path, sc.replace(controller=dataclasses.replace(law, retime=0.5)))
    doc = json.loads(open(path).read())
    assert doc["controller"]["retime"] == 0.5 and doc["version"] == 5
    assert jb.load_params(path).controller.retime == 0.5
    doc["version"] = 4  # a version-5 field in an older file is refused by name
    open(path, "w").write(json.dumps(doc))
    with pytest.raises(jb.InputError, match="controller.retime: a field of version 5 in a version-4 file"):
        jb.load_params(path)
    doc["version"], doc["controller"]["retime"] = 5, 2.0
    open(path, "w").write(json.dumps(doc))
    with pytest.raises(jb.InputError, match=r"plan.json: controller.retime=2 must be a finite number in \[0, 1\]"):
        jb.load_params(path)


def test_shipped_plan_files_read_their_retime():
    """A shipped plan's file without ``retime`` reads as the clock law; the tuned ones carry the
    value each was shipped with."""
    assert jb.scenario("climb-plan-0.85625").controller.retime == 0.0
    shipped = {
        "climb-plan-robust-0.5": 0.875,
        "climb-plan-robust-0.6": 0.5,
        "climb-plan-robust-0.8": 0.875,
        "climb-plan-robust-tail-0.9": 0.9375,
        "climb-plan-grasp-tail-0.9": 1.0,
        "climb-plan-grasp-0.6": 0.5,
        "climb-plan-biased-tail-0.9": 1.0,
        "climb-plan-biased-0.8": 0.875,
    }
    for name, retime in shipped.items():
        assert jb.scenario(name).controller.retime == retime, name


def test_riccati_gains_are_the_batch_least_squares_optimum():
    """``lqr_gains``'s first gain against the minimiser of the whole horizon's cost written as
    one least-squares problem in the stacked inputs (no recursion): ``u* = -K_0 x_0``."""
    rng = np.random.default_rng(1)
    steps, d, m = 12, 4, 2
    a = np.eye(d) + 0.1 * rng.normal(size=(steps, d, d))
    b = 0.1 * rng.normal(size=(steps, d, m))
    q = np.diag(rng.uniform(0.5, 2.0, d))
    r = np.diag(rng.uniform(0.5, 2.0, m))
    qf = 5.0 * q
    gains, start_cost = _track.lqr_gains(
        jnp.asarray(a), jnp.asarray(b), jnp.asarray(q), jnp.asarray(r), jnp.asarray(qf)
    )
    gains = np.asarray(gains)
    # x_i = Phi_i x_0 + sum_j Gamma_ij u_j
    phi = [np.eye(d)]
    gamma = [np.zeros((d, steps * m))]
    for i in range(steps):
        phi.append(a[i] @ phi[-1])
        g = a[i] @ gamma[-1]
        g[:, i * m : (i + 1) * m] += b[i]
        gamma.append(g)
    weights = [q] * steps + [qf]
    hessian = np.kron(np.eye(steps), r) + sum(gm.T @ w @ gm for gm, w in zip(gamma, weights))
    cross = sum(gm.T @ w @ ph for gm, w, ph in zip(gamma, weights, phi))
    batch = np.linalg.solve(hessian, cross)  # u* = -batch x_0
    np.testing.assert_allclose(gains[0], batch[:m], rtol=1e-9, atol=1e-12)
    assert gains.shape == (steps, m, d)
    # the cost-to-go at the start: the optimal cost x0' P0 x0 = x0' (Phi'W Phi - cross' batch) x0
    optimal = sum(ph.T @ w @ ph for ph, w in zip(phi, weights)) - cross.T @ batch
    np.testing.assert_allclose(start_cost, optimal, rtol=1e-9, atol=1e-9)


@pytest.mark.slow
def test_saltation_is_the_grasp_linearised_with_its_time():
    """``saltation`` against finite differences of the grasp itself: from a state ``eps dx`` off
    the planned pre-impact one, flow (at the stride's last torque) to the guard, impact, flow
    back (at the next stride's first torque) to the planned grasp time; the difference from the
    planned post-impact state over ``eps`` is ``Xi dx``. Tailed body, slope 0.6 rad."""
    robot = jb.paper_robot(tail=jb.Link(1.0, 0.0025, 0.5, 0.5))
    problem = pb.Problem(
        robot=robot, q0=jnp.zeros(3), u_max=jnp.asarray([5.0, 5.0]), strides=2, knots=3, segments=1, steps=4
    )
    rng = np.random.default_rng(2)
    u = rng.uniform(-3, 3, size=(2, 3, 2))
    z = pb.pack(pb.Plan(jnp.asarray(u), jnp.zeros(2), jnp.zeros((1, 6))))
    end = jnp.asarray([-0.7, 1.9, 0.4, 0.5, 1.5, -0.6])
    body = jb.body_of(robot)
    c, c_next = body.chain(robot, 0), body.chain(robot, 1)
    _, normal = jb.Member(slope=0.6).frame()

    def height(x):
        return normal @ body.points(c, x[:3]).gripper

    def flow(chain, tau, x, t):  # RK4 over t (s) in 8 steps, torque held
        def f(y):
            return jnp.concatenate([y[3:], body.acceleration(body.terms(chain, y[:3], y[3:]), tau)])

        h = t / 8
        for _ in range(8):
            k1 = f(x)
            k2 = f(x + 0.5 * h * k1)
            k3 = f(x + 0.5 * h * k2)
            k4 = f(x + h * k3)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    before, after = jnp.asarray(u[0, -1]), jnp.asarray(u[1, 0])

    @jax.jit
    def grasp(x):  # the post-impact state at the planned grasp time
        t = 0.0
        for _ in range(6):  # Newton on the guard (its level through the planned state)
            y = flow(c, before, x, t)
            t = t - (height(y) - height(end)) / (
                jax.grad(height)(y) @ jnp.concatenate([y[3:], body.acceleration(body.terms(c, y[:3], y[3:]), before)])
            )
        post = jnp.concatenate(body.impact(c, c_next, *jnp.split(flow(c, before, x, t), 2)))
        return flow(c_next, after, post, -t)

    assert (
        float(
            jax.grad(height)(end)
            @ jnp.concatenate([end[3:], body.acceleration(body.terms(c, end[:3], end[3:]), before)])
        )
        > 0.1
    )  # a rising gripper
    xi = _track.saltation(problem, z, 0, 0.6, end)
    eps = 1e-6
    for i in range(6):
        dx = jnp.zeros(6).at[i].set(1.0)
        fd = (grasp(end + eps * dx) - grasp(end - eps * dx)) / (2 * eps)
        np.testing.assert_allclose(xi @ dx, fd, rtol=1e-5, atol=1e-6)
