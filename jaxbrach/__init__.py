"""jaxbrach: a differentiable, batched simulator of a two-link brachiating robot.

Implements Nguyen & Liu, "Robust Control of a Brachiating Robot" with the conventions of
docs/design.md: physics, the feedback-linearization, sliding-mode and target-dynamics controllers,
hybrid grasps on a sloped member or ladder, batched RK4 rollouts in ``lax.scan``.
"""

from ._body import Tailed, TwoLink, bias, body_of, energy, forward_dynamics, mass_matrix
from ._controllers import FeedbackLinearization, PhaseLockedTail, SlidingMode, TargetDynamics, limit_torque, tail_law
from ._disturbance import Disturbance, Pulses
from ._dynamics import (
    ModelTerms,
    acceleration,
    model_terms,
    plastic_impact,
    points,
    swap_coordinates,
)
from ._errors import InputError
from ._feedback import OMEGA_FLOOR, StrideFeedback, feedback_reference
from ._montecarlo import (
    Draw,
    Study,
    StudyResult,
    apply_draw,
    draw_batch,
    parse_axes,
    run_study,
    study_controllers,
    wilson,
)
from ._oscillator import Oscillator, oscillator
from ._params_file import load_params, save_params
from ._plot import animate_rollout, link_positions, plot_configurations, plot_panels
from ._robustness import CRITERIA, robustness
from ._robot import Chain, Link, Robot, chain, paper_robot, validate_robot
from ._rollout import (
    FAILURES,
    SimConfig,
    SimParams,
    State,
    Summary,
    Trace,
    cast,
    nominal_feedback,
    rollout,
    rollout_batch,
    simulate,
    step,
    validate,
)
from ._scenarios import SCENARIOS, Scenario, scenario
from ._tail import TailChain, TailPoints, tail_chain, tail_points
from ._sensitivity import (
    Quantities,
    Sensitivity,
    get_parameters,
    jacobian,
    parameter_names,
    quantities,
    sensitivity_function,
    with_parameters,
)
from ._world import Ladder, Member, ladder

__all__ = [
    "FAILURES",
    "OMEGA_FLOOR",
    "Chain",
    "CRITERIA",
    "Disturbance",
    "Pulses",
    "Draw",
    "FeedbackLinearization",
    "InputError",
    "Ladder",
    "Link",
    "Member",
    "ModelTerms",
    "Oscillator",
    "Quantities",
    "Robot",
    "SCENARIOS",
    "Scenario",
    "Sensitivity",
    "SimConfig",
    "SimParams",
    "SlidingMode",
    "State",
    "StrideFeedback",
    "Study",
    "robustness",
    "StudyResult",
    "Summary",
    "TailChain",
    "TailPoints",
    "TargetDynamics",
    "Trace",
    "acceleration",
    "animate_rollout",
    "apply_draw",
    "bias",
    "cast",
    "chain",
    "draw_batch",
    "energy",
    "feedback_reference",
    "forward_dynamics",
    "body_of",
    "PhaseLockedTail",
    "Tailed",
    "TwoLink",
    "tail_law",
    "get_parameters",
    "jacobian",
    "ladder",
    "limit_torque",
    "link_positions",
    "load_params",
    "mass_matrix",
    "model_terms",
    "nominal_feedback",
    "oscillator",
    "paper_robot",
    "parameter_names",
    "parse_axes",
    "plastic_impact",
    "plot_configurations",
    "plot_panels",
    "points",
    "quantities",
    "rollout",
    "rollout_batch",
    "run_study",
    "save_params",
    "scenario",
    "sensitivity_function",
    "simulate",
    "step",
    "study_controllers",
    "swap_coordinates",
    "tail_chain",
    "tail_points",
    "validate",
    "validate_robot",
    "wilson",
    "with_parameters",
]
