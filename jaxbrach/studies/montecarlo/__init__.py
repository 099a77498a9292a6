"""Monte-Carlo robustness studies: perturbation protocol, scores, a chunked and sharded runner.

A :class:`Study` names a scenario, the controllers to compare (``fl``, ``smc``, ``td``), a
design and its perturbation axes (:data:`AXES`). Rollout ``i`` of a study draws its
perturbation from ``jax.random.fold_in(PRNGKey(seed), i)`` (:func:`draw`, a pure function of
the key, the study and the point's sizes), so every controller sees the same draws and nothing
depends on the chunk size, the number of devices or hosts.

Designs:
    ``grid``: one axis at a time. Point 0 is the nominal study; then each axis alone at each of
        its sizes. ``n`` rollouts per point, rollout ``i`` belongs to point ``i // n``.
    ``random``: all listed axes at once, each within its size; ``n`` rollouts in one point.

Axes (``size`` s; s = 0 is the nominal scenario). "+-" axes draw uniformly within +-s in both
designs; magnitude axes use exactly s in the grid design and a uniform draw in [0, s] in the
random design:
    ``q0``       +- s*pi on theta1 and theta2 around the scenario's q0, restricted to the
                 reachable range (elbow and gripper >= 2 cm below the member, |theta2| <= 0.9 pi:
                 the first of 32 candidates inside it, else the scenario's q0); from rest.
    ``mass``, ``inertia``, ``com``: relative error +- s of each link's value, each link drawn
                 independently, in the simulated plant; the controller keeps the nominal model.
    ``friction`` relative error +- s of each of the four friction coefficients (plant only).
    ``torque``   motor limit reduced to ``u_max (1 - s)`` (needs a limited scenario).
    ``noise``    measurement noise, std s rad on q and s rad/s on dq; ``q_noise`` (rad) and
                 ``dq_noise`` (rad/s) set one of them (variances add).
    ``torque_noise`` std s N m of additive torque noise, drawn every step.
    ``delay``    sensing delay s seconds (rounded to whole steps).
    ``impulse``  a joint-velocity jump of norm s rad/s, random direction, at a random time in
                 ``Study.impulse_window`` (default the first half of the horizon).
    ``slope``    slope error +- s rad of the member. A ladder's scenario (AcroMonk) takes every
                 axis but ``q0`` and ``slope``: its rungs have no slope, its starts no member below.
    ``capture``  grasp capture tolerance reduced to ``capture_tol (1 - s)`` (a ladder's
                 ``capture_radius (1 - s)``).
    ``pulses``   three Gaussian elbow-torque pulses (:class:`~jaxbrach.Pulses`, external to the
                 motor) per rollout, each of amplitude uniform in ``[s/10, s]`` N m with a random
                 sign and width (std) uniform in [0.05, 0.1] s, beginning at least 1 s apart and
                 ending within the horizon (the same draw in both designs).

One-parameter axes (signed sizes s; the grid uses exactly s, which may be negative; the random
design draws uniformly within +- s): ``mass0``, ``mass1``, ``inertia0``, ``inertia1``, ``com0``,
``com1`` (relative error s of that link's value; link 0 holds at the start),
``wrist_viscous``, ``wrist_coulomb``, ``elbow_viscous``, ``elbow_coulomb`` (relative error s of
that friction coefficient; s = -1 removes it), all in the plant only; ``response``: the
actuator gain ``k = 1 + s`` of :class:`~jaxbrach.Disturbance` (first-order actuator, k in (0, 2]).
``wrist_viscous_shift``, ``wrist_coulomb_shift``, ``elbow_viscous_shift``, ``elbow_coulomb_shift``:
s N m s/rad (viscous) or N m (Coulomb) *added* to that coefficient, either sign, so friction may
turn negative (``double_pendulum`` sweeps its b, cf through zero). ``rotor`` (magnitude, kg m^2):
added to the elbow rotor's inertia (a rotor of gear ratio 6, ``double_pendulum``'s, where the
robot has none).

A grid study's ``counts`` may give each point its own number of rollouts (default ``n`` each).

Any of ``noise, q_noise, dq_noise, torque_noise, delay, impulse, response, pulses`` in a study makes every rollout
of it (nominal point included) use the sampled-data controller of :class:`Disturbance` (torque
computed once per step from the measurement and held).

Controllers for a scenario (:func:`study_controllers`): the scenario's own controller serves its
own kind; the other kinds come from the reference scenario of its family, each with that
scenario's oscillator schedule: swing-up (``swing-up-*``) uses ``swing-up-fl`` for ``fl`` and
``swing-up-smc`` for ``smc``; climbing (every other name) ``climb-fl`` and ``climb-smc``. ``td``
is the target-dynamics baseline with the ``fl`` gains and schedule (a ``td`` scenario's own). ``fl_exact`` (not in the default comparison) is
FL computing with the perturbed plant's exact model: an oracle that shows how much of FL's loss
under model error comes from the error itself rather than from the changed plant. Plant, start, world, motor limit, horizon and
stride target are the study's scenario's for all of them. A study of a :class:`Scenario` object
(e.g. a parameter file) runs its own controller, oscillator and stride feedback only.

:func:`draw_batch` and :func:`apply_draw` give the same draws and parameters to other code (a
tuner scoring candidates on the study's perturbations), :func:`draw_config` the config their
rollouts need (a sensing delay's buffer).
"""

from .draws import Draw, apply_draw, draw, draw_batch, draw_config, draws, sim_params
from .runner import run_study
from .scores import StudyResult, Tally, wilson
from .study import (
    AXES,
    CONTROLLERS,
    FRICTION_AXES,
    KINDS,
    LINK_AXES,
    PULSE_GAP,
    PULSE_WIDTH,
    PULSES,
    ROTOR_GEAR_RATIO,
    SHIFT_AXES,
    Study,
    delay_buffer,
    parse_axes,
    study_controllers,
    validate_study,
)

__all__ = [
    "AXES",
    "CONTROLLERS",
    "FRICTION_AXES",
    "KINDS",
    "LINK_AXES",
    "PULSES",
    "PULSE_GAP",
    "PULSE_WIDTH",
    "ROTOR_GEAR_RATIO",
    "SHIFT_AXES",
    "Draw",
    "Study",
    "StudyResult",
    "Tally",
    "apply_draw",
    "delay_buffer",
    "draw",
    "draw_batch",
    "draw_config",
    "draws",
    "parse_axes",
    "run_study",
    "sim_params",
    "study_controllers",
    "validate_study",
    "wilson",
]
