"""The real-time channel (UDP 50000): robot inputs and robot outputs.

A robot input is `0x00` and then one 16-byte record per joint: the mode byte, three bytes of
padding and a union of three float32 whose meaning depends on the mode. The vendor driver
leaves the padding and the unused floats uninitialised, so a `JointInput` keeps them as
received: re-encoding a captured datagram reproduces it byte for byte. `0x01` asks for the
robot output alone. Every datagram is answered with one robot output.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

from ..errors import UnknownValue, WrongLength
from .config import NUM_JOINTS
from .enums import ErrorState, Mode, UdpCommand

_JOINT_INPUT = struct.Struct("<B3s3f")
_JOINT_HEAD = struct.Struct("<B3s")
_UNION = struct.Struct("<3f")
_HEADER = struct.Struct("<BI4xQ")  # error state, output id, padding, timestamp µs
_JOINT_OUTPUT = struct.Struct("<6f")

ZERO_PAD = b"\0\0\0"
FLT_MAX = 3.4028234663852886e38


def robot_input_size(num_joints: int = NUM_JOINTS) -> int:
    return 1 + num_joints * _JOINT_INPUT.size


def robot_output_size(num_joints: int = NUM_JOINTS) -> int:
    return _HEADER.size + num_joints * _JOINT_OUTPUT.size


class UnknownMode(UnknownValue):
    """A joint record whose mode byte is not a `Mode`: the firmware's invalid_mode."""

    def __init__(self, joint: int, value: int, data: bytes) -> None:
        super().__init__(f"joint {joint} mode", value, data)
        self.joint = joint


class UnknownUdpCommand(UnknownValue):
    """A datagram whose first byte is not a `UdpCommand`: invalid_robot_command."""


@dataclass(frozen=True)
class JointInput:
    """One joint's command. `values` is the raw union; the properties name it per mode."""

    mode: Mode
    values: tuple[float, float, float] = (0.0, 0.0, 0.0)
    padding: bytes = ZERO_PAD
    raw_values: bytes = field(default=b"", compare=False, repr=False)
    """The union's 12 bytes as received: a float32 signalling NaN does not survive a round
    trip through a Python float, so the encoder reuses these while they still match `values`."""

    @classmethod
    def idle(cls) -> JointInput:
        return cls(Mode.IDLE)

    @classmethod
    def position_command(
        cls,
        position: float,
        feedforward_velocity: float = 0.0,
        feedforward_acceleration: float = 0.0,
    ) -> JointInput:
        return cls(Mode.POSITION, (position, feedforward_velocity, feedforward_acceleration))

    @classmethod
    def velocity_command(cls, velocity: float, feedforward_acceleration: float = 0.0) -> JointInput:
        return cls(Mode.VELOCITY, (velocity, feedforward_acceleration, 0.0))

    @classmethod
    def effort_command(cls, effort: float, external: bool = False) -> JointInput:
        return cls(Mode.EXTERNAL_EFFORT if external else Mode.EFFORT, (effort, 0.0, 0.0))

    @property
    def used_values(self) -> tuple[float, ...]:
        """The floats this mode reads; the rest of the union is don't-care."""
        return self.values[: {0: 0, 1: 3, 2: 2, 3: 1, 4: 1}[self.mode]]

    @property
    def is_finite(self) -> bool:
        return all(math.isfinite(v) for v in self.used_values)

    @property
    def position(self) -> float:
        return self.values[0] if self.mode == Mode.POSITION else math.nan

    @property
    def feedforward_velocity(self) -> float:
        return self.values[1] if self.mode == Mode.POSITION else 0.0

    @property
    def feedforward_acceleration(self) -> float:
        if self.mode == Mode.POSITION:
            return self.values[2]
        return self.values[1] if self.mode == Mode.VELOCITY else 0.0

    @property
    def velocity(self) -> float:
        return self.values[0] if self.mode == Mode.VELOCITY else 0.0

    @property
    def effort(self) -> float:
        return self.values[0] if self.mode in (Mode.EXTERNAL_EFFORT, Mode.EFFORT) else 0.0


@dataclass(frozen=True)
class RobotInput:
    joints: tuple[JointInput, ...]

    @property
    def modes(self) -> tuple[Mode, ...]:
        return tuple(j.mode for j in self.joints)


@dataclass(frozen=True)
class OutputRequest:
    """`0x01`: the robot output without a new command."""


UdpRequest = RobotInput | OutputRequest


@dataclass(frozen=True)
class JointOutput:
    position: float = 0.0
    velocity: float = 0.0
    effort: float = 0.0
    external_effort: float = 0.0
    rotor_temperature: float = 0.0
    driver_temperature: float = 0.0


@dataclass(frozen=True)
class RobotOutput:
    error_state: ErrorState
    output_id: int
    timestamp_us: int
    joints: tuple[JointOutput, ...]


def decode_udp_request(datagram: bytes, num_joints: int = NUM_JOINTS) -> UdpRequest:
    """Decode a datagram sent to the controller.

    Raises `UnknownUdpCommand` (invalid_robot_command), `UnknownMode` (invalid_mode) or
    `WrongLength`.
    """
    if not datagram:
        raise WrongLength("udp datagram", "at least 1", datagram)
    command = datagram[0]
    if command == UdpCommand.GET_ROBOT_OUTPUT:
        if len(datagram) != 1:
            raise WrongLength("get_robot_output request", 1, datagram)
        return OutputRequest()
    if command != UdpCommand.SET_ROBOT_INPUT:
        raise UnknownUdpCommand("udp command", command, datagram)
    if len(datagram) != robot_input_size(num_joints):
        raise WrongLength("robot input", robot_input_size(num_joints), datagram)
    joints = []
    for j, (mode, pad, a, b, c) in enumerate(_JOINT_INPUT.iter_unpack(datagram[1:])):
        if mode > max(Mode):
            raise UnknownMode(j, mode, datagram)
        raw = datagram[1 + j * _JOINT_INPUT.size + 4 : 1 + (j + 1) * _JOINT_INPUT.size]
        joints.append(JointInput(Mode(mode), (a, b, c), pad, raw))
    return RobotInput(tuple(joints))


def encode_udp_request(request: UdpRequest) -> bytes:
    if isinstance(request, OutputRequest):
        return bytes([UdpCommand.GET_ROBOT_OUTPUT])
    return bytes([UdpCommand.SET_ROBOT_INPUT]) + b"".join(_encode_joint(j) for j in request.joints)


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def _encode_joint(joint: JointInput) -> bytes:
    if len(joint.raw_values) == 12 and all(
        _same(x, y) for x, y in zip(_UNION.unpack(joint.raw_values), joint.values, strict=True)
    ):
        return _JOINT_HEAD.pack(joint.mode, joint.padding) + joint.raw_values
    return _JOINT_INPUT.pack(joint.mode, joint.padding, *joint.values)


def encode_output_header(error_state: ErrorState, output_id: int, timestamp_us: int) -> bytes:
    """The 17-byte head of a robot output; with `encode_joint_outputs` a reply can reuse the
    joints' bytes of one sample for every datagram it answers."""
    return _HEADER.pack(error_state, output_id, timestamp_us)


def _f32(x: float) -> float:
    """A finite double beyond float32's range becomes ±inf (struct would raise)."""
    return x if -FLT_MAX <= x <= FLT_MAX or x != x else math.copysign(math.inf, x)


def encode_joint_outputs(joints: tuple[JointOutput, ...]) -> bytes:
    out = []
    for j in joints:
        values = (
            j.position,
            j.velocity,
            j.effort,
            j.external_effort,
            j.rotor_temperature,
            j.driver_temperature,
        )
        try:
            out.append(_JOINT_OUTPUT.pack(*values))
        except OverflowError:
            out.append(_JOINT_OUTPUT.pack(*map(_f32, values)))
    return b"".join(out)


def encode_robot_output(output: RobotOutput) -> bytes:
    header = encode_output_header(output.error_state, output.output_id, output.timestamp_us)
    return header + encode_joint_outputs(output.joints)


def decode_robot_output(datagram: bytes, num_joints: int = NUM_JOINTS) -> RobotOutput:
    if len(datagram) != robot_output_size(num_joints):
        raise WrongLength("robot output", robot_output_size(num_joints), datagram)
    state, output_id, timestamp = _HEADER.unpack_from(datagram)
    try:
        error_state = ErrorState(state)
    except ValueError:
        raise UnknownValue("error state", state, datagram) from None
    joints = tuple(JointOutput(*v) for v in _JOINT_OUTPUT.iter_unpack(datagram[_HEADER.size :]))
    return RobotOutput(error_state, output_id, timestamp, joints)
