"""The robot-input fast path: accepted straight from the bytes, or handed to the codec."""

from __future__ import annotations

import math

from emulator.core.inputs import InputCheck, refusal
from protocol.wire import ErrorState, JointInput, Mode, RobotInput, encode_udp_request

NAN = math.nan
MODES = (Mode.POSITION, Mode.VELOCITY, Mode.EXTERNAL_EFFORT, Mode.EFFORT, Mode.IDLE) + (
    Mode.POSITION,
) * 2


def joints(values: dict[int, tuple[float, float, float]] | None = None) -> tuple[JointInput, ...]:
    values = values or {}
    return tuple(JointInput(m, values.get(j, (0.1, 0.2, 0.3))) for j, m in enumerate(MODES))


def test_what_a_mode_does_not_read_may_be_anything_nan_included() -> None:
    # velocity reads 2 floats, the effort modes 1, idle none: the rest is uninitialised.
    lax = {1: (0.5, 0.0, NAN), 2: (1.0, NAN, NAN), 3: (-1.0, NAN, math.inf), 4: (NAN,) * 3}
    data = encode_udp_request(RobotInput(joints(lax)))
    values = InputCheck(MODES).values(data)
    assert values is not None and len(values) == 21
    assert values[3:5] == (0.5, 0.0) and values[6] == 1.0  # joint 1's v, a; joint 2's effort
    assert refusal(RobotInput(joints(lax)), MODES) is None


def test_a_nan_it_reads_or_another_mode_goes_to_the_codec_and_latches() -> None:
    check = InputCheck(MODES)
    bad_value = RobotInput(joints({1: (0.5, NAN, 0.0)}))  # velocity's acceleration: read
    assert check.values(encode_udp_request(bad_value)) is None
    state, line = refusal(bad_value, MODES) or (None, "")
    assert state == ErrorState.ROBOT_INPUT_INFINITE and line.startswith("Joint 1 ")
    other = RobotInput((JointInput(Mode.VELOCITY, (0.0, 0.0, 0.0)), *joints()[1:]))
    assert check.values(encode_udp_request(other)) is None
    state, line = refusal(other, MODES) or (None, "")
    assert state == ErrorState.ROBOT_INPUT_MODE_MISMATCH
    assert line == "Joint 0 robot input mode velocity does not match the configured mode position"


def test_anything_but_a_whole_input_is_not_taken_from_its_bytes() -> None:
    check = InputCheck(MODES)
    data = encode_udp_request(RobotInput(joints()))
    assert check.values(data) is not None
    for other in (data[:-1], data + b"\0", b"\x02" + data[1:], b"\x01"):
        assert check.values(other) is None
