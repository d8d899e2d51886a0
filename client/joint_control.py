"""The lesson's single-joint controllers, as host-loop controller objects."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from protocol.wire import JointInput, Mode, RobotInput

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
