"""Host-loop controllers for the arm (objects with `reset()` and `__call__(Observation)`).

Every controller drives the six arm joints and holds the gripper in position mode (it is not
part of the 12-state model). All of them are functions of the *experiment* time
t = obs.t_s + `time_offset_s`, so a run split into segments (to change the payload through the
lab between them) keeps one clock; `reset()` leaves the clock and the record alone.

* `StateFeedback` — u = u_ff(t) − K(t) (x − x_ref(t)) in effort or external_effort mode: the
  6×12 LQR, the six PD loops (a block-diagonal K), the constant-gain tracker and the TVLQR are
  all this law with different K(t) and u_ff(t).
* `VendorPosition` — the vendor's own cascade, fed the reference stream as
  `position_command(q, q̇_ff, q̈_ff)`; the firmware adds its model's inverse dynamics of q̈_ff.

Both take an optional `disturbance(t)` (N·m per arm joint), injected **client-side** (the hover
uses the lab's `disturbance` op on the physics instead; the delay kick uses this): in the effort
modes it is added to the commanded torque after the control law (the law never sees it); in
position mode it goes through the feed-forward acceleration, q̈_ff += M_c(q)⁻¹ d, which the
firmware turns into exactly d more torque through its own mass matrix M_c (its friction term
aside). Either way the motors produce it, so the reported effort includes it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from protocol.wire import JointInput, RobotInput

from ..control._validation import FloatArray
from ..loop import Observation
from .model import NX, ArmModel, InputMode
from .model import N as NJ

Reference = Callable[[float], tuple[FloatArray, FloatArray, FloatArray]]
"""t → (q, q̇, q̈) of the six arm joints."""
Vector = Callable[[float], FloatArray]
GainAt = Callable[[float], FloatArray]


def no_disturbance(t: float) -> FloatArray:
    return np.zeros(NJ)


def step_disturbance(joint: int, effort: float, at_s: float) -> Vector:
    """d(t) = effort · e_joint for t ≥ at_s (N·m)."""

    def d(t: float) -> FloatArray:
        out = np.zeros(NJ)
        if t >= at_s - 1e-9:
            out[joint] = effort
        return out

    return d


@dataclass
class Record:
    """What the controller saw and did, per host tick (the loop's Trace lacks the efforts)."""

    t: list[float] = field(default_factory=list)
    effort: list[FloatArray] = field(default_factory=list)
    """Reported joint efforts (the drives' output), 7 per tick."""
    command: list[FloatArray] = field(default_factory=list)
    """The six arm commands sent (N·m, or rad in position mode)."""
    q_ref: list[FloatArray] = field(default_factory=list)
    disturbance: list[FloatArray] = field(default_factory=list)

    def add(
        self, t: float, obs: Observation, cmd: FloatArray, q_ref: FloatArray, d: FloatArray
    ) -> None:
        self.t.append(t)
        self.effort.append(np.array(obs.effort, dtype=float))
        self.command.append(np.array(cmd, dtype=float))
        self.q_ref.append(np.array(q_ref, dtype=float))
        self.disturbance.append(np.array(d, dtype=float))


@dataclass
class _Base:
    reference: Reference
    gripper_m: float = 0.0
    disturbance: Vector = no_disturbance
    time_offset_s: float = 0.0
    reference_lead_s: float = 0.0
    """Feed-forward and position targets are sampled at t + lead: half a host period puts them
    at the middle of the interval the command is held for (ZOH), which removes the half-tick
    lag a sample taken at the interval's start would build in."""
    record: Record = field(default_factory=Record)

    def reset(self) -> None:
        """Called by the host loop at the start of every segment: clock and record persist."""

    def time(self, obs: Observation) -> float:
        return obs.t_s + self.time_offset_s


@dataclass
class StateFeedback(_Base):
    """u = u_ff(t) − K(t) (x − x_ref(t)) (+ the client-side disturbance), x = (q, q̇) ∈ R¹²."""

    gain: GainAt = field(default=lambda t: np.zeros((NJ, NX)))
    feedforward: Vector = field(default=lambda t: np.zeros(NJ))
    mode: InputMode = "effort"
    effort_max: FloatArray | None = None
    """Clip to ±effort_max as the firmware would (keeps the record honest about what acts)."""

    def first_command(self) -> RobotInput:
        """The feed-forward alone, for the instant after the mode switch: entering an effort
        mode latches a zero command, and until the loop's first tick (tens of ms on a busy
        realtime host) the arm would fall under it; u_ff ≈ g(q*) holds it (bumpless)."""
        u = self.feedforward(self.time_offset_s + self.reference_lead_s)
        if self.effort_max is not None:
            u = np.clip(u, -self.effort_max, self.effort_max)
        return self._input(u)

    def _input(self, u: FloatArray) -> RobotInput:
        external = self.mode == "external_effort"
        arm = tuple(JointInput.effort_command(float(e), external) for e in u)
        return RobotInput((*arm, JointInput.position_command(self.gripper_m)))

    def __call__(self, obs: Observation) -> RobotInput:
        t = self.time(obs)
        q_ref, qd_ref, _ = self.reference(t)
        x = np.concatenate([obs.q[:NJ], obs.qd[:NJ]])
        x_ref = np.concatenate([q_ref, qd_ref])
        u = self.feedforward(t + self.reference_lead_s) - self.gain(t) @ (x - x_ref)
        d = self.disturbance(t)
        u = u + d
        if self.effort_max is not None:
            u = np.clip(u, -self.effort_max, self.effort_max)
        self.record.add(t, obs, u, q_ref, d)
        return self._input(u)


@dataclass
class VendorPosition(_Base):
    """The stock position mode, streamed the reference: position_command(q, q̇, q̈) per joint."""

    model: ArmModel | None = None
    """Needed only for a disturbance (the firmware's mass matrix, to turn d into q̈_ff)."""
    max_step_rad: float | None = None
    """Limit each command's target to this far from the previous one (None: no limit). For
    moves whose *reference* is not under test (the approach to a start pose): after a host
    stall the reference has run ahead, and a target jump of Δ makes the drive's P loop ask for
    16·Δ rad/s — past velocity_max, whose tolerance is 0, so the firmware latches an error."""
    _last: FloatArray | None = None

    def reset(self) -> None:
        self._last = None

    def __call__(self, obs: Observation) -> RobotInput:
        t = self.time(obs)
        q_now, _, _ = self.reference(t)
        q, qd, qdd = self.reference(t + self.reference_lead_s)
        if self.max_step_rad is not None:
            start = obs.q[:NJ] if self._last is None else self._last
            q = start + np.clip(q - start, -self.max_step_rad, self.max_step_rad)
            self._last = q
        d = self.disturbance(t)
        if np.any(d) and self.model is not None:
            qdd = qdd + np.linalg.solve(self.model.controller_mass_matrix(obs.q[:NJ]), d)
        self.record.add(t, obs, q, q_now, d)
        arm = tuple(
            JointInput.position_command(float(q[j]), float(qd[j]), float(qdd[j])) for j in range(NJ)
        )
        return RobotInput((*arm, JointInput.position_command(self.gripper_m)))


def constant(value: FloatArray) -> Callable[[float], FloatArray]:
    """A function of time that is always `value` (a gain or a feed-forward)."""
    v = np.asarray(value, dtype=float)

    def f(t: float) -> FloatArray:
        return v

    return f


def switch_at(
    at_s: float, before: Callable[[float], FloatArray], after: Callable[[float], FloatArray]
) -> Callable[[float], FloatArray]:
    """before(t) for t < at_s, after(t) from then on (a gain or feed-forward recomputed)."""

    def f(t: float) -> FloatArray:
        return before(t) if t < at_s - 1e-9 else after(t)

    return f


def trajectory_feedforward(
    model: ArmModel, reference: Reference, mode: InputMode = "effort", friction: bool = True
) -> Vector:
    """u_ff(t) along the reference: effort mode M q̈ + C q̇ + g (+ the calibrated friction model
    at the reference velocity, which the firmware does not add in this mode); external_effort
    the same minus the firmware's own compensation b_c (the firmware adds friction itself)."""

    def f(t: float) -> FloatArray:
        q, qd, qdd = reference(t)
        u = model.nominal_input(q, qd, qdd, mode)
        if friction and mode == "effort":
            u = u + model.friction(qd, model.inverse_dynamics(q, qd, qdd))
        return u

    return f
