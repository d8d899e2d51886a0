"""Build a MuJoCo model of the arm from *any* description the controller holds.

The emulator's plant and the client's linearisation both come from `build_spec`, so a link,
joint or end effector written over the wire changes both the same way. The tree follows the
vendor's URDF convention: base_link is fixed to the world; joint i (origin in its parent
link's frame, screw axis = angular xyz then linear xyz) carries link i+1; links 6 is the palm,
which the end effector replaces, with the two prismatic finger joints under it. The wire's
gripper joint is the left carriage; the right one mirrors it (an equality constraint in the
plant, a summed coordinate in the controller's dynamics).

MuJoCo is imported lazily so `protocol` stays importable without it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .description import ARM_JOINTS, ArmDescription
from .wire import EndEffector, Joint, Link

if TYPE_CHECKING:
    import mujoco

GRIPPER_TRAVEL_M = 0.04
BODY_NAMES = ("base_link", "link_1", "link_2", "link_3", "link_4", "link_5", "link_6")
JOINT_NAMES = ("joint_0", "joint_1", "joint_2", "joint_3", "joint_4", "joint_5")
FINGER_JOINTS = ("finger_left_joint", "finger_right_joint")
MIN_MASS = 1e-6
"""MuJoCo needs mass on every moving body; a 'no_gripper' finger of 0 kg gets this much."""


@dataclass(frozen=True)
class PlantExtras:
    """What the emulated hardware has and the controller's description does not."""

    payload_kg: float = 0.0
    armature: Sequence[float] = (0.02, 0.02, 0.02, 0.004, 0.004, 0.004, 0.0)
    """Reflected rotor inertia per wire joint (kg·m², or kg for the gripper)."""
    damping: Sequence[float] = (0.0,) * 7
    frictionloss: Sequence[float] = (0.0,) * 7
    timestep_s: float = 0.0005
    range_margin: Sequence[float] = (0.1, 0.02, 0.02, 0.2, 0.2, 0.2)
    """Mechanical stops beyond the soft position limits (rad), inside limit + tolerance, so a
    joint resting on its stop in idle (the shoulder and elbow at boot) is still within limits."""


def rpy_to_quat(rpy: Sequence[float]) -> list[float]:
    """URDF roll-pitch-yaw (fixed axes x, y, z) to a MuJoCo (w, x, y, z) quaternion."""
    r, p, y = (0.5 * float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


def _set_inertial(body: mujoco.MjsBody, link: Link, extra_mass: float = 0.0) -> None:
    i = link.inertia
    body.explicitinertial = True
    body.mass = max(link.mass + extra_mass, MIN_MASS)
    body.ipos = list(link.origin_xyz)
    body.iquat = rpy_to_quat(link.origin_rpy)
    inertia = [i[0], i[4], i[8], i[1], i[2], i[5]]
    if link.mass <= 0.0:
        inertia = [MIN_MASS * 1e-3] * 3 + [0.0] * 3
    body.fullinertia = inertia


def _add_joint(body: mujoco.MjsBody, name: str, joint: Joint, lo: float, hi: float) -> None:
    import mujoco

    prismatic = joint.is_prismatic
    body.add_joint(
        name=name,
        type=mujoco.mjtJoint.mjJNT_SLIDE if prismatic else mujoco.mjtJoint.mjJNT_HINGE,
        axis=list(joint.axis[3:] if prismatic else joint.axis[:3]),
        range=[lo, hi],
        limited=mujoco.mjtLimited.mjLIMITED_TRUE,
    )


def build_spec(
    description: ArmDescription,
    extras: PlantExtras | None = None,
    *,
    mirror_gripper: bool = True,
) -> mujoco.MjSpec:
    """The arm as an `MjSpec`: 6 hinges and 2 finger slides, no geometry, no contacts.

    With `mirror_gripper` (the plant) the right finger follows the left through an equality
    constraint; without it (the controller's inverse dynamics) the fingers are independent
    coordinates whose efforts the caller sums.
    """
    import mujoco

    extras = extras or PlantExtras()
    links, joints, ee = description.links, description.joints, description.end_effector
    if len(links) < 7 or len(joints) < 8:
        raise ValueError(f"need 9 links and 8 joints, got {len(links)} and {len(joints)}")
    spec = mujoco.MjSpec()
    spec.modelname = "wxai_v0"
    spec.option.timestep = extras.timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.compiler.balanceinertia = True
    spec.compiler.degree = False  # ranges below are radians

    parent = spec.worldbody.add_body(name=BODY_NAMES[0])
    _set_inertial(parent, links[0])
    for j in range(ARM_JOINTS):
        frame = joints[j]
        body = parent.add_body(
            name=BODY_NAMES[j + 1], pos=list(frame.origin_xyz), quat=rpy_to_quat(frame.origin_rpy)
        )
        limit = description.joint_limits[j]
        margin = extras.range_margin[j]
        _add_joint(
            body, JOINT_NAMES[j], frame, limit.position_min - margin, limit.position_max + margin
        )
        _set_inertial(body, ee.palm if j == ARM_JOINTS - 1 else links[j + 1])
        parent = body
    palm = parent
    if extras.payload_kg > 0.0:
        tool = list(description.tool_frame[:3]) or [0.0, 0.0, 0.0]
        payload = palm.add_body(name="payload", pos=tool)
        payload.explicitinertial = True
        payload.mass = extras.payload_kg
        payload.ipos = [0.0, 0.0, 0.0]  # a point mass at the tool frame (unset ipos means pos)
        payload.iquat = [1.0, 0.0, 0.0, 0.0]
        payload.fullinertia = [1e-6, 1e-6, 1e-6, 0.0, 0.0, 0.0]
    _add_fingers(palm, joints, ee)

    for j, name in enumerate((*JOINT_NAMES, FINGER_JOINTS[0])):
        joint = spec.joint(name)
        joint.armature = float(extras.armature[j])
        joint.damping = [float(extras.damping[j]), 0.0, 0.0]  # linear term of the polynomial
        joint.frictionloss = float(extras.frictionloss[j])
        # Stiff dry friction: MuJoCo's default soft friction lets a joint creep under any load.
        joint.solref_friction = [2 * extras.timestep_s, 1.0]
        joint.solimp_friction = [0.99, 0.999, 0.001, 0.5, 2.0]
    right = spec.joint(FINGER_JOINTS[1])
    right.armature = float(extras.armature[6])
    if mirror_gripper:
        spec.add_equality(
            type=mujoco.mjtEq.mjEQ_JOINT,
            name1=FINGER_JOINTS[1],
            name2=FINGER_JOINTS[0],
            data=[0.0, 1.0, 0.0, 0.0, 0.0] + [0.0] * 7,
        )
    return spec


def _add_fingers(palm: mujoco.MjsBody, joints: Sequence[Joint], ee: EndEffector) -> None:
    """Finger frames sit where the end effector's offsets say (closed-finger carriage centres)."""
    for k, (link, offset) in enumerate(
        ((ee.finger_left, ee.offset_finger_left), (ee.finger_right, ee.offset_finger_right))
    ):
        frame = joints[ARM_JOINTS + k]
        x, _, z = frame.origin_xyz
        finger = palm.add_body(
            name=("finger_left", "finger_right")[k],
            pos=[x, offset, z],
            quat=rpy_to_quat(frame.origin_rpy),
        )
        _add_joint(finger, FINGER_JOINTS[k], frame, 0.0, GRIPPER_TRAVEL_M)
        _set_inertial(finger, link)


def build_model(
    description: ArmDescription, extras: PlantExtras | None = None, *, mirror_gripper: bool = True
) -> mujoco.MjModel:
    return build_spec(description, extras, mirror_gripper=mirror_gripper).compile()


class ArmDynamics:
    """The controller's rigid-body model over the 7 wire joints: M(q), g(q), inverse dynamics.

    Built without payload, armature or friction: it is what the firmware *believes*.
    """

    def __init__(self, description: ArmDescription, extras: PlantExtras | None = None) -> None:
        import mujoco

        no_drive = PlantExtras(
            payload_kg=(extras.payload_kg if extras else 0.0),
            armature=(0.0,) * 7,
            timestep_s=0.002,
        )
        self._mujoco = mujoco
        spec = build_spec(description, no_drive, mirror_gripper=False)
        # Limits are the plant's business: the firmware's dynamics is the free tree.
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.dof = [self.model.joint(n).dofadr[0] for n in (*JOINT_NAMES, *FINGER_JOINTS)]
        d = self.data
        # Views of MuJoCo's state, taken once: the firmware asks for τ every tick.
        self._state = (d.qpos, d.qvel, d.qacc)
        self._tau = d.qfrc_inverse

    def _load(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> None:
        for view, x in zip(self._state, (q, qd, qdd), strict=True):
            view[:7] = x
            view[7] = x[6]  # the right finger mirrors the left

    def inverse_dynamics(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """τ = M(q) q̈ + C(q, q̇) q̇ + g(q), the gripper's two fingers summed into joint 6."""
        self._load(q, qd, qdd)
        self._mujoco.mj_inverse(self.model, self.data)
        tau = self._tau[:7].copy()
        tau[6] += self._tau[7]
        return tau

    def gravity(self, q: np.ndarray) -> np.ndarray:
        zero = np.zeros(7)
        return self.inverse_dynamics(q, zero, zero)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q) over the 7 wire joints (the finger coordinates folded into joint 6)."""
        zero = np.zeros(7)
        self._load(q, zero, zero)
        self._mujoco.mj_forward(self.model, self.data)
        full = np.zeros((self.model.nv, self.model.nv))
        self._mujoco.mj_fullM(self.model, self.data, full)
        fold = np.zeros((self.model.nv, 7))
        fold[:7, :7] = np.eye(7)
        fold[7, 6] = 1.0
        return fold.T @ full @ fold
