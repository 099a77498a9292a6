"""The perturbation protocol: rollout ``i``'s draw from ``fold_in(PRNGKey(seed), i)``, and the
simulation parameters it gives each controller."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.extend.core
import jax.numpy as jnp
import numpy as np

from ...core.numerics import wrap_angle
from ...io.scenarios import Scenario
from ...physics.body import body_of
from ...physics.robot import Link, Robot, Rotor
from ...physics.world import Ladder, Member
from ...sim.config import SimConfig, SimParams
from ...sim.disturbance import Disturbance, Pulses
from .study import (
    _DISTURBANCE_AXES,
    _MODEL_AXES,
    AXES,
    DISTURBANCE_STREAM,
    FRICTION_AXES,
    PULSE_GAP,
    PULSE_WIDTH,
    PULSES,
    Q0_CANDIDATES,
    Q0_MARGIN,
    Q2_LIMIT,
    ROTOR_GEAR_RATIO,
    SHIFT_AXES,
    TAIL_STREAM,
    Study,
    delay_buffer,
    study_controllers,
    validate_study,
)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Draw:
    """One rollout's perturbation: start (rad, from rest), plant, motor limit, world, disturbance.

    Attributes:
        q0: (n,) rad, start configuration (from rest; n = 3 with a tail).
        robot: the perturbed plant.
        u_max: N m, motor limit.
        world: the perturbed member.
        disturbance: noise, delay and impulse (``None`` unless a disturbance axis is active).
        tail_u_max: N m, the tail motor's limit (``None`` without a tail).
        model_error: static: a model axis (mass, inertia, com, friction) is active, so a
            model-based controller computes with the nominal robot, not the plant.
    """

    q0: jax.Array
    robot: Robot
    u_max: jax.Array
    world: Member
    disturbance: Disturbance | None
    model_error: bool = dataclasses.field(default=False, metadata=dict(static=True))
    tail_u_max: jax.Array | None = None


def rollout_key(seed: int, index):
    """The PRNG key of rollout ``index`` (global, over the whole study)."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), index)


def draw(study: Study, key, sizes) -> Draw:
    """The perturbation of one rollout: a pure function of its key and its point's ``sizes``.

    ``sizes``: (len(AXES),) sizes of every axis at the rollout's point. Traceable (vmap it).
    """
    sc = study.base
    config = study.config
    grid = study.design == "grid"
    dtype = jnp.result_type(float)
    active = study.active

    def size(axis):
        return sizes[AXES.index(axis)].astype(dtype)

    def uniform(axis, shape, stream=None):  # stream: a further stream of the axis (the tail's)
        k = jax.random.fold_in(key, AXES.index(axis))
        return jax.random.uniform(k if stream is None else jax.random.fold_in(k, stream), shape, dtype)

    def magnitude(axis, extra=0, stream=None):
        u = uniform(axis, (1 + extra,), stream)
        return (size(axis) if grid else size(axis) * u[0]), u[1:]

    # an axis the study does not perturb (size 0 at every point) gives exactly the factor 1 or
    # the offset 0 its draw would: written as constants, they do not depend on the rollout, so
    # the runner keeps what they make unbatched, shared by all lanes (as bench's shared params)
    def spread(axis, shape, stream=None):
        if axis not in active:
            return jnp.ones(shape, dtype)
        return 1.0 + size(axis) * (2.0 * uniform(axis, shape, stream) - 1.0)

    def signed(axis):
        if axis not in active:
            return jnp.zeros((), dtype)
        return size(axis) if grid else size(axis) * (2.0 * uniform(axis, ()) - 1.0)

    def factors(shared, own):  # the shared axis' factors times each one-parameter axis' own
        return spread(shared, (len(own),)) * (1.0 + jnp.stack([signed(a) for a in own]))

    nominal = sc.robot
    fm, fi, fc = (factors(q, (f"{q}0", f"{q}1")) for q in ("mass", "inertia", "com"))
    ff = factors("friction", FRICTION_AXES)
    links = tuple(
        Link(
            mass=link.mass * fm[k],
            inertia=link.inertia * fi[k],
            length=jnp.asarray(link.length, dtype),
            com=link.com * fc[k],
        )
        for k, link in enumerate(nominal.links)
    )
    shift = [signed(a) for a in SHIFT_AXES]  # absolute, either sign: added after the relative factors
    robot = dataclasses.replace(
        nominal,
        links=links,
        wrist_viscous=nominal.wrist_viscous * ff[0] + shift[0],
        wrist_coulomb=nominal.wrist_coulomb * ff[1] + shift[1],
        elbow_viscous=nominal.elbow_viscous * ff[2] + shift[2],
        elbow_coulomb=nominal.elbow_coulomb * ff[3] + shift[3],
    )
    if "rotor" in active:  # a rotor of the added inertia where the robot has none
        rotor = nominal.rotor or Rotor(inertia=0.0, gear_ratio=ROTOR_GEAR_RATIO)
        robot = dataclasses.replace(
            robot, rotor=dataclasses.replace(rotor, inertia=rotor.inertia + magnitude("rotor")[0])
        )
    tail_u_max = None
    if nominal.tail is not None:  # the tail's mass, inertia, friction and motor limit, from streams of their own
        fm, fi, ff = (spread(a, shape, TAIL_STREAM) for a, shape in (("mass", ()), ("inertia", ()), ("friction", (2,))))
        # its centre of mass stays where it is: a tip mass has no room beyond its tip
        robot = dataclasses.replace(
            robot,
            tail=dataclasses.replace(nominal.tail, mass=nominal.tail.mass * fm, inertia=nominal.tail.inertia * fi),
            tail_viscous=nominal.tail_viscous * ff[0],
            tail_coulomb=nominal.tail_coulomb * ff[1],
        )
        tail_u_max = jnp.asarray(sc.tail_u_max, dtype)
        if "torque" in active:
            tail_u_max = tail_u_max * (1.0 - magnitude("torque", stream=TAIL_STREAM)[0])
    robot = jax.tree.map(lambda x: jnp.asarray(x, dtype), robot)

    u_max = jnp.asarray(sc.u_max, dtype)
    if "torque" in active:
        u_max = u_max * (1.0 - magnitude("torque")[0])
    base_world = sc.world
    capture = 1.0 - magnitude("capture")[0] if "capture" in active else 1.0
    if isinstance(base_world, Ladder):  # validate_study refuses the slope and q0 axes here
        world = Ladder(
            rungs=jnp.asarray(base_world.rungs, dtype),
            capture_radius=jnp.asarray(base_world.capture_radius, dtype) * capture,
        )
        q0 = jnp.asarray(sc.q0, dtype)
    else:
        slope = jnp.asarray(base_world.slope, dtype)
        if "slope" in active:
            slope = slope + size("slope") * (2.0 * uniform("slope", ()) - 1.0)
        world = Member(
            slope=slope,
            capture_tol=jnp.asarray(base_world.capture_tol, dtype) * capture,
            min_stride=jnp.asarray(base_world.min_stride, dtype),
            start=jnp.asarray(base_world.start, dtype),
        )
        q0 = _start(study, world, size("q0"), uniform("q0", (Q0_CANDIDATES, 2)))

    disturbance = None
    if study.active & set(_DISTURBANCE_AXES):
        noise, _ = magnitude("noise")
        qn, _ = magnitude("q_noise")
        dqn, _ = magnitude("dq_noise")
        tau_std, _ = magnitude("torque_noise")
        steps = jnp.round(size("delay") / config.dt)
        delay = steps if grid else jnp.floor(uniform("delay", ()) * (steps + 1.0))
        strength, (u_dir, u_time) = magnitude("impulse", 2)
        t0, t1 = study.impulse_window or (0.0, 0.5 * config.duration)
        angle = 2.0 * jnp.pi * u_dir
        disturbance = Disturbance(
            key=jax.random.fold_in(key, DISTURBANCE_STREAM),
            q_std=jnp.sqrt(noise**2 + qn**2),
            dq_std=jnp.sqrt(noise**2 + dqn**2),
            tau_std=tau_std,
            delay_steps=jnp.minimum(delay, steps).astype(jnp.int32),
            impulse_time=jnp.where(strength > 0, t0 + (t1 - t0) * u_time, jnp.inf),
            impulse_dq=strength * jnp.stack([jnp.cos(angle), jnp.sin(angle)]),
            response=1.0 + signed("response") if "response" in study.active else None,
            pulses=_pulses(size("pulses"), uniform("pulses", (2 * PULSES, 5)), study.pulse_window or config.duration)
            if "pulses" in study.active
            else None,
        )
    return Draw(
        q0=q0,
        robot=robot,
        u_max=u_max,
        world=world,
        disturbance=disturbance,
        model_error=bool(study.active & set(_MODEL_AXES)),
        tail_u_max=tail_u_max,
    )


def _pulses(s, u, window: float) -> Pulses:
    """:data:`PULSES` elbow pulses of largest amplitude ``s`` (N m) from uniforms ``u`` (2 PULSES, 5).

    ``double_pendulum``'s ``get_random_gauss_perturbation_array`` for an acrobot: ``2 PULSES``
    times (three per joint), the first ``gap + U wiggle`` and each next ``gap + U wiggle`` after
    the last, ``wiggle = (window - (2 PULSES + 1) gap) / (2 PULSES)``, dealt to the joints at
    random; the elbow's :data:`PULSES` act (the passive joint's are zeroed by their plant's
    input matrix). Widths uniform in :data:`PULSE_WIDTH`, amplitudes uniform in ``[s/10, s]``
    with a random sign. A window shorter than ``(2 PULSES + 1) gap`` shrinks the gap to fit.
    """
    lo, hi = PULSE_WIDTH
    slots = 2 * PULSES
    gap = min(PULSE_GAP, window / (slots + 1))
    wiggle = (window - (slots + 1) * gap) / slots
    times = jnp.cumsum(gap + wiggle * u[:, 3])
    elbow = jnp.argsort(u[:, 4])[:PULSES]  # a random half of the times
    k = u[:PULSES]
    sign = jnp.where(k[:, 2] < 0.5, -1.0, 1.0)
    return Pulses(
        center=times[elbow],
        width=lo + (hi - lo) * k[:, 0],
        amplitude=sign * s * (0.1 + 0.9 * k[:, 1]),
    )


def _start(study: Study, world: Member, s, u) -> jax.Array:
    """First reachable candidate of ``q0 + s pi (2u - 1)`` (u: (C, 2)), else the scenario's q0.

    The arm's angles are perturbed; a tail's angle keeps the scenario's value (and its tip,
    like the elbow and the gripper, must start below the member)."""
    sc = study.base
    nominal_q0 = jnp.asarray(sc.q0, u.dtype)
    shift = s * jnp.pi * (2.0 * u - 1.0)
    shift = jnp.pad(shift, ((0, 0), (0, nominal_q0.shape[-1] - shift.shape[-1])))
    candidates = wrap_angle(nominal_q0 + shift)
    body = body_of(sc.robot)
    c = body.chain(sc.robot, 0)
    pts = jax.vmap(lambda q: body.points(c, q))(candidates)
    below = jax.vmap(
        lambda p: functools.reduce(
            jnp.logical_and, [world.height(x) <= -Q0_MARGIN for x in (p.elbow, p.gripper, *body.strikers(p))]
        )
    )(pts)
    ok = below & (jnp.abs(candidates[:, 1]) <= Q2_LIMIT)
    return jnp.where(jnp.any(ok), candidates[jnp.argmax(ok)], nominal_q0)


def draws(study: Study, indices) -> Draw:
    """The perturbations of global rollouts ``indices`` (shape (B,)), batched (for inspection)."""
    validate_study(study)
    return _validated_draws(study, indices)


def draw_batch(scenario: str | Scenario, axes: tuple, n: int, seed: int) -> Draw:
    """Draws ``0 .. n-1`` of ``Study(scenario=scenario, design="random", axes=axes, n=n, seed=seed)``.

    Every leaf has a leading axis ``n``; draw ``i`` is the one the study's rollout ``i`` runs
    (:func:`draw` of the same key and sizes, the same compiled function as :func:`draws`).
    ``axes`` as :func:`parse_axes` gives them (``()``: the nominal scenario). Validated eagerly
    (:class:`InputError`). Score a candidate ``params`` on them with :func:`apply_draw`, in the
    config :func:`draw_config` sizes for them (a delay needs its buffer)::

        config = draw_config(sc.config, axes)
        jax.vmap(lambda d: rollout(config, apply_draw(params, d), d.q0))(draw_batch(sc, axes, n, seed))
    """
    study = Study(scenario=scenario, design="random", axes=axes, n=n, seed=seed)
    validate_study(study)
    return _validated_draws(study, np.arange(study.n))


def draw_config(config: SimConfig, axes: tuple) -> SimConfig:
    """``config`` with the sensing-delay buffer the draws of ``axes`` need (:func:`delay_buffer`,
    the study's own rule); ``config`` itself where it keeps enough."""
    need = delay_buffer(axes, config.dt)
    return config if config.max_delay_steps >= need else dataclasses.replace(config, max_delay_steps=need)


def _validated_draws(study: Study, indices) -> Draw:
    table = jnp.asarray(study.sizes_table())
    indices = jnp.asarray(indices, jnp.int32)
    return _draws(dataclasses.replace(study, controllers=()), table, indices)  # draws ignore the controllers


@functools.partial(jax.jit, static_argnums=0)
def _draws(study: Study, table, indices):
    point = _point_of(study, indices)
    return jax.vmap(lambda i, p: draw(study, rollout_key(study.seed, i), table[p]))(indices, point)


def _point_of(study: Study, indices):
    if study.design == "random":
        return 0 * indices
    if study.counts is not None:
        ends = jnp.asarray(np.cumsum(study.counts), jnp.asarray(indices).dtype)
        return jnp.minimum(jnp.searchsorted(ends, indices, side="right"), len(study.points) - 1)
    return jnp.minimum(indices // study.n, len(study.points) - 1)


def apply_draw(params: SimParams, d: Draw) -> SimParams:
    """``params`` on draw ``d``: the drawn plant, world, motor limits and disturbance.

    With model error in the draw (``d.model_error``) a controller that uses a model (FL, TD)
    computes with the nominal robot ``params.robot``; otherwise ``params.model`` is kept.
    Controller, oscillator and feedback are ``params``' own. Traceable: ``vmap`` it over a
    batch of draws, and ``params`` may hold tracers (gains being differentiated).
    """
    with_model = d.model_error and params.controller.uses_model
    return dataclasses.replace(
        params,
        robot=d.robot,
        world=d.world,
        u_max=d.u_max,
        disturbance=d.disturbance,
        model=params.robot if with_model else params.model,
        tail_u_max=params.tail_u_max if d.tail_u_max is None else d.tail_u_max,
    )


def sim_params(study: Study, kind: str, d: Draw) -> SimParams:
    """The :class:`SimParams` of controller ``kind`` on draw ``d`` (:func:`apply_draw` of the nominal ones).

    FL and TD compute with the nominal model; ``fl_exact`` with the perturbed plant itself, which
    separates what the model error costs from what the changed plant costs.
    """
    ctrl, osc, feedback = study_controllers(study.scenario)[kind]
    nominal = dataclasses.replace(study.base.params(), controller=ctrl, oscillator=osc, feedback=feedback)
    params = apply_draw(nominal, d)
    return dataclasses.replace(params, model=None) if kind == "fl_exact" else params
