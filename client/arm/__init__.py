"""The coupled 6-joint arm: its model from the controller's description, linearisations,
and the controllers (6×12 LQR, six PD loops, time-varying LQR, the vendor's loop).

Modules
-------
model        read_description, ArmModel (M, b, g, ID, linearise), Linearisation, hover_ab
design       Tolerances (Bryson per joint), hover_design → Design (lqr, pd Gains),
             tvlqr_schedule → Schedule, off_diagonal, coupling_ratio
trajectory   Trajectory.quintic, Hold
controllers  StateFeedback, VendorPosition, step_disturbance, trajectory_feedforward, …
metrics      ArmRun, figures, settling_time
mpc          hover_mpc, StateMpc: MPC on the 12-state model within the controller's limits
viz          Chain (forward kinematics), ArmFigures, ArmTraceSink (rerun, the arm in 3D)
meshes       MeshArm: the model's MJCF in the link meshes (rerun.mjcf), mesh_folder
demo         `python -m client.arm.demo`: the four experiments against a realtime emulator
"""

from .design import (
    Design,
    Gain,
    Schedule,
    Tolerances,
    coupling_ratio,
    hover_design,
    lqr_gain,
    off_diagonal,
    pd_gain,
    tvlqr_schedule,
)
from .model import ArmModel, Linearisation, hover_ab, read_description
from .trajectory import Hold, Trajectory

__all__ = [
    "ArmModel",
    "Design",
    "Gain",
    "Hold",
    "Linearisation",
    "Schedule",
    "Tolerances",
    "Trajectory",
    "coupling_ratio",
    "hover_ab",
    "hover_design",
    "lqr_gain",
    "off_diagonal",
    "pd_gain",
    "read_description",
    "tvlqr_schedule",
]
