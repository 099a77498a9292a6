"""Plans: the law-free bound (``python -m tuning bound``) and their tracking by a time-varying LQR
(``python -m tuning track``).

* :func:`bound`: the steepest slope at which *any* torque history within the motor limits climbs a
  parameter file's strides (multiple shooting, Levenberg-Marquardt, a slope walk; with tails hung
  from the two-link plan); :func:`bound_table` its report as Markdown;
* :func:`track`: hybrid TVLQR gains along a solved plan, written as a parameter file of the
  ``plan`` controller (:class:`jaxbrach.PlanTracking`) and replayed.
"""

from .law_free import bound
from .law_free import table as bound_table
from .problem import Margins, Plan, Problem
from .tvlqr import table as track_table
from .tvlqr import track
from .walk import problem_of, save_plan

__all__ = ["Margins", "Plan", "Problem", "bound", "bound_table", "problem_of", "save_plan", "track", "track_table"]
