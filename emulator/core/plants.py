"""The physics behind the controller, two of them behind one small interface.

A plant holds the true joint state (physical coordinates, before any encoder offset or fault)
and advances it under applied joint efforts. It never reads a clock: `step(effort, dt)`.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from protocol.description import ArmDescription
from protocol.model import FINGER_JOINTS, JOINT_NAMES, ArmDynamics, PlantExtras, build_model

from .cascade import compiled

NUM_JOINTS = 7


class Plant(Protocol):
    """Seven wire joints: six arm joints then the gripper (m, N)."""

    kind: str
    """The `--plant` name it was built for (the lab's status reports it)."""
    q: np.ndarray
    qd: np.ndarray
    external: np.ndarray
    """An effort from outside the controller (the lab's disturbance), added to every step."""

    def step(self, effort: np.ndarray, dt: float) -> None:
        """Hold `effort` (Nm, N) constant for `dt` seconds."""

    def reset(self, q0: np.ndarray | None = None) -> None: ...

    def gravity_truth(self) -> np.ndarray:
        """The true gravity torques at the current pose (ground truth for the lab channel)."""

    def pin(self, joints: list[int], q: np.ndarray) -> None:
        """Hold `joints` at `q` with zero velocity (a seized joint)."""


class DoubleIntegratorPlant:
    """Each joint a unit inertia: effort is acceleration (rad/s²), integrated exactly (ZOH).

    This is the lesson's plant; at 100 Hz it gives A = [[1, .01], [0, 1]], B = [5e-5, .01].
    """

    kind = "double-integrator"

    def __init__(self, q0: np.ndarray | None = None) -> None:
        self.q = np.zeros(NUM_JOINTS)
        self.qd = np.zeros(NUM_JOINTS)
        self.external = np.zeros(NUM_JOINTS)
        self.reset(q0)
        zero = np.zeros(NUM_JOINTS)  # compiled (or loaded from numba's cache) now, not mid-loop
        _integrate(zero, zero.copy(), zero, zero, 0.0)

    def reset(self, q0: np.ndarray | None = None) -> None:
        self.q[:] = 0.0 if q0 is None else q0
        self.qd[:] = 0.0
        self.external[:] = 0.0

    def step(self, effort: np.ndarray, dt: float) -> None:
        _integrate(self.q, self.qd, effort, self.external, dt)

    def gravity_truth(self) -> np.ndarray:
        return np.zeros(NUM_JOINTS)

    def pin(self, joints: list[int], q: np.ndarray) -> None:
        self.q[joints] = q
        self.qd[joints] = 0.0


@compiled
def _integrate(q: np.ndarray, qd: np.ndarray, effort: np.ndarray, external: np.ndarray,
               dt: float) -> None:  # fmt: skip
    """The double integrator's exact step under a constant acceleration (a compiled loop:
    as numpy it was seven calls, 5 µs a step)."""
    for j in range(q.shape[0]):
        a = effort[j] + external[j]
        q[j] += qd[j] * dt + 0.5 * a * dt * dt
        qd[j] += a * dt


class Dynamics(Protocol):
    """The firmware's belief about the arm: inverse dynamics at the measured state."""

    def inverse_dynamics(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray: ...


class UnitInertia:
    """The double integrator's dynamics, as its firmware knows it: τ = q̈ (no gravity, no
    coupling)."""

    def inverse_dynamics(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        return np.array(qdd, dtype=float)


@compiled
def _spread(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, qpos: np.ndarray,
            qvel: np.ndarray, qacc: np.ndarray) -> None:  # fmt: skip
    """The wire's seven joints into MuJoCo's eight coordinates, the right finger mirroring the
    left (as three numpy slices and items it cost 4 µs a tick)."""
    for j in range(7):
        qpos[j], qvel[j], qacc[j] = q[j], qd[j], qdd[j]
    qpos[7], qvel[7], qacc[7] = q[6], qd[6], qdd[6]


class FirmwareDynamics(ArmDynamics):
    """The controller's model of the arm (`ArmDynamics`), its state loaded by a compiled loop."""

    def __init__(self, description: ArmDescription, extras: PlantExtras | None = None) -> None:
        super().__init__(description, extras)
        zero = np.zeros(NUM_JOINTS)
        self._load(zero, zero, zero)  # compiled now, not on the loop's first tick

    def _load(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> None:
        _spread(q, qd, qdd, *self._state)


@compiled
def _drive_joints(dof: np.ndarray, c0: np.ndarray, c1: np.ndarray, effort: np.ndarray,
                  external: np.ndarray, bias: np.ndarray, frictionloss: np.ndarray,
                  applied: np.ndarray) -> None:  # fmt: skip
    """Each wire joint's dry friction from its load and its applied effort, into MuJoCo's
    arrays (a loop compiled by numba: seven numpy calls on arrays of seven cost more)."""
    for j in range(dof.shape[0]):
        a = dof[j]
        frictionloss[a] = c0[j] + c1[j] * abs(bias[a])
        applied[a] = effort[j] + external[j]


@compiled
def _read_joints(qadr: np.ndarray, dof: np.ndarray, qpos: np.ndarray, qvel: np.ndarray,
                 q: np.ndarray, qd: np.ndarray) -> None:  # fmt: skip
    for j in range(qadr.shape[0]):
        q[j] = qpos[qadr[j]]
        qd[j] = qvel[dof[j]]


class MujocoPlant:
    """The 6-DOF arm and gripper in MuJoCo, with armature, joint friction and a payload.

    Built from the description the controller currently holds (`rebuild` keeps the state), so
    writing links, joints or an end effector over the wire changes the physics too.
    """

    kind = "wxai"

    def __init__(
        self,
        description: ArmDescription,
        extras: PlantExtras,
        q0: np.ndarray | None = None,
        coulomb_coef: np.ndarray | None = None,
    ) -> None:
        import mujoco

        self._mujoco = mujoco
        self.extras = extras
        self._c0 = np.maximum(np.asarray(extras.frictionloss, dtype=float), 0.0)
        self._c1 = np.zeros(NUM_JOINTS) if coulomb_coef is None else np.asarray(coulomb_coef)
        self.q = np.zeros(NUM_JOINTS)
        self.qd = np.zeros(NUM_JOINTS)
        self.external = np.zeros(NUM_JOINTS)
        self._build(description)
        self.reset(q0)  # which compiles `_read_joints`; `_drive_joints` on scratch arrays:
        nv, zero = self.model.nv, np.zeros(NUM_JOINTS)
        _drive_joints(self._dadr, zero, zero, zero, zero, *np.zeros((3, nv)))

    def _build(self, description: ArmDescription) -> None:
        mujoco = self._mujoco
        self.description = description
        self.model = build_model(description, self.extras)
        self.data = mujoco.MjData(self.model)
        names = (*JOINT_NAMES, FINGER_JOINTS[0])
        self._qadr = np.array([self.model.joint(n).qposadr[0] for n in names], dtype=np.intp)
        self._dadr = np.array([self.model.joint(n).dofadr[0] for n in names], dtype=np.intp)
        # MuJoCo's arrays are views of its model and data: taken once, not per step.
        d = self.data
        self._views = (d.qfrc_bias, self.model.dof_frictionloss, d.qfrc_applied)
        self._state = (d.qpos, d.qvel)
        self._timestep = float(self.model.opt.timestep)
        right = self.model.joint(FINGER_JOINTS[1])
        self._right_q, self._right_d = right.qposadr[0], right.dofadr[0]

    def rebuild(self, description: ArmDescription, extras: PlantExtras | None = None) -> None:
        """A new body (links, end effector or payload) under the same joint state."""
        q, qd = self.q.copy(), self.qd.copy()
        if extras is not None:
            self.extras = extras
        self._build(description)
        self._load(q, qd)

    def _load(self, q: np.ndarray, qd: np.ndarray) -> None:
        d = self.data
        d.qpos[self._qadr] = q
        d.qpos[self._right_q] = q[6]
        d.qvel[self._dadr] = qd
        d.qvel[self._right_d] = qd[6]
        self._mujoco.mj_forward(self.model, d)
        self._read()

    def _read(self) -> None:
        _read_joints(self._qadr, self._dadr, *self._state, self.q, self.qd)

    def reset(self, q0: np.ndarray | None = None) -> None:
        self._mujoco.mj_resetData(self.model, self.data)
        self.external[:] = 0.0
        self._load(np.zeros(NUM_JOINTS) if q0 is None else q0, np.zeros(NUM_JOINTS))

    def step(self, effort: np.ndarray, dt: float) -> None:
        # The vendor's friction model made physical: dry friction grows with the joint's load
        # (here its gravity and Coriolis torque), so the firmware's compensation meets the
        # friction it was calibrated against.
        _drive_joints(self._dadr, self._c0, self._c1, effort, self.external, *self._views)
        mj_step, model, d = self._mujoco.mj_step, self.model, self.data
        for _ in range(max(1, round(dt / self._timestep))):
            mj_step(model, d)
        self._read()

    def pin(self, joints: list[int], q: np.ndarray) -> None:
        qpos, qvel = self.data.qpos, self.data.qvel
        for j, value in zip(joints, q, strict=True):
            qpos[self._qadr[j]] = value
            qvel[self._dadr[j]] = 0.0
            if j == 6:  # the right finger mirrors the left
                qpos[self._right_q] = value
                qvel[self._right_d] = 0.0
        self._read()

    def gravity_truth(self) -> np.ndarray:
        # qfrc_bias at zero velocity is gravity; the state's velocity is restored after.
        d = self.data
        saved = d.qvel.copy()
        d.qvel[:] = 0.0
        self._mujoco.mj_rne(self.model, d, 0, out := np.zeros(self.model.nv))
        d.qvel[:] = saved
        g = out[self._dadr].copy()
        g[6] += out[self._right_d]
        return g
