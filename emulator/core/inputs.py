"""Robot inputs: what the firmware accepts of a real-time datagram, and why it refuses one.

Nearly every datagram a driver sends is a robot input in the modes it configured, with
finite values. `InputCheck` accepts those straight from their bytes, with no object built;
anything else (another mode, a NaN, a malformed datagram) goes to the codec, and
`refusal` names the error state a decoded input latches, in the vendor firmware's words.
"""

from __future__ import annotations

import math
import struct
from operator import itemgetter
from typing import Any

from protocol.wire import ErrorState, Mode, RobotInput, robot_input_size

from .plants import NUM_JOINTS

INPUT_SIZE = robot_input_size(NUM_JOINTS)
_FLOATS = struct.Struct("<x" + "4x3f" * NUM_JOINTS)
"""A robot input's 21 floats (the mode bytes and padding are read apart)."""
_USED = {Mode.IDLE: 0, Mode.POSITION: 3, Mode.VELOCITY: 2, Mode.EXTERNAL_EFFORT: 1, Mode.EFFORT: 1}
"""The floats of its union each mode reads; the rest is don't-care (the vendor driver leaves
them uninitialised, so they may hold anything, NaN included)."""


class InputCheck:
    """The fast path for one combination of joint modes (rebuilt when the modes change)."""

    def __init__(self, modes: tuple[Mode, ...]) -> None:
        self._modes = bytes(int(m) for m in modes)
        used = [3 * j + k for j, m in enumerate(modes) for k in range(_USED[m])]
        self._used: Any = itemgetter(*used) if len(used) > 1 else None
        self._used_one = used[0] if len(used) == 1 else None

    def values(self, data: bytes) -> tuple[float, ...] | None:
        """The 21 floats of a robot input in these modes whose used values are all finite;
        None for anything else, which the caller decodes (to latch its error, or drop it)."""
        if len(data) != INPUT_SIZE or data[0] != 0 or data[1::16] != self._modes:
            return None
        values: tuple[float, ...] = _FLOATS.unpack(data)
        if self._used is not None:
            if not math.isfinite(sum(self._used(values))):  # NaN or ±inf: one is enough
                return None
        elif self._used_one is not None and not math.isfinite(values[self._used_one]):
            return None
        return values


def refusal(request: RobotInput, modes: tuple[Mode, ...]) -> tuple[ErrorState, str] | None:
    """The error a decoded robot input latches, with its log line; None if it is accepted.

    A wrong joint count latches nothing (the datagram is counted and dropped)."""
    for j, joint in enumerate(request.joints):
        if joint.mode != modes[j]:
            return (
                ErrorState.ROBOT_INPUT_MODE_MISMATCH,
                f"Joint {j} robot input mode {joint.mode.name.lower()} does not match the "
                f"configured mode {modes[j].name.lower()}",
            )
        if not joint.is_finite:
            return (
                ErrorState.ROBOT_INPUT_INFINITE,
                f"Joint {j} robot input contains NaN or infinite values {joint.used_values}",
            )
    return None
