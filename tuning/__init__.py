"""tuning: gradient-based tuning of the brachiator's gains and oscillator per slope (optax).

* :class:`Space` / :func:`space`: the tuned parameters, bounded by sigmoid reparameterisation;
* :class:`Task`, :func:`score`, :func:`evaluate`: the objective (K strides from rest, climb
  rate or commanded stride length, with gradients on failed strides via ``best_margin``);
* :func:`gradient_tune` (Adam, batched over problems, early stopping, resumable checkpoint),
  :func:`random_search` (the baseline at equal rollout budget), :func:`polish` (an elitist
  evolution strategy on the robust objective, from a search's beam);
* :func:`sweep` (per slope) and :func:`stride_control` (per-stride ``nu0``), also as
  ``python -m tuning sweep|stride``; every result carries its ``jaxbrach run`` replay command;
* :func:`frontier` (``python -m tuning frontier``): the tail experiment, the steepest slope per
  robot (two-link and tailed) tuned with the same budget;
* :func:`bound` (``python -m tuning bound FILE``): law-free, the steepest slope at which *any*
  torque history within the motor limits climbs a file's strides (multiple shooting with
  Levenberg-Marquardt from the file's own climb, then up the slope; ``--tails``: tails hung
  from the two-link plan, grown to their mass and walked up too); :func:`bound_table`;
* :func:`steep` (``python -m tuning steep``): the steep climbs from nothing, a two-link climb,
  the law-free walk with tails, each plan confirmed at the finer step and tracked; :func:`steep_table`;
* :func:`harden` (``python -m tuning harden FILE``): a plan-tracking law's torques and gains tuned
  over perturbed robots by Adam through the closed loop and by the elitist evolution strategy,
  on the same budget of training rollouts, each held out; :func:`harden_table`;
* :func:`ship` (``python -m tuning ship``): a parameter file into the package's shipped scenarios;
* :func:`sweep_table`, :func:`frontier_table`, :func:`frontier_energy_table`: their reports as
  Markdown tables; :func:`energy_budget`: where a parameter file's energy goes, stride by stride.
"""

from ._frontier import energy_budget, energy_totals, frontier, tail_of
from ._frontier import energy_table as frontier_energy_table
from ._frontier import table as frontier_table
from ._harden import Hardening, harden
from ._harden_report import table as harden_table
from ._objective import MARGIN_SCALE, STRIDE_SCALE, Task, candidate_params, evaluate, perturbations, progress, score
from ._optimize import Settings, gradient_tune, gradients, random_search, values
from ._polish import Polish, polish
from ._replay import command, record, replay, rounded
from ._ship import ship
from ._space import BOUNDS, CONTROLLERS, Space, seed_values, space
from ._steep import steep
from ._steep import table as steep_table
from ._stride import stride_control
from ._sweep import sweep
from ._sweep_report import figure as sweep_figure
from ._sweep_report import table as sweep_table
from .plan import bound, bound_table, track, track_table

__all__ = [
    "BOUNDS",
    "CONTROLLERS",
    "MARGIN_SCALE",
    "Polish",
    "STRIDE_SCALE",
    "Settings",
    "Space",
    "Task",
    "Hardening",
    "bound",
    "bound_table",
    "harden",
    "harden_table",
    "ship",
    "steep",
    "steep_table",
    "track",
    "track_table",
    "candidate_params",
    "command",
    "evaluate",
    "frontier",
    "frontier_energy_table",
    "frontier_table",
    "energy_budget",
    "energy_totals",
    "gradient_tune",
    "gradients",
    "perturbations",
    "polish",
    "progress",
    "random_search",
    "record",
    "replay",
    "rounded",
    "score",
    "seed_values",
    "space",
    "stride_control",
    "tail_of",
    "sweep",
    "sweep_figure",
    "sweep_table",
    "values",
]
