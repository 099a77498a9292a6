"""jaxbrach: a differentiable, batched simulator of a two-link brachiating robot.

Implements Nguyen & Liu, "Robust Control of a Brachiating Robot" with the conventions of
docs/conventions.md: physics, the feedback-linearization, sliding-mode and target-dynamics
controllers, hybrid grasps on a sloped member or ladder, batched RK4 rollouts in ``lax.scan``.

The package is layered (docs/design.md): ``core`` → ``physics`` → ``control`` → ``sim`` → ``io``
→ ``studies`` → ``plot`` → ``cli``; each imports only the layers before it. Everything a user
needs is exported here.
"""

# robots
from .acromonk.logs import LOG_NAMES, Log, Segment, acromonk_log, acromonk_logs, read_log
from .acromonk.robot import acromonk_ladder, acromonk_robot, acromonk_scenario, tvlqr_plan, tvlqr_start

# core
from .control.controllers import (
    CONTROLLER_TYPES,
    Controller,
    FeedbackLinearization,
    SlidingMode,
    TargetDynamics,
    controller_kind,
    limit_torque,
    register_controller,
)
from .control.feedback import OMEGA_FLOOR, StrideFeedback, feedback_reference

# control
from .control.oscillator import Oscillator, oscillator
from .control.plan import PlanTracking, knot_torque
from .control.replay import TorqueReplay
from .control.switched import SwitchedTracking
from .control.tail_laws import (
    TAIL_LAWS,
    EnergyPumpingTail,
    PhaseLockedTail,
    energy_tail_law,
    register_tail_law,
    tail_law,
)
from .core.errors import InputError

# io
from .io.atomic import atomic_output, save_figure, write_json, write_text
from .io.params_file import canonical, load_params, provenance_now, save_params
from .io.records import summary_record, torque_fields
from .io.scenarios import SCENARIOS, SEED_CHECKS, SHIPPED_FOLDER, Scenario, scenario, scenario_names, shipped
from .physics.acrobot import Acrobot, AcrobotBody, FreeWorld, acrobot_terms
from .physics.body import Tailed, TailObservation, TwoLink, bias, body_of, energy, forward_dynamics, mass_matrix
from .physics.dynamics import ModelTerms, acceleration, model_terms, plastic_impact, points, swap_coordinates
from .physics.integrate import dense_state, rk4_stages

# physics
from .physics.robot import Chain, Link, Robot, Rotor, chain, paper_robot, validate_robot, without_friction
from .physics.tail import TailChain, TailPoints, tail_chain, tail_points
from .physics.world import WORLDS, Ladder, Member, World, ladder, register_world

# plot
from .plot.figures import animate_rollout, link_positions, plot_configurations, plot_panels
from .plot.studies import robustness_figure, study_plots

# sim
from .sim.config import FAILURES, SimConfig, SimParams, State, Summary, Trace, cast, validate
from .sim.disturbance import Disturbance, Pulses
from .sim.rollout import nominal_feedback, rollout, rollout_batch, simulate
from .sim.stages import step

# studies
from .studies.montecarlo import (
    Draw,
    Study,
    StudyResult,
    apply_draw,
    draw_batch,
    draw_config,
    parse_axes,
    run_study,
    study_controllers,
    wilson,
)
from .studies.realaigym import SCENARIOS as REALAIGYM_SCENARIOS
from .studies.realaigym import scorecard as realaigym_scorecard
from .studies.robustness import CRITERIA, robustness
from .studies.sensitivity import (
    Quantities,
    Sensitivity,
    get_parameters,
    jacobian,
    parameter_names,
    quantities,
    sensitivity_function,
    with_parameters,
)

__version__ = "0.1.0"

__all__ = [
    # robots
    "LOG_NAMES",
    "Log",
    "Segment",
    "acromonk_log",
    "acromonk_logs",
    "read_log",
    "acromonk_ladder",
    "acromonk_robot",
    "acromonk_scenario",
    "tvlqr_plan",
    "tvlqr_start",
    # core
    "InputError",
    # physics
    "Chain",
    "Link",
    "Robot",
    "Acrobot",
    "AcrobotBody",
    "acrobot_terms",
    "Rotor",
    "chain",
    "paper_robot",
    "validate_robot",
    "without_friction",
    "ModelTerms",
    "acceleration",
    "model_terms",
    "plastic_impact",
    "points",
    "swap_coordinates",
    "TailChain",
    "TailPoints",
    "tail_chain",
    "tail_points",
    "TailObservation",
    "Tailed",
    "TwoLink",
    "bias",
    "body_of",
    "energy",
    "forward_dynamics",
    "mass_matrix",
    "WORLDS",
    "Ladder",
    "Member",
    "FreeWorld",
    "World",
    "ladder",
    "register_world",
    "dense_state",
    "rk4_stages",
    # control
    "Oscillator",
    "oscillator",
    "CONTROLLER_TYPES",
    "Controller",
    "FeedbackLinearization",
    "SlidingMode",
    "TargetDynamics",
    "controller_kind",
    "limit_torque",
    "register_controller",
    "TAIL_LAWS",
    "EnergyPumpingTail",
    "PhaseLockedTail",
    "energy_tail_law",
    "register_tail_law",
    "tail_law",
    "PlanTracking",
    "knot_torque",
    "TorqueReplay",
    "SwitchedTracking",
    "OMEGA_FLOOR",
    "StrideFeedback",
    "feedback_reference",
    # sim
    "FAILURES",
    "SimConfig",
    "SimParams",
    "State",
    "Summary",
    "Trace",
    "cast",
    "validate",
    "Disturbance",
    "Pulses",
    "step",
    "nominal_feedback",
    "rollout",
    "rollout_batch",
    "simulate",
    # io
    "atomic_output",
    "save_figure",
    "write_json",
    "write_text",
    "canonical",
    "load_params",
    "provenance_now",
    "save_params",
    "summary_record",
    "torque_fields",
    "SCENARIOS",
    "SEED_CHECKS",
    "SHIPPED_FOLDER",
    "scenario_names",
    "shipped",
    "Scenario",
    "scenario",
    # studies
    "Draw",
    "Study",
    "StudyResult",
    "apply_draw",
    "draw_batch",
    "draw_config",
    "parse_axes",
    "run_study",
    "study_controllers",
    "wilson",
    "CRITERIA",
    "robustness",
    "REALAIGYM_SCENARIOS",
    "realaigym_scorecard",
    "Quantities",
    "Sensitivity",
    "get_parameters",
    "jacobian",
    "parameter_names",
    "quantities",
    "sensitivity_function",
    "with_parameters",
    # plot
    "animate_rollout",
    "link_positions",
    "plot_configurations",
    "plot_panels",
    "robustness_figure",
    "study_plots",
]
