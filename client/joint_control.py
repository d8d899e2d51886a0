"""The lesson's single-joint controllers, as host-loop controller objects."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from protocol.wire import JointInput, Mode, RobotInput

from .control.mpc import Mpc, Plan
from .loop import Observation

NUM_JOINTS = 7


@dataclass
class JointStateFeedback:
    """u = −K (x − x_ref) on one joint, effort mode (for the double integrator, rad/s²).

    The other joints get zero effort. With `delay_ticks` > 0 and an augmented gain
    (1 × (2 + d)), the commands still in flight are part of the state: z = (x, u_{k−d}…u_{k−1}).
    """

    K: np.ndarray
    reference: float = 0.0
    joint: int = 0
    delay_ticks: int = 0
    mode: Mode = Mode.EFFORT
    _buffer: list[float] = field(default_factory=list)

    def reset(self) -> None:
        self._buffer = [0.0] * self.delay_ticks

    def __call__(self, obs: Observation) -> RobotInput:
        x = np.array([obs.q[self.joint] - self.reference, obs.qd[self.joint]])
        z = np.concatenate([x, self._buffer]) if self.delay_ticks else x
        u = float(-(np.asarray(self.K).reshape(1, -1) @ z)[0])
        if self.delay_ticks:
            self._buffer = [*self._buffer[1:], u]
        efforts = [0.0] * NUM_JOINTS
        efforts[self.joint] = u
        external = self.mode == Mode.EXTERNAL_EFFORT
        return RobotInput(tuple(JointInput.effort_command(e, external) for e in efforts))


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
