"""The client's model of the arm, built from the controller's own description, and its
linearisation about a hover or along a trajectory.

The rigid-body tree comes from `protocol.model.build_spec` — the same builder the emulator's
plant and the firmware's inverse dynamics use — fed with the links, joints and end effector
read over the wire, plus what the description does not carry:

* a payload estimate at the tool frame (the client is *told* it; the controller never is);
* the drives' reflected rotor inertia (armature), `PlantExtras`' default
  (0.02 kg·m² on joints 0–2, 0.004 on 3–5). The vendor publishes no figure; on the wrist the
  armature is most of the joint's inertia, so a real arm would need it identified.

Friction and viscous damping are left out of the linear model: the loop treats them as
disturbances. The controller's calibrated friction model (its joint characteristics, read over
the wire) is offered as a feed-forward along a reference velocity (`friction`): while a joint
moves the sign of its friction is known, at rest it is not — stiction stays a disturbance.

The gripper is *held*: its joint is locked by the drive's position loop, so the fingers'
accelerations are zero and the arm's dynamics over x = (q, q̇) ∈ R¹² is

    M(q) q̈ + b(q, q̇) = τ,        b = C(q, q̇) q̇ + g(q),

with M the 6×6 arm block of MuJoCo's full mass matrix (the fingers' masses ride along, their
coordinates do not) and b the arm part of MuJoCo's bias force.

Two input conventions, one per firmware mode the client can drive torque in:

* **effort** — the raw torque. u = τ; the client cancels gravity itself with the feed-forward
  τ* = g(q*) (plus M q̈ + C q̇ along a trajectory), so A carries −M⁻¹ ∂g/∂q.
* **external_effort** — the firmware adds its own compensation comp(q, q̇) = C_c(q, q̇) q̇ + g_c(q)
  (+ its friction model) at the *measured* state every tick, from the model it holds: the
  description without payload (and without armature, which neither term depends on). So
  u = τ − b_c(q, q̇): the controller cancels its own gravity *and its gradient*, and what is left
  in A is −M⁻¹ ∂(g − g_c)/∂q — the payload's gravity gradient, zero when the payload is.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from protocol.description import ARM_JOINTS, ArmDescription, standard_wxai_v0
from protocol.model import FINGER_JOINTS, JOINT_NAMES, ArmDynamics, PlantExtras, build_spec
from protocol.wire import ConfigurationAddress

from ..control import c2d_zoh, is_controllable
from ..control._validation import FloatArray

if TYPE_CHECKING:
    from ..driver import ArmDriver

N = ARM_JOINTS
"""Arm joints in the model (the gripper is held)."""
NX = 2 * N
InputMode = Literal["effort", "external_effort"]
DEFAULT_ARMATURE = tuple(PlantExtras().armature)
FD_STEP = 1e-6
"""Central-difference step for the Jacobians (rad, rad/s, N·m): the dynamics are smooth
(no contacts, constraints disabled), so the truncation error is O(h²) ≈ 1e-12 and round-off
dominates at ≈ 1e-10 relative."""


async def read_description(
    driver: ArmDriver, tool_frame: Sequence[float] | None = None
) -> ArmDescription:
    """The controller's description, read over the configuration channel.

    Links, joints, end effector, limits, joint characteristics and motor parameters come from
    the controller (addresses 12, 13, 9, 10, 6, 11). The tool frame is driver-side (the vendor's
    `t_flange_tool`, not on the wire): the standard follower's unless given.
    """
    A = ConfigurationAddress
    standard = standard_wxai_v0()
    return ArmDescription(
        links=tuple(await driver.get(A.LINKS)),
        joints=tuple(await driver.get(A.JOINTS)),
        end_effector=await driver.get(A.END_EFFECTOR),
        tool_frame=tuple(tool_frame) if tool_frame is not None else standard.tool_frame,
        joint_limits=tuple(await driver.get(A.JOINT_LIMITS)),
        joint_characteristics=tuple(await driver.get(A.JOINT_CHARACTERISTICS)),
        motor_parameters=tuple(await driver.get(A.MOTOR_PARAMETERS)),
    )


@dataclass(frozen=True)
class Linearisation:
    """ẋ ≈ A δx + B δu about (x*, u*), continuous time, x = (q, q̇), u the mode's input."""

    A: FloatArray
    B: FloatArray
    q: FloatArray
    qd: FloatArray
    u: FloatArray
    """The nominal input u* (for effort: τ* = M q̈* + b(q*, q̇*); external_effort: τ* − b_c)."""
    mode: InputMode
    payload_kg: float

    def discretise(self, dt: float) -> tuple[FloatArray, FloatArray]:
        """Exact ZOH at the host period: Ad = e^{A dt}, Bd = ∫₀^dt e^{A s} ds B (`c2d_zoh`)."""
        return c2d_zoh(self.A, self.B, dt)

    @property
    def controllable(self) -> bool:
        """Kalman rank test on (A, B): rank [B, AB, …, A¹¹B] = 12."""
        return is_controllable(self.A, self.B)

    @property
    def x(self) -> FloatArray:
        return np.concatenate([self.q, self.qd])

    def as_dict(self) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "payload_kg": self.payload_kg,
            "q": self.q.tolist(),
            "u": self.u.tolist(),
            "controllable": self.controllable,
        }


def hover_ab(M: FloatArray, G: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The structure of the hover linearisation: at q̇* = 0 with u* = g(q*),

        A = [[0, I], [−M⁻¹ G, 0]],   B = [[0], [M⁻¹]],   G = ∂g/∂q (q*)

    (the ∂M⁻¹/∂q · (u* − g) term vanishes because u* = g at the hover, and b's velocity
    derivative is zero at q̇ = 0: C(q, q̇) q̇ is quadratic in q̇). Every coupling between the
    joints is in M⁻¹ and G: a diagonal M and G give six decoupled double integrators.
    """
    minv = np.linalg.inv(M)
    n = M.shape[0]
    a = np.zeros((2 * n, 2 * n))
    a[:n, n:] = np.eye(n)
    a[n:, :n] = -minv @ G
    b = np.zeros((2 * n, n))
    b[n:, :] = minv
    return a, b


class ArmModel:
    """The arm as the client models it: M(q), b(q, q̇), g(q), forward and inverse dynamics,
    linearisations — over the six arm joints with the gripper held at `gripper_m`.

    `controller` is the firmware's own model (the description without payload, as
    `protocol.model.ArmDynamics` builds it): what external_effort mode cancels.
    """

    def __init__(
        self,
        description: ArmDescription,
        payload_kg: float = 0.0,
        armature: Sequence[float] = DEFAULT_ARMATURE,
        gripper_m: float = 0.0,
    ) -> None:
        import mujoco

        self._mj = mujoco
        self.description = description
        self.payload_kg = float(payload_kg)
        self.armature = tuple(float(a) for a in armature)
        self.gripper_m = float(gripper_m)
        extras = PlantExtras(payload_kg=self.payload_kg, armature=self.armature)
        spec = build_spec(description, extras, mirror_gripper=False)
        # The model is the free tree: limits and contacts are the plant's business.
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self._arm = np.array([self.model.joint(n).dofadr[0] for n in JOINT_NAMES])
        self._arm_q = np.array([self.model.joint(n).qposadr[0] for n in JOINT_NAMES])
        self._fingers_q = np.array([self.model.joint(n).qposadr[0] for n in FINGER_JOINTS])
        self.controller = ArmDynamics(description)
        limits = description.joint_limits[:N]
        chars = description.joint_characteristics[:N]
        self._c0 = np.array([c.friction_constant_term for c in chars])
        self._c1 = np.array([c.friction_coulomb_coef for c in chars])
        self._cv = np.array([c.friction_viscous_coef for c in chars])
        self._vt = np.array([max(c.friction_transition_velocity, 1e-9) for c in chars])
        self.effort_max = np.array([lim.effort_max for lim in limits])
        self.position_min = np.array([lim.position_min for lim in limits])
        self.position_max = np.array([lim.position_max for lim in limits])
        self.velocity_max = np.array([lim.velocity_max for lim in limits])

    def with_payload(self, payload_kg: float) -> ArmModel:
        """The same arm told a different payload (what 'recompute the gain' starts from)."""
        return ArmModel(self.description, payload_kg, self.armature, self.gripper_m)

    def with_description(self, description: ArmDescription) -> ArmModel:
        return ArmModel(description, self.payload_kg, self.armature, self.gripper_m)

    # --- dynamics ------------------------------------------------------------------------

    def _load(self, q: FloatArray, qd: FloatArray) -> None:
        d = self.data
        d.qpos[:] = 0.0
        d.qvel[:] = 0.0
        d.qpos[self._arm_q] = q
        d.qpos[self._fingers_q] = self.gripper_m
        d.qvel[self._arm] = qd
        self._mj.mj_forward(self.model, d)

    def mass_matrix(self, q: FloatArray) -> FloatArray:
        """M(q): the 6×6 arm block of the full mass matrix (fingers locked)."""
        self._load(np.asarray(q, dtype=float), np.zeros(N))
        full = np.zeros((self.model.nv, self.model.nv))
        self._mj.mj_fullM(self.model, self.data, full)
        return np.ascontiguousarray(full[np.ix_(self._arm, self._arm)])

    def bias(self, q: FloatArray, qd: FloatArray) -> FloatArray:
        """b(q, q̇) = C(q, q̇) q̇ + g(q) on the arm joints."""
        self._load(np.asarray(q, dtype=float), np.asarray(qd, dtype=float))
        return np.array(self.data.qfrc_bias[self._arm])

    def gravity(self, q: FloatArray) -> FloatArray:
        return self.bias(q, np.zeros(N))

    def inverse_dynamics(self, q: FloatArray, qd: FloatArray, qdd: FloatArray) -> FloatArray:
        """τ = M(q) q̈ + b(q, q̇): the torque that makes the arm follow (q, q̇, q̈)."""
        M = self.mass_matrix(q)
        return M @ np.asarray(qdd, dtype=float) + self.bias(q, qd)

    def friction(self, qd: FloatArray, tau: FloatArray) -> FloatArray:
        """The vendor's friction model with the calibrated terms the controller holds:
        f = c0 + c1 |τ| + cv |q̇|, applied as f · sat(q̇ / v_t) (smooth through zero speed)."""
        qd = np.asarray(qd, dtype=float)
        f = self._c0 + self._c1 * np.abs(tau) + self._cv * np.abs(qd)
        return np.asarray(f * np.clip(qd / self._vt, -1.0, 1.0), dtype=float)

    def controller_bias(self, q: FloatArray, qd: FloatArray) -> FloatArray:
        """b_c(q, q̇) = C_c q̇ + g_c: what the firmware adds in external_effort mode (its model,
        no payload; its friction term is left out of the model as friction itself is)."""
        q7 = np.concatenate([np.asarray(q, dtype=float), [self.gripper_m]])
        qd7 = np.concatenate([np.asarray(qd, dtype=float), [0.0]])
        return self.controller.inverse_dynamics(q7, qd7, np.zeros(N + 1))[:N]

    def controller_mass_matrix(self, q: FloatArray) -> FloatArray:
        q7 = np.concatenate([np.asarray(q, dtype=float), [self.gripper_m]])
        return self.controller.mass_matrix(q7)[:N, :N]

    def nominal_input(
        self, q: FloatArray, qd: FloatArray, qdd: FloatArray, mode: InputMode = "effort"
    ) -> FloatArray:
        """u* that makes (q, q̇, q̈) an equilibrium of the model in the given mode."""
        tau = self.inverse_dynamics(q, qd, qdd)
        return tau if mode == "effort" else tau - self.controller_bias(q, qd)

    def dynamics(self, x: FloatArray, u: FloatArray, mode: InputMode = "effort") -> FloatArray:
        """ẋ = f(x, u) = (q̇, M⁻¹ (τ − b)),  τ = u (effort) or u + b_c (external_effort)."""
        q, qd = x[:N], x[N:]
        tau = np.asarray(u, dtype=float)
        if mode == "external_effort":
            tau = tau + self.controller_bias(q, qd)
        M = self.mass_matrix(q)
        qdd = np.linalg.solve(M, tau - self.bias(q, qd))
        return np.concatenate([qd, qdd])

    def gravity_gradient(self, q: FloatArray, h: float = FD_STEP) -> FloatArray:
        """G = ∂g/∂q at q (central differences), the gravity 'stiffness' of the hover."""
        q = np.asarray(q, dtype=float)
        G = np.zeros((N, N))
        for j in range(N):
            e = np.zeros(N)
            e[j] = h
            G[:, j] = (self.gravity(q + e) - self.gravity(q - e)) / (2 * h)
        return G

    # --- linearisation -------------------------------------------------------------------

    def linearise(
        self,
        q: ArrayLike,
        qd: ArrayLike | None = None,
        qdd: ArrayLike | None = None,
        mode: InputMode = "effort",
        h: float = FD_STEP,
    ) -> Linearisation:
        """A = ∂f/∂x, B = ∂f/∂u at (x*, u*) by central differences of the MuJoCo dynamics.

        u* = nominal_input(q*, q̇*, q̈*): at a hover (q̇* = q̈* = 0) that is τ* = g(q*) for
        effort mode. Along a trajectory the same call gives the time-varying (A_k, B_k),
        with the Coriolis terms ∂(C q̇)/∂q and ∂(C q̇)/∂q̇ that vanish at a hover.
        """
        q0 = np.asarray(q, dtype=float)
        qd0 = np.zeros(N) if qd is None else np.asarray(qd, dtype=float)
        qdd0 = np.zeros(N) if qdd is None else np.asarray(qdd, dtype=float)
        u0 = self.nominal_input(q0, qd0, qdd0, mode)
        x0 = np.concatenate([q0, qd0])
        A = np.zeros((NX, NX))
        B = np.zeros((NX, N))
        for i in range(NX):
            e = np.zeros(NX)
            e[i] = h
            A[:, i] = (self.dynamics(x0 + e, u0, mode) - self.dynamics(x0 - e, u0, mode)) / (2 * h)
        for j in range(N):
            e = np.zeros(N)
            e[j] = h
            B[:, j] = (self.dynamics(x0, u0 + e, mode) - self.dynamics(x0, u0 - e, mode)) / (2 * h)
        # Position integrates velocity exactly; keep the identity block free of FD round-off.
        A[:N, :] = 0.0
        A[:N, N:] = np.eye(N)
        B[:N, :] = 0.0
        return Linearisation(A, B, q0, qd0, u0, mode, self.payload_kg)
