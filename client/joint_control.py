"""The lesson's single-joint controllers, as host-loop controller objects."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from protocol.wire import JointInput, Mode, RobotInput

from .control.mpc import Mpc, Plan
from .loop import Observation

NUM_JOINTS = 7


@dataclass
class PositionHold:
    """Every joint in position mode at `q` (the stop: the drives brake the arm to a pose)."""

    q: np.ndarray

    def reset(self) -> None:
        pass

    def __call__(self, obs: Observation) -> RobotInput:
        return RobotInput(tuple(JointInput.position_command(float(x)) for x in self.q))


@dataclass
class JointStateFeedback:
    """u = −K (x − x_ref) on one joint, in effort or external_effort mode.

    For the double integrator u is the joint's acceleration (rad/s²) and is sent as is. On an
    arm joint (`inertia` = M_jj, `hold` given) it is sent as the torque τ = M_jj·u in
    external_effort mode (the firmware cancels gravity and friction), and the other joints are
    held in position mode at `hold`; otherwise they get zero effort.

    With `delay_ticks` > 0 and an augmented gain (1 × (2 + d)), the commands still in flight
    are part of the state: z = (x, u_{k−d}…u_{k−1}).
    """

    K: np.ndarray
    reference: float = 0.0
    joint: int = 0
    delay_ticks: int = 0
    mode: Mode = Mode.EFFORT
    inertia: float = 1.0
    """M_jj (kg·m²): the torque per rad/s² of the lesson's command."""
    hold: np.ndarray | None = None
    """Every joint's position-mode target but `joint`'s (None: zero effort on them)."""
    _buffer: list[float] = field(default_factory=list)

    def reset(self) -> None:
        self._buffer = [0.0] * self.delay_ticks

    def command(self, u: float) -> RobotInput:
        external = self.mode == Mode.EXTERNAL_EFFORT
        joints = []
        for j in range(NUM_JOINTS):
            if j == self.joint:
                joints.append(JointInput.effort_command(self.inertia * u, external))
            elif self.hold is not None:
                joints.append(JointInput.position_command(float(self.hold[j])))
            else:
                joints.append(JointInput.effort_command(0.0, external))
        return RobotInput(tuple(joints))

    def __call__(self, obs: Observation) -> RobotInput:
        x = np.array([obs.q[self.joint] - self.reference, obs.qd[self.joint]])
        z = np.concatenate([x, self._buffer]) if self.delay_ticks else x
        u = float(-(np.asarray(self.K).reshape(1, -1) @ z)[0])
        if self.delay_ticks:
            self._buffer = [*self._buffer[1:], u]
        return self.command(u)

    @property
    def modes(self) -> tuple[Mode, ...]:
        """The modes this controller's commands are in, per joint."""
        if self.hold is None:
            return (self.mode,) * NUM_JOINTS
        return tuple(self.mode if j == self.joint else Mode.POSITION for j in range(NUM_JOINTS))


def zero_effort(external: bool = False) -> RobotInput:
    """Every joint commanded zero effort: what the controller holds after the switch to effort."""
    return RobotInput(tuple(JointInput.effort_command(0.0, external) for _ in range(NUM_JOINTS)))


@dataclass
class CommandFifo:
    """The lesson's exercise done host-side: each command is sent `ticks` host ticks late.

    The controller's output enters the queue and the one computed `ticks` ticks earlier leaves
    it. Until the queue is full (at the start, or right after `ticks` was raised mid-run) the
    last command sent is sent again: that is what a delayed link does too, where the controller
    keeps applying the last input it received until the delayed ones arrive.
    """

    ticks: int = 0
    last: RobotInput = field(default_factory=zero_effort)
    """Sent while the queue fills (default: zero effort, the state after the mode switch)."""
    _queue: deque[RobotInput] = field(default_factory=deque, repr=False)

    def __call__(self, command: RobotInput) -> RobotInput:
        self._queue.append(command)
        while len(self._queue) > self.ticks:
            self.last = self._queue.popleft()
        return self.last


@dataclass
class JointMpc:
    """MPC on one joint, effort mode: each tick solves from x = (q − q_ref, q̇) the QP of
    `mpc` and sends its first move; the plans are kept (the horizon it predicted, per tick).

    With `delay_ticks` > 0, `mpc` is built on the delay-augmented model and its state is
    z = (x, u_{k−d}…u_{k−1}): the commands still in flight, which this controller remembers.
    """

    mpc: Mpc
    reference: float = 0.0
    joint: int = 0
    delay_ticks: int = 0
    plans: list[Plan] = field(default_factory=list)
    _buffer: list[float] = field(default_factory=list)

    def reset(self) -> None:
        self._buffer = [0.0] * self.delay_ticks
        self.plans = []

    def __call__(self, obs: Observation) -> RobotInput:
        x = [obs.q[self.joint] - self.reference, obs.qd[self.joint], *self._buffer]
        plan = self.mpc.solve(x)
        self.plans.append(plan)
        u = float(plan.first_move[0])
        if self.delay_ticks:
            self._buffer = [*self._buffer[1:], u]
        efforts = [0.0] * NUM_JOINTS
        efforts[self.joint] = u
        return RobotInput(tuple(JointInput.effort_command(e) for e in efforts))
