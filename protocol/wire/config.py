"""Configuration values of the controller and their byte layouts (all little-endian float32).

Every address of `ConfigurationAddress` has one Python type here and one codec: the same
pair serves `set_configuration` requests (driver → controller) and `get_configuration`
replies (controller → driver). Per-joint records repeat once per joint; links and joint
frames repeat per body of the kinematic tree (9 links and 8 joints for the 7-joint wxai_v0).
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import astuple, dataclass
from ipaddress import IPv4Address
from typing import Any

from ..errors import UnknownValue, WrongLength
from .enums import ConfigurationAddress, ErrorState, IPMethod, Mode

NUM_JOINTS = 7
"""wxai_v0: six arm joints then the gripper (m, N)."""

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Link:
    """Inertial properties of one body, URDF convention (inertia about the CoM, row-major)."""

    mass: float
    inertia: tuple[float, float, float, float, float, float, float, float, float]
    origin_xyz: Vec3
    origin_rpy: Vec3


@dataclass(frozen=True)
class Joint:
    """A joint frame in its parent link: screw axis (angular xyz, linear xyz) and origin."""

    axis: tuple[float, float, float, float, float, float]
    origin_xyz: Vec3
    origin_rpy: Vec3

    @property
    def is_prismatic(self) -> bool:
        return any(self.axis[3:]) and not any(self.axis[:3])


@dataclass(frozen=True)
class EndEffector:
    """Palm and finger bodies plus the gripper's geometry, used by the controller's dynamics."""

    palm: Link
    finger_left: Link
    finger_right: Link
    offset_finger_left: float
    offset_finger_right: float
    pitch_circle_radius: float


@dataclass(frozen=True)
class JointLimit:
    position_min: float
    position_max: float
    position_tolerance: float
    velocity_max: float
    velocity_tolerance: float
    effort_max: float
    effort_tolerance: float


@dataclass(frozen=True)
class JointCharacteristic:
    """Per-joint calibration; see the vendor's friction model in `emulator.core.drives`."""

    effort_correction: float
    friction_transition_velocity: float
    friction_constant_term: float
    friction_coulomb_coef: float
    friction_viscous_coef: float
    position_offset: float


@dataclass(frozen=True)
class PID:
    kp: float
    ki: float
    kd: float
    imax: float


@dataclass(frozen=True)
class MotorParameter:
    """The cascade's two loops for one joint in one mode."""

    position: PID
    velocity: PID


@dataclass(frozen=True)
class JointMotorParameters:
    """One joint's gains, one set per mode (the firmware selects the set of the current mode)."""

    idle: MotorParameter
    position: MotorParameter
    velocity: MotorParameter
    external_effort: MotorParameter
    effort: MotorParameter

    def for_mode(self, mode: Mode) -> MotorParameter:
        return (self.idle, self.position, self.velocity, self.external_effort, self.effort)[mode]


_LINK = struct.Struct("<16f")
_JOINT = struct.Struct("<12f")
_END_EFFECTOR_TAIL = struct.Struct("<3f")
_LIMIT = struct.Struct("<7f")
_CHARACTERISTIC = struct.Struct("<6f")
_MOTOR = struct.Struct("<40f")  # 5 modes × (position PID, velocity PID) × (kp, ki, kd, imax)


def link_count(num_joints: int) -> int:
    """Base, the arm links, the palm and two fingers: one more body than arm joints + 2."""
    return num_joints + 2


def joint_frame_count(num_joints: int) -> int:
    """The arm joints plus both finger joints (the gripper joint is two prismatic frames)."""
    return num_joints + 1


def _pack_link(link: Link) -> bytes:
    return _LINK.pack(link.mass, *link.inertia, *link.origin_xyz, *link.origin_rpy)


def _unpack_link(v: tuple[float, ...]) -> Link:
    return Link(v[0], tuple(v[1:10]), tuple(v[10:13]), tuple(v[13:16]))  # type: ignore[arg-type]


def _unpack_joint(v: tuple[float, ...]) -> Joint:
    return Joint(tuple(v[0:6]), tuple(v[6:9]), tuple(v[9:12]))  # type: ignore[arg-type]


def _unpack_motor(v: tuple[float, ...]) -> JointMotorParameters:
    sets = [MotorParameter(PID(*v[i : i + 4]), PID(*v[i + 4 : i + 8])) for i in range(0, 40, 8)]
    return JointMotorParameters(*sets)


def _pack_motor(p: JointMotorParameters) -> bytes:
    floats: list[float] = []
    for mp in (p.idle, p.position, p.velocity, p.external_effort, p.effort):
        floats += astuple(mp.position) + astuple(mp.velocity)
    return _MOTOR.pack(*floats)


def _records(
    field: str, data: bytes, record: struct.Struct, count: int, build: Callable[..., Any]
) -> tuple[Any, ...]:
    if len(data) != record.size * count:
        raise WrongLength(field, f"{count} × {record.size} = {record.size * count}", data)
    return tuple(build(v) for v in record.iter_unpack(data))


def _byte(field: str, data: bytes) -> int:
    if len(data) != 1:
        raise WrongLength(field, 1, data)
    return data[0]


def _enum(
    field: str, kind: type[IPMethod] | type[ErrorState] | type[Mode], value: int, data: bytes
) -> Any:
    try:
        return kind(value)
    except ValueError:
        raise UnknownValue(field, value, data) from None


def decode_configuration(
    address: ConfigurationAddress, data: bytes, num_joints: int = NUM_JOINTS
) -> Any:
    """Decode the value bytes of `address` into its Python type (see `ConfigurationValue`)."""
    name = address.name.lower()
    A = ConfigurationAddress
    if address == A.FACTORY_RESET_FLAG:
        flag = _byte(name, data)
        if flag > 1:
            raise UnknownValue(name, flag, data)
        return bool(flag)
    if address == A.IP_METHOD:
        return _enum(name, IPMethod, _byte(name, data), data)
    if address in (A.MANUAL_IP, A.DNS, A.GATEWAY, A.SUBNET):
        if len(data) != 4:
            raise WrongLength(name, 4, data)
        return IPv4Address(data)
    if address == A.JOINT_CHARACTERISTICS:
        return _records(name, data, _CHARACTERISTIC, num_joints, lambda v: JointCharacteristic(*v))
    if address == A.ERROR_STATE:
        return _enum(name, ErrorState, _byte(name, data), data)
    if address == A.MODES:
        if len(data) != num_joints:
            raise WrongLength(name, num_joints, data)
        return tuple(_enum(name, Mode, b, data) for b in data)
    if address == A.END_EFFECTOR:
        if len(data) != 3 * _LINK.size + _END_EFFECTOR_TAIL.size:
            raise WrongLength(name, 3 * _LINK.size + _END_EFFECTOR_TAIL.size, data)
        links = [_unpack_link(v) for v in _LINK.iter_unpack(data[: 3 * _LINK.size])]
        tail = _END_EFFECTOR_TAIL.unpack(data[3 * _LINK.size :])
        return EndEffector(links[0], links[1], links[2], *tail)
    if address == A.JOINT_LIMITS:
        return _records(name, data, _LIMIT, num_joints, lambda v: JointLimit(*v))
    if address == A.MOTOR_PARAMETERS:
        return _records(name, data, _MOTOR, num_joints, _unpack_motor)
    if address == A.LINKS:
        return _records(name, data, _LINK, link_count(num_joints), _unpack_link)
    if address == A.JOINTS:
        return _records(name, data, _JOINT, joint_frame_count(num_joints), _unpack_joint)
    raise UnknownValue("configuration address", int(address), data)  # pragma: no cover


def encode_configuration(
    address: ConfigurationAddress, value: Any, num_joints: int = NUM_JOINTS
) -> bytes:
    """Encode a configuration value; the inverse of `decode_configuration`."""
    A = ConfigurationAddress
    if address in (A.FACTORY_RESET_FLAG, A.IP_METHOD, A.ERROR_STATE):
        return bytes([int(value)])
    if address in (A.MANUAL_IP, A.DNS, A.GATEWAY, A.SUBNET):
        return IPv4Address(value).packed
    if address == A.MODES:
        return bytes(int(m) for m in value)
    if address == A.END_EFFECTOR:
        ee: EndEffector = value
        return (
            _pack_link(ee.palm)
            + _pack_link(ee.finger_left)
            + _pack_link(ee.finger_right)
            + _END_EFFECTOR_TAIL.pack(
                ee.offset_finger_left, ee.offset_finger_right, ee.pitch_circle_radius
            )
        )
    if address == A.JOINT_CHARACTERISTICS:
        return b"".join(_CHARACTERISTIC.pack(*astuple(c)) for c in value)
    if address == A.JOINT_LIMITS:
        return b"".join(_LIMIT.pack(*astuple(lim)) for lim in value)
    if address == A.MOTOR_PARAMETERS:
        return b"".join(_pack_motor(p) for p in value)
    if address == A.LINKS:
        return b"".join(_pack_link(link) for link in value)
    if address == A.JOINTS:
        return b"".join(_JOINT.pack(*j.axis, *j.origin_xyz, *j.origin_rpy) for j in value)
    raise ValueError(f"no codec for configuration address {address!r}")  # pragma: no cover
