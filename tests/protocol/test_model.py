"""The standard description and the MuJoCo model built from it, against hand computations.

At the zero pose every `origin_rpy` of the standard arm is zero, so every body frame is
aligned with the world and sits at the cumulative sum of the joint origins above it; a body's
centre of mass is its frame plus its link's `origin_xyz`. Gravity torques then follow from
lever arms alone, computed here with numpy straight from the description.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from protocol.description import (
    ARM_JOINTS,
    ArmDescription,
    end_effector_names,
    joint_names,
    link_names,
    standard_end_effector,
    standard_wxai_v0,
)
from protocol.wire import Mode

mujoco = pytest.importorskip("mujoco")

from protocol.model import (  # noqa: E402 - after the importorskip
    FINGER_JOINTS,
    JOINT_NAMES,
    ArmDynamics,
    PlantExtras,
    build_model,
)

GENERIC_Q = np.array([0.3, 0.5, 0.7, 0.2, -0.4, 0.6, 0.01])


@pytest.fixture(scope="module")
def desc() -> ArmDescription:
    return standard_wxai_v0()


@pytest.fixture(scope="module")
def model(desc: ArmDescription) -> mujoco.MjModel:
    return build_model(desc)


@pytest.fixture(scope="module")
def dynamics(desc: ArmDescription) -> ArmDynamics:
    return ArmDynamics(desc)


# --- the description -------------------------------------------------------------------------


def test_standard_description_loads(desc: ArmDescription) -> None:
    assert len(desc.links) == 9
    assert len(desc.joints) == 8
    assert len(desc.joint_limits) == 7
    assert len(desc.joint_characteristics) == 7
    assert len(desc.motor_parameters) == 7
    assert desc.num_joints == 7
    assert link_names() == (
        "base_link",
        "link_1",
        "link_2",
        "link_3",
        "link_4",
        "link_5",
        "link_6",
        "finger_left",
        "finger_right",
    )
    assert joint_names() == (*JOINT_NAMES, *FINGER_JOINTS)
    assert all(not j.is_prismatic for j in desc.joints[:ARM_JOINTS])
    assert all(j.is_prismatic for j in desc.joints[ARM_JOINTS:])
    assert all(link.mass > 0 for link in desc.links)
    assert all(lim.position_min < lim.position_max for lim in desc.joint_limits)
    assert desc.end_effector == standard_end_effector("wxai_v0_follower")
    assert set(end_effector_names()) >= {"wxai_v0_follower", "wxai_v0_leader", "no_gripper"}


def test_standard_description_is_all_zero_rpy(desc: ArmDescription) -> None:
    """The hand computations below rely on it."""
    bodies = [*desc.links, desc.end_effector.palm, desc.end_effector.finger_left]
    assert all(link.origin_rpy == (0.0, 0.0, 0.0) for link in bodies)
    assert all(joint.origin_rpy == (0.0, 0.0, 0.0) for joint in desc.joints)


def test_motor_parameters_match_the_vendor(desc: ArmDescription) -> None:
    trossen_arm = pytest.importorskip("trossen_arm")
    vendor = trossen_arm.StandardMotorParameters.wxai_v0_default
    assert len(vendor) == len(desc.motor_parameters)
    for j, (theirs, ours) in enumerate(zip(vendor, desc.motor_parameters, strict=True)):
        assert {int(m) for m in theirs} == {int(m) for m in Mode}
        for vendor_mode, parameter in theirs.items():
            mine = ours.for_mode(Mode(int(vendor_mode)))
            for loop in ("position", "velocity"):
                v, o = getattr(parameter, loop), getattr(mine, loop)
                assert (v.kp, v.ki, v.kd, v.imax) == (o.kp, o.ki, o.kd, o.imax), (
                    j,
                    vendor_mode,
                    loop,
                )


# --- the model's structure -------------------------------------------------------------------


def test_model_has_the_wire_joints(model: mujoco.MjModel, desc: ArmDescription) -> None:
    names = [model.joint(i).name for i in range(model.njnt)]
    assert names == [*JOINT_NAMES, *FINGER_JOINTS]
    assert model.nq == model.nv == 8
    hinge, slide = mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE
    for j, name in enumerate(JOINT_NAMES):
        joint = model.joint(name)
        assert joint.type[0] == hinge, name
        np.testing.assert_allclose(joint.axis, desc.joints[j].axis[:3], err_msg=name)
        body = model.body(joint.bodyid[0])
        np.testing.assert_allclose(body.pos, desc.joints[j].origin_xyz, err_msg=name)
        np.testing.assert_allclose(body.quat, [1.0, 0.0, 0.0, 0.0], err_msg=name)
        lim = desc.joint_limits[j]
        lo, hi = model.jnt_range[joint.id]
        assert lo <= lim.position_min and hi >= lim.position_max, name
    for k, name in enumerate(FINGER_JOINTS):
        joint = model.joint(name)
        assert joint.type[0] == slide, name
        np.testing.assert_allclose(joint.axis, desc.joints[ARM_JOINTS + k].axis[3:], err_msg=name)
        assert model.body(joint.bodyid[0]).parentid[0] == model.body("link_6").id


def test_right_finger_mirrors_the_left(model: mujoco.MjModel) -> None:
    assert model.neq == 1
    assert model.eq_type[0] == mujoco.mjtEq.mjEQ_JOINT
    right, left = model.joint(FINGER_JOINTS[1]).id, model.joint(FINGER_JOINTS[0]).id
    assert (model.eq_obj1id[0], model.eq_obj2id[0]) == (right, left)
    np.testing.assert_allclose(model.eq_data[0][:5], [0.0, 1.0, 0.0, 0.0, 0.0])
    # Opposite slide axes: the same coordinate moves the fingers apart symmetrically.
    np.testing.assert_allclose(model.joint(right).axis, -model.joint(left).axis)

    data = mujoco.MjData(model)
    data.qpos[left] = 0.03
    data.qpos[right] = 0.01
    mujoco.mj_forward(model, data)
    assert data.efc_pos[0] == pytest.approx(0.01 - 0.03)  # the constraint sees the mismatch


def test_dynamics_keeps_the_fingers_independent(dynamics: ArmDynamics) -> None:
    assert dynamics.model.neq == 0
    assert dynamics.model.nv == 8


def _arm_masses(desc: ArmDescription) -> float:
    ee = desc.end_effector
    arm = sum(link.mass for link in desc.links[:ARM_JOINTS])  # base, links 1–5
    return arm + ee.palm.mass + ee.finger_left.mass + ee.finger_right.mass


def test_total_mass(model: mujoco.MjModel, desc: ArmDescription) -> None:
    assert sum(model.body_mass) == pytest.approx(_arm_masses(desc), rel=1e-12)
    # link 6 of the links list is the description's stock palm, not what the model carries
    assert model.body_mass[model.body("link_6").id] == desc.end_effector.palm.mass


@pytest.mark.parametrize("payload", [0.25, 1.5])
def test_total_mass_with_payload(desc: ArmDescription, payload: float) -> None:
    model = build_model(desc, PlantExtras(payload_kg=payload))
    assert sum(model.body_mass) == pytest.approx(_arm_masses(desc) + payload, rel=1e-12)


@pytest.mark.parametrize("name", ["wxai_v0_leader", "wxai_v0_base"])
def test_total_mass_follows_the_end_effector(desc: ArmDescription, name: str) -> None:
    other = desc.with_end_effector(standard_end_effector(name))
    assert sum(build_model(other).body_mass) == pytest.approx(_arm_masses(other), rel=1e-12)


def test_no_gripper_builds_with_negligible_mass(desc: ArmDescription) -> None:
    bare = desc.with_end_effector(standard_end_effector("no_gripper"))
    model = build_model(bare)
    assert sum(model.body_mass) == pytest.approx(_arm_masses(bare), abs=1e-5)


# --- gravity at the zero pose by hand --------------------------------------------------------


def _zero_pose_bodies(desc: ArmDescription) -> list[tuple[float, np.ndarray, int]]:
    """(mass, CoM in the world, index of the last arm joint above it) for every body.

    The index is -1 for the base, j for link j+1 (the palm is link 6, under joint 5), and 5
    for the fingers. The fingers' frames sit at the finger joints' x and z in the palm and at
    the end effector's finger offset in y (how `protocol.model` places them).
    """
    frames = np.cumsum([j.origin_xyz for j in desc.joints[:ARM_JOINTS]], axis=0)
    ee = desc.end_effector
    arm_links = [*desc.links[1:ARM_JOINTS], ee.palm]
    bodies = [(desc.links[0].mass, np.array(desc.links[0].origin_xyz), -1)]
    bodies += [(link.mass, frames[j] + link.origin_xyz, j) for j, link in enumerate(arm_links)]
    for k, (link, offset) in enumerate(
        ((ee.finger_left, ee.offset_finger_left), (ee.finger_right, ee.offset_finger_right))
    ):
        x, _, z = desc.joints[ARM_JOINTS + k].origin_xyz
        bodies.append((link.mass, frames[-1] + [x, offset, z] + link.origin_xyz, ARM_JOINTS - 1))
    return bodies


def _hand_holding_torque(desc: ArmDescription, joint: int, gravity: np.ndarray) -> float:
    """τ that holds the zero pose against gravity: −Σ_distal a·((c − p) × m g)."""
    frames = np.cumsum([j.origin_xyz for j in desc.joints[:ARM_JOINTS]], axis=0)
    axis = np.array(desc.joints[joint].axis[:3])
    torque = 0.0
    for mass, com, above in _zero_pose_bodies(desc):
        if above >= joint:
            torque += axis @ np.cross(com - frames[joint], mass * gravity)
    return -torque


def test_gravity_torque_of_the_shoulder_by_hand(
    desc: ArmDescription, dynamics: ArmDynamics
) -> None:
    g = np.array(dynamics.model.opt.gravity)
    np.testing.assert_allclose(g, [0.0, 0.0, -9.81])
    assert desc.joints[1].axis[:3] == (0.0, 1.0, 0.0)
    # About +y the lever arm of a vertical force is the x offset: τ_hold = −Σ m |g| Δx.
    shoulder_x = desc.joints[0].origin_xyz[0] + desc.joints[1].origin_xyz[0]
    by_hand = -sum(
        m * 9.81 * (c[0] - shoulder_x) for m, c, above in _zero_pose_bodies(desc) if above >= 1
    )
    assert by_hand == pytest.approx(_hand_holding_torque(desc, 1, g), rel=1e-12)
    assert dynamics.gravity(np.zeros(7))[1] == pytest.approx(by_hand, rel=1e-9, abs=1e-12)


def test_gravity_torque_of_every_arm_joint_by_hand(
    desc: ArmDescription, dynamics: ArmDynamics
) -> None:
    g = np.array(dynamics.model.opt.gravity)
    tau = dynamics.gravity(np.zeros(7))
    by_hand = [_hand_holding_torque(desc, j, g) for j in range(ARM_JOINTS)]
    np.testing.assert_allclose(tau[:ARM_JOINTS], by_hand, rtol=1e-9, atol=1e-12)
    # Vertical axes (base yaw, wrist yaw at zero) carry no gravity load.
    assert tau[0] == pytest.approx(0.0, abs=1e-12)
    assert tau[4] == pytest.approx(0.0, abs=1e-12)
    # Horizontal fingers: gravity does not push along their slides.
    assert tau[6] == pytest.approx(0.0, abs=1e-12)


def test_gravity_holding_sign_is_plus_g(desc: ArmDescription, dynamics: ArmDynamics) -> None:
    """Applying +g(q) as joint torque holds the free plant still (no drift from rest)."""
    model = build_model(desc, PlantExtras(armature=(0.0,) * 7))
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    data = mujoco.MjData(model)
    q = GENERIC_Q
    data.qpos[:7], data.qpos[7] = q, q[6]
    tau = dynamics.gravity(q)
    mujoco.mj_forward(model, data)
    data.qfrc_applied[6:8] = data.qfrc_bias[6:8]  # hold the fingers too: they couple to the arm
    data.qfrc_applied[:6] = tau[:6]
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(data.qacc[:6], 0.0, atol=1e-6)
    data.qfrc_applied[:6] = -tau[:6]
    mujoco.mj_forward(model, data)
    assert np.abs(data.qacc[1:4]).max() > 1.0  # the wrong sign would accelerate the arm


def _with_palm_mass(desc: ArmDescription, mass: float) -> ArmDescription:
    ee = desc.end_effector
    return desc.with_end_effector(
        dataclasses.replace(ee, palm=dataclasses.replace(ee.palm, mass=mass))
    )


@pytest.mark.parametrize("delta", [0.2, -0.3])
def test_palm_mass_changes_gravity_the_right_way(desc: ArmDescription, delta: float) -> None:
    base = ArmDynamics(desc).gravity(np.zeros(7))
    heavier = ArmDynamics(_with_palm_mass(desc, desc.end_effector.palm.mass + delta))
    changed = heavier.gravity(np.zeros(7))
    # Δτ_j = −Δm · a_j · ((c_palm − p_j) × g): the palm's own lever arm, nothing else.
    frames = np.cumsum([j.origin_xyz for j in desc.joints[:ARM_JOINTS]], axis=0)
    palm_com = frames[-1] + desc.end_effector.palm.origin_xyz
    g = np.array(heavier.model.opt.gravity)
    for j in range(ARM_JOINTS):
        axis = np.array(desc.joints[j].axis[:3])
        expected = -delta * axis @ np.cross(palm_com - frames[j], g)
        assert changed[j] - base[j] == pytest.approx(expected, rel=1e-9, abs=1e-12), j
    # The palm hangs in +x beyond the shoulder (axis +y): more palm mass is a more negative
    # holding torque there; beyond the elbow (axis −y) a more positive one.
    assert palm_com[0] > frames[1][0] and palm_com[0] > frames[2][0]
    assert np.sign(changed[1] - base[1]) == -np.sign(delta)
    assert np.sign(changed[2] - base[2]) == np.sign(delta)


def test_payload_adds_gravity_at_the_tool_frame(desc: ArmDescription) -> None:
    payload = 0.5
    base = ArmDynamics(desc).gravity(np.zeros(7))
    loaded = ArmDynamics(desc, PlantExtras(payload_kg=payload))
    changed = loaded.gravity(np.zeros(7))
    frames = np.cumsum([j.origin_xyz for j in desc.joints[:ARM_JOINTS]], axis=0)
    tool = frames[-1] + desc.tool_frame[:3]
    g = np.array(loaded.model.opt.gravity)
    for j in range(ARM_JOINTS):
        axis = np.array(desc.joints[j].axis[:3])
        expected = -payload * axis @ np.cross(tool - frames[j], g)
        assert changed[j] - base[j] == pytest.approx(expected, rel=1e-9, abs=1e-12), j


# --- the mass matrix -------------------------------------------------------------------------


@pytest.mark.parametrize("q", [np.zeros(7), GENERIC_Q], ids=["zero", "generic"])
def test_mass_matrix_is_symmetric_positive_definite(dynamics: ArmDynamics, q: np.ndarray) -> None:
    mass = dynamics.mass_matrix(q)
    assert mass.shape == (7, 7)
    np.testing.assert_allclose(mass, mass.T, rtol=0, atol=1e-12)
    assert np.linalg.eigvalsh(mass).min() > 0.0
    np.linalg.cholesky(mass)


def test_mass_matrix_couples_the_arm_joints_at_a_generic_pose(dynamics: ArmDynamics) -> None:
    arm = dynamics.mass_matrix(GENERIC_Q)[:ARM_JOINTS, :ARM_JOINTS]
    off_diagonal = arm[~np.eye(ARM_JOINTS, dtype=bool)]
    assert np.all(np.abs(off_diagonal) > 1e-6), arm


def test_mass_matrix_folds_both_fingers_into_the_gripper(
    desc: ArmDescription, dynamics: ArmDynamics
) -> None:
    mass = dynamics.mass_matrix(GENERIC_Q)
    fingers = desc.end_effector.finger_left.mass + desc.end_effector.finger_right.mass
    assert mass[6, 6] == pytest.approx(fingers, rel=1e-9)


def test_inverse_dynamics_is_mass_matrix_times_acceleration_plus_gravity(
    dynamics: ArmDynamics,
) -> None:
    qdd = np.array([0.5, -1.0, 2.0, 0.3, -0.7, 1.1, 0.2])
    tau = dynamics.inverse_dynamics(GENERIC_Q, np.zeros(7), qdd)
    expected = dynamics.mass_matrix(GENERIC_Q) @ qdd + dynamics.gravity(GENERIC_Q)
    np.testing.assert_allclose(tau, expected, rtol=1e-9, atol=1e-9)


def test_description_inertia_reaches_the_model(model: mujoco.MjModel, desc: ArmDescription) -> None:
    """Principal moments of each body equal those of its link's inertia tensor."""
    for name, link in [
        ("base_link", desc.links[0]),
        ("link_2", desc.links[2]),
        ("link_6", desc.end_effector.palm),
    ]:
        body = model.body(name)
        tensor = np.array(link.inertia).reshape(3, 3)
        np.testing.assert_allclose(
            np.sort(body.inertia), np.sort(np.linalg.eigvalsh(tensor)), rtol=1e-6, err_msg=name
        )
        np.testing.assert_allclose(body.ipos, link.origin_xyz, atol=1e-12, err_msg=name)
