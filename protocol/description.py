"""The arm's description: what the controller holds about its own body.

The standard wxai_v0 values ship as data (`data/wxai_v0.json`, read from the vendor's
trossen_arm 1.11.0 module, BSD-3-Clause, Trossen Robotics) and load into the same wire
dataclasses that travel over the configuration channel, so a value read from a controller
and a value from this file are interchangeable.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from functools import cache
from importlib.resources import files
from typing import Any

from .wire import (
    PID,
    EndEffector,
    Joint,
    JointCharacteristic,
    JointLimit,
    JointMotorParameters,
    Link,
    Mode,
    MotorParameter,
)

ARM_JOINTS = 6
"""Joints 0–5 are revolute arm joints; joint 6 is the gripper (left carriage, metres)."""


@dataclass(frozen=True)
class ArmDescription:
    """Everything the firmware's model and limits depend on, in wire types."""

    links: tuple[Link, ...]
    joints: tuple[Joint, ...]
    end_effector: EndEffector
    tool_frame: tuple[float, ...]
    """The tool frame in the flange frame (x, y, z, angle-axis); driver-side, not on the wire."""
    joint_limits: tuple[JointLimit, ...]
    joint_characteristics: tuple[JointCharacteristic, ...]
    motor_parameters: tuple[JointMotorParameters, ...]

    @property
    def num_joints(self) -> int:
        return len(self.joint_limits)

    def with_end_effector(self, end_effector: EndEffector) -> ArmDescription:
        return replace(self, end_effector=end_effector)


def _link(d: dict[str, Any]) -> Link:
    return Link(
        float(d["mass"]),
        tuple(map(float, d["inertia"])),  # type: ignore[arg-type]
        tuple(map(float, d["origin_xyz"])),  # type: ignore[arg-type]
        tuple(map(float, d["origin_rpy"])),  # type: ignore[arg-type]
    )


def _joint(d: dict[str, Any]) -> Joint:
    return Joint(
        tuple(map(float, d["axis"])),  # type: ignore[arg-type]
        tuple(map(float, d["origin_xyz"])),  # type: ignore[arg-type]
        tuple(map(float, d["origin_rpy"])),  # type: ignore[arg-type]
    )


def _end_effector(d: dict[str, Any]) -> EndEffector:
    return EndEffector(
        _link(d["palm"]),
        _link(d["finger_left"]),
        _link(d["finger_right"]),
        float(d["offset_finger_left"]),
        float(d["offset_finger_right"]),
        float(d["pitch_circle_radius"]),
    )


def _motor(d: dict[str, Any]) -> JointMotorParameters:
    def one(mode: Mode) -> MotorParameter:
        m = d[mode.name.lower()]
        return MotorParameter(PID(**m["position"]), PID(**m["velocity"]))

    return JointMotorParameters(*(one(mode) for mode in Mode))


@cache
def _data() -> dict[str, Any]:
    data: dict[str, Any] = json.loads(files("protocol").joinpath("data/wxai_v0.json").read_text())
    return data


def end_effector_names() -> tuple[str, ...]:
    return tuple(_data()["end_effectors"])


def standard_end_effector(name: str = "wxai_v0_follower") -> EndEffector:
    return _end_effector(_data()["end_effectors"][name])


def standard_motor_parameters(name: str = "wxai_v0_default") -> tuple[JointMotorParameters, ...]:
    return tuple(_motor(j) for j in _data()["motor_parameters"][name])


def standard_wxai_v0(end_effector: str = "wxai_v0_follower") -> ArmDescription:
    """The boot-default description of a wxai_v0 controller with the given end effector."""
    data = _data()
    return ArmDescription(
        links=tuple(_link(d) for d in data["links"]),
        joints=tuple(_joint(d) for d in data["joints"]),
        end_effector=standard_end_effector(end_effector),
        tool_frame=tuple(map(float, data["end_effectors"][end_effector]["t_flange_tool"])),
        joint_limits=tuple(JointLimit(**d) for d in data["joint_limits"]),
        joint_characteristics=tuple(
            JointCharacteristic(**d) for d in data["joint_characteristics"]
        ),
        motor_parameters=standard_motor_parameters(),
    )


def link_names() -> tuple[str, ...]:
    return tuple(d["name"] for d in _data()["links"])


def joint_names() -> tuple[str, ...]:
    return tuple(d["name"] for d in _data()["joints"])
