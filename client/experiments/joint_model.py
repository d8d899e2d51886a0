"""The lesson's double integrator on one joint of the arm, and the linear model of that joint.

`sweep --arm-joint J` drives joint J in external_effort mode (the firmware cancels its own
model's gravity, Coriolis and friction), the other joints held in position mode at the start
pose, and sends the lesson's command u (rad/s²) as the torque τ = M_jj(q*)·u, M from the
description the controller reports (plus the drives' armature, `client.arm.model`). If that
cancellation and M_jj were exact, and the held joints perfectly rigid, the joint would be the
lesson's plant. What is left is measured, each as its own figure:

* **the firmware tick** — a command reaches the drives at the next firmware tick, not at the
  host's sample instant: the model below holds u_{k−1} for the first τ of each host period
  (τ = one 2 ms tick in realtime; none in lockstep, where host and firmware ticks coincide),
  which is what its predicted settling time and critical delay include;
* **friction left over** — the plant's friction minus the firmware's compensation, which is
  zero at rest (it follows the sign of q̇): the joint stops anywhere inside a dead band
  |e| < F/(k_p·M_jj), F the controller's calibrated constant friction term (the model's
  figure); measured, the mean |error| over the end of the step. Settling is therefore
  timed about where the joint comes to rest, as for the arm experiments;
* **coupling** — the held joints give a little under the reaction torques: the largest
  deviation of any other arm joint from its hold during the step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from protocol.description import ArmDescription

from ..arm.model import ArmModel
from ..arm.model import N as NJ
from ..control import settling_time, spectral_radius
from ..loop import Trace

FIRMWARE_TICK_S = 0.002
"""The controller's 500 Hz loop: the command latched at the tick after it arrives."""
DEFAULT_START_POSE = (0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0)
"""Shoulder and elbow 1 rad (the arm's hover, clear of its stops), wrist neutral, gripper shut."""
FRICTION_WINDOW_S = 0.5
ARM_JOINT_STEP = 0.08
"""The step on an arm joint (rad): the lesson's gentlest gain (k_p = 38.2) must break the base
yaw's stiction at once, k_p·step·M_00 > F (0.39 > 0.27 N·m on the standard arm; the lesson's
0.05 rad gives 0.25, and the joint would not move at all)."""
JOINT_NAMES = ("base yaw", "shoulder", "elbow", "wrist 1", "wrist 2", "wrist 3")


def inertia(description: ArmDescription, pose: np.ndarray, joint: int, payload_kg: float) -> float:
    """M_jj(q*) of the model built from the controller's description (kg·m²)."""
    return float(ArmModel(description, payload_kg).mass_matrix(pose[:NJ])[joint, joint])


def tick_plant(dt: float, tick_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x_{k+1} = A x_k + B0 u_k + B1 u_{k−1}: the double integrator when u_k takes effect
    `tick_s` after the sample and u_{k−1} is held until then (B0 + B1 is the ZOH's B)."""
    late = dt - tick_s
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B0 = np.array([late**2 / 2, late])
    B1 = np.array([tick_s**2 / 2 + late * tick_s, tick_s])
    return A, B0, B1


def closed_loop(K: np.ndarray, dt: float, tick_s: float, d: int) -> np.ndarray:
    """z = (x, u_{k−d−1} … u_{k−1}) under u_k = −K x_k, each command d host ticks late."""
    A, B0, B1 = tick_plant(dt, tick_s)
    k = np.asarray(K, dtype=float).ravel()[:2]
    n = 2 + d + 1
    M = np.zeros((n, n))
    M[:2, :2] = A
    if d == 0:
        M[:2, :2] -= np.outer(B0, k)
    else:
        M[:2, 3] += B0  # u_{k−d} is the buffer's second entry
    M[:2, 2] += B1  # u_{k−d−1}, its first
    for i in range(d):
        M[2 + i, 3 + i] = 1.0
    M[n - 1, :2] = -k
    return M


def predicted(
    K: np.ndarray, dt: float, tick_s: float, step: float, seconds: float, max_ticks: int = 60
) -> dict[str, Any]:
    """What the linear model predicts: 1 % settling and peak command of the step, and the
    critical delay (the first whole-tick command delay whose loop has ρ ≥ 1)."""
    M = closed_loop(K, dt, tick_s, 0)
    steps = round(seconds / dt)
    z = np.zeros(M.shape[0])
    z[0] = -step
    q, u = np.empty(steps), np.empty(steps)
    for i in range(steps):
        q[i], u[i] = z[0], -float(np.asarray(K).ravel()[:2] @ z[:2])
        z = M @ z
    critical = next(
        (d for d in range(max_ticks + 1) if spectral_radius(closed_loop(K, dt, tick_s, d)) >= 1),
        None,
    )
    return {
        "tick_ms": tick_s * 1e3,
        "settle_s": settling_time(dt * np.arange(steps), q, abs(step)),
        "peak_u": float(np.abs(u).max()),
        "critical_delay_ms": None if critical is None else critical * dt * 1e3,
    }


def leftovers(trace: Trace, joint: int, hold: np.ndarray, reference: float) -> dict[str, float]:
    """Friction left over (mean |e| at the end) and coupling (other joints' largest give)."""
    a = trace.arrays()
    t, q = a["t"], a["q"]
    end = t >= t[-1] - FRICTION_WINDOW_S
    others = [j for j in range(NJ) if j != joint]
    give = np.abs(q[:, others] - hold[others]).max(axis=0)
    return {
        "friction_left_mrad": 1e3 * float(np.abs(q[end, joint] - reference).mean()),
        "coupling_mrad": 1e3 * float(give.max()),
        "coupling_joint": int(others[int(np.argmax(give))]),
    }


@dataclass(frozen=True)
class ArmJoint:
    """One arm joint as the lesson's plant: which joint, where the others are held, M_jj."""

    joint: int
    pose: np.ndarray
    inertia: float
    stiction_nm: float = 0.0
    """The controller's calibrated constant friction term: at rest the firmware's friction
    compensation is zero (it follows the sign of q̇), so this much torque holds the joint."""

    def as_dict(self) -> dict[str, Any]:
        return {
            "joint": self.joint,
            "name": JOINT_NAMES[self.joint],
            "start_pose": self.pose.tolist(),
            "inertia_kg_m2": self.inertia,
            "stiction_nm": self.stiction_nm,
            "mode": "external_effort (τ = M_jj·u), the other joints held in position mode",
        }
