"""AcroMonk (DFKI): the robot from its URDF, its ladder, and its TVLQR stride as a scenario.

Every number below is read from ``data/simulation_models/acromonk.urdf`` of
``dfki-ric-underactuated-lab/acromonk`` (commit ea0b53d) unless said otherwise. The robot moves
in the URDF's y-z plane about x axes; a link's frame has its y axis along the link.

* Link 0, ``hook_1`` (the motor's link, holding at the start): mass 1.0419 kg, COM at
  (y, z) = (0.23347, -0.020697) m, ``ixx`` 0.0017085 kg m^2; the elbow (``joint_1``) at
  (0.31401, -0.02) m in its frame.
* Link 1: ``link_2`` (0.49759 kg, COM (0.091773, 3.1856e-5), ``ixx`` 0.00099182) with the fixed
  ``hook_2`` (0.1009 kg at (0.31401, -0.02) + COM (-0.035143, 0.027199), ``ixx`` 0.00014182) and
  ``IMU`` (0.032575 kg at (0.15306, 0.0015645) + its COM turned by ``rpy = (0, pi/2, 0)``, its
  ``izz`` 2.0142e-5 about the x axis), lumped into one rigid body (0.631065 kg, as the repository's
  MuJoCo model).
* A link's length is its hook-to-elbow distance, |(0.31401, -0.02)| = 0.31465 m; its COM is
  projected on that line (the off-line distances, 5.8 mm and 3.9 mm, are left out), its inertia
  taken about the COM with the parallel-axis terms of the lumped parts.
* The hook-to-elbow line is turned by ``atan(0.02 / 0.31401) = 0.0636`` rad backwards from the
  link frame's y axis, so the hardware's shoulder angle (URDF joint coordinates) reads the model's
  theta1 + 0.0636 rad; the elbow angle is the same in both (:data:`URDF_OFFSETS`).
* The URDF gives no friction, no rotor and a transmission ratio of 1; the motor (mjbots qdd100)
  has a 6:1 gearbox (:data:`GEAR_RATIO`, from its data sheet); ``jaxbrach identify`` fits
  friction and the rotor.
* Ladder: bars 0.34 m apart (``stick_1``, ``stick_2`` at y = -0.34, +0.34 m).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from ..control.oscillator import oscillator
from ..control.plan import PlanTracking
from ..io.scenarios import Scenario
from ..physics.robot import Link, Robot, without_friction
from ..physics.world import Ladder, ladder
from ..sim.config import SimConfig
from .logs import tvlqr_trajectory

BAR_SPACING = 0.34  # m, the URDF's stick_1 and stick_2
GEAR_RATIO = 6.0  # the qdd100 servo's gearbox (rotor turns per elbow turn)
TORQUE_LIMIT = 3.0  # N m, AcroMonk's elbow motor as its repository's docs state
ELBOW = np.array([0.31401, -0.02])  # (y, z) of joint_1 in hook_1's frame, and of hook_2 in link_2's
LINK_LENGTH = float(np.hypot(*ELBOW))
LINE_ANGLE = float(math.atan2(-ELBOW[1], ELBOW[0]))  # rad, the hook-to-elbow line behind the frame's y axis
# (shoulder, elbow) offsets (rad): hardware angle = model angle + offset
URDF_OFFSETS = (LINE_ANGLE, 0.0)


def _lumped(parts):
    """Mass, COM (y, z) and inertia about the COM (x axis) of point-mass-with-inertia ``parts``
    ``(mass, (y, z), ixx)`` in one frame."""
    mass = sum(m for m, _, _ in parts)
    com = sum(m * np.asarray(p) for m, p, _ in parts) / mass
    inertia = sum(i + m * float(np.sum((np.asarray(p) - com) ** 2)) for m, p, i in parts)
    return mass, com, inertia


def _along(com, from_end=None):
    """Distance (m) of ``com`` (y, z) along the hook-to-elbow line from the frame's origin, or
    from ``from_end`` (the line's other end) when given."""
    along = float(np.dot(com, ELBOW) / LINK_LENGTH)
    return LINK_LENGTH - along if from_end else along


def urdf_links() -> tuple[Link, Link]:
    """The two links of the URDF (see the module's docstring for every value's source)."""
    m0, c0, i0 = _lumped([(1.0419, (0.23347, -0.020697), 0.0017085)])
    imu_com = np.array([0.15306, 0.0015645]) + np.array([-0.0014434, -0.0071635])  # rpy (0, pi/2, 0): z' = -x
    m1, c1, i1 = _lumped(
        [
            (0.49759, (0.091773, 3.1856e-5), 0.00099182),
            (0.1009, tuple(ELBOW + np.array([-0.035143, 0.027199])), 0.00014182),
            (0.032575, tuple(imu_com), 2.0142e-5),
        ]
    )
    # link 0's COM is measured from its hook (the frame's origin), link 1's from its hook (the far end)
    return (
        Link(mass=m0, inertia=i0, length=LINK_LENGTH, com=_along(c0)),
        Link(mass=m1, inertia=i1, length=LINK_LENGTH, com=_along(c1, from_end=True)),
    )


def acromonk_robot() -> Robot:
    """AcroMonk from its URDF: hook 1 (the motor's link) holding, no friction, no rotor."""
    return without_friction(Robot(links=urdf_links()))


def acromonk_ladder(rungs: int = 8, capture_radius: float = 0.03) -> Ladder:
    """AcroMonk's horizontal ladder: bars every 0.34 m, the robot holding the first;
    ``capture_radius`` (m) is a choice (a hook grasps within 3 cm of a bar)."""
    return ladder(BAR_SPACING, 0.0, rungs=rungs, capture_radius=capture_radius)


def tvlqr_plan(strides: int = 1, samples: int = 200, offsets=URDF_OFFSETS) -> PlanTracking:
    """AcroMonk's BF TVLQR stride (its repository's ``BF_tvlqr.csv``) as a :class:`~jaxbrach.PlanTracking`
    in the model's frame, ``samples`` even samples of its 1.91 s.

    The hardware flies the same trajectory in every stride: in even strides (hook 2 holding) it
    flips the desired elbow angle and the feed-forward torque and keeps the gains on its own
    angles, which in the model's frame (elbow sign flipped) is the gain ``(-K1, K2, -K3, K4)``
    (``robust_forward_brachiation.py``: ``tau = sign u0 - K (x - x_des)``). Angles are shifted by
    the sensor ``offsets`` (shoulder, elbow; rad; hardware = model + offset) into the model's frame.
    """
    traj = tvlqr_trajectory()
    t = traj["time"]
    grid = np.linspace(0.0, t[-1], samples)

    def at(name):
        return np.interp(grid, t, traj[name])

    reference = np.stack(
        [at("shoulder_pos") - offsets[0], at("elbow_pos") - offsets[1], at("shoulder_vel"), at("elbow_vel")],
        axis=-1,
    )
    gain = np.stack([at(k) for k in ("K1", "K2", "K3", "K4")], axis=-1)[:, None, :]
    flip = np.array([-1.0, 1.0, -1.0, 1.0])
    gains = np.stack([gain if k % 2 == 0 else gain * flip for k in range(strides)])
    return PlanTracking(
        duration=jnp.full((strides,), t[-1]),
        torque=jnp.asarray(np.broadcast_to(at("elbow_torque")[None, :, None], (strides, samples, 1))),
        reference=jnp.asarray(np.broadcast_to(reference, (strides,) + reference.shape)),
        gain=jnp.asarray(gains),
    )


def tvlqr_start(offsets=URDF_OFFSETS) -> tuple[np.ndarray, np.ndarray]:
    """``(q, dq)``: the TVLQR trajectory's planned release state in the model's frame."""
    traj = tvlqr_trajectory()
    q = np.array([traj["shoulder_pos"][0] - offsets[0], traj["elbow_pos"][0] - offsets[1]])
    return q, np.array([traj["shoulder_vel"][0], traj["elbow_vel"][0]])


def acromonk_scenario(
    robot: Robot | None = None, strides: int = 1, name: str = "acromonk-tvlqr", offsets=URDF_OFFSETS
) -> Scenario:
    """AcroMonk's TVLQR stride on its ladder from the planned release configuration (from rest: a
    parameter file's start is a configuration; :func:`tvlqr_start` has the planned rates), the
    plan read through the sensor ``offsets``."""
    q, _ = tvlqr_start(offsets)
    return Scenario(
        name=name,
        summary=f"AcroMonk (URDF{'' if robot is None else ', given robot'}), its BF TVLQR stride x{strides} on its 0.34 m ladder",
        seed_result="",
        controller=tvlqr_plan(strides, offsets=offsets),
        oscillator=oscillator(0.0, 0.0, 3.0),
        config=SimConfig(dt=1e-3, duration=2.5 * strides, target_strides=strides),
        q0=(float(q[0]), float(q[1])),
        world=acromonk_ladder(strides + 2),
        u_max=TORQUE_LIMIT,
        robot=acromonk_robot() if robot is None else robot,
        notes="docs/acromonk.md",
    )
