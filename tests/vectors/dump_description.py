"""Write protocol/data/wxai_v0.json from the installed vendor driver.

The standard description is read from `trossen_arm` rather than typed by hand so that
the emulator's defaults can be regenerated (and diffed) whenever the driver is upgraded.
The joint limits and joint characteristics are not exposed by the driver module, so they
come from the vendor's documentation (tables below).

Run: `python -m tests.vectors.dump_description [--out protocol/data/wxai_v0.json]`.
The helpers here are also used by `tests.vectors.capture` to turn vendor objects into
plain data and wire-ordered float lists.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Mapping, Sequence
from importlib.metadata import version
from pathlib import Path
from typing import Any

import trossen_arm as ta

REPO = Path(__file__).resolve().parents[2]
DEFAULT_OUT = REPO / "protocol" / "data" / "wxai_v0.json"

SOURCE = (
    f"trossen_arm {version('trossen_arm')} (Trossen Robotics, BSD-3-Clause): "
    "StandardLinks, StandardJoints, StandardEndEffector, StandardMotorParameters; "
    "joint limits and characteristics from the vendor's documentation"
)

LINK_NAMES = [
    "base_link",
    *(f"link_{i}" for i in range(1, 7)),
    "finger_left",
    "finger_right",
]
JOINT_NAMES = [*(f"joint_{i}" for i in range(6)), "finger_left_joint", "finger_right_joint"]
MODE_NAMES = ["idle", "position", "velocity", "external_effort", "effort"]
END_EFFECTORS = ["wxai_v0_follower", "wxai_v0_leader", "wxai_v0_base", "no_gripper"]

LIMIT_FIELDS = [
    "position_min",
    "position_max",
    "position_tolerance",
    "velocity_max",
    "velocity_tolerance",
    "effort_max",
    "effort_tolerance",
]
# Wire order of one joint's 6 floats at configuration address 6 (observed, see README).
CHARACTERISTIC_FIELDS = [
    "effort_correction",
    "friction_transition_velocity",
    "friction_constant_term",
    "friction_coulomb_coef",
    "friction_viscous_coef",
    "position_offset",
]
PID_FIELDS = ["kp", "ki", "kd", "imax"]

_PI = math.pi
_ARM_BIG = [27.0, 5.4]
_ARM_SMALL = [7.0, 1.4]
# (position_min, position_max, position_tolerance, velocity_max, velocity_tolerance,
#  effort_max, effort_tolerance) per joint, from the vendor's documentation.
DEFAULT_JOINT_LIMITS: list[list[float]] = [
    [-_PI, _PI, 0.2, 2 * _PI, 0.0, *_ARM_BIG],
    [0.0, _PI, 0.2, 2 * _PI, 0.0, *_ARM_BIG],
    [0.0, 2.356194, 0.2, 2 * _PI, 0.0, *_ARM_BIG],
    [-_PI / 2, _PI / 2, 0.4, 3 * _PI, 0.0, *_ARM_SMALL],
    [-_PI / 2, _PI / 2, 0.4, 3 * _PI, 0.0, *_ARM_SMALL],
    [-_PI, _PI, 0.4, 3 * _PI, 0.0, *_ARM_SMALL],
    [0.0, 0.04, 0.004, 0.25, 0.0, 100.0, 300.0],
]
# The vendor's example joint characteristics, one list per field over the 7 joints.
DEFAULT_JOINT_CHARACTERISTICS: dict[str, list[float]] = {
    "effort_correction": [1.1, 1.1, 1.1, 1.25, 1.15, 1.15, 1.15],
    "friction_transition_velocity": [0.04, 0.04, 0.04, 0.01, 0.01, 0.01, 0.0001],
    "friction_constant_term": [0.24, 0.08, 0.16, -0.01, 0.04, 0.06, 7.0],
    "friction_coulomb_coef": [0.0, 0.1, 0.12, 0.02, 0.02, 0.0, 0.0],
    "friction_viscous_coef": [0.0] * 7,
    "position_offset": [0.0] * 7,
}


def link_dict(link: ta.Link) -> dict[str, Any]:
    return {
        "mass": link.mass,
        "inertia": list(link.inertia),
        "origin_xyz": list(link.origin_xyz),
        "origin_rpy": list(link.origin_rpy),
    }


def joint_dict(joint: ta.Joint) -> dict[str, Any]:
    return {
        "axis": list(joint.axis),
        "origin_xyz": list(joint.origin_xyz),
        "origin_rpy": list(joint.origin_rpy),
    }


def pid_dict(pid: ta.PIDParameter) -> dict[str, float]:
    return {name: getattr(pid, name) for name in PID_FIELDS}


def motor_parameters_list(
    params: Sequence[Mapping[ta.Mode, ta.MotorParameter]],
) -> list[dict[str, dict[str, dict[str, float]]]]:
    return [
        {
            mode.name: {"position": pid_dict(mp.position), "velocity": pid_dict(mp.velocity)}
            for mode, mp in sorted(joint.items(), key=lambda kv: int(kv[0]))
        }
        for joint in params
    ]


def end_effector_dict(ee: ta.EndEffector) -> dict[str, Any]:
    return {
        "palm": link_dict(ee.palm),
        "finger_left": link_dict(ee.finger_left),
        "finger_right": link_dict(ee.finger_right),
        "offset_finger_left": ee.offset_finger_left,
        "offset_finger_right": ee.offset_finger_right,
        "pitch_circle_radius": ee.pitch_circle_radius,
        "t_flange_tool": list(ee.t_flange_tool),
    }


def joint_limit_dict(limit: ta.JointLimit) -> dict[str, float]:
    return {name: getattr(limit, name) for name in LIMIT_FIELDS}


def joint_characteristic_dict(jc: ta.JointCharacteristic) -> dict[str, float]:
    return {name: getattr(jc, name) for name in CHARACTERISTIC_FIELDS}


# Wire-ordered float lists (what a configuration value is, minus struct packing).


def link_floats(link: Mapping[str, Any]) -> list[float]:
    return [link["mass"], *link["inertia"], *link["origin_xyz"], *link["origin_rpy"]]


def joint_floats(joint: Mapping[str, Any]) -> list[float]:
    return [*joint["axis"], *joint["origin_xyz"], *joint["origin_rpy"]]


def motor_parameter_floats(params: Sequence[Mapping[str, Any]]) -> list[float]:
    out: list[float] = []
    for joint in params:
        for mode in MODE_NAMES:
            for loop in ("position", "velocity"):
                out += [joint[mode][loop][f] for f in PID_FIELDS]
    return out


def end_effector_floats(ee: Mapping[str, Any]) -> list[float]:
    return [
        *link_floats(ee["palm"]),
        *link_floats(ee["finger_left"]),
        *link_floats(ee["finger_right"]),
        ee["offset_finger_left"],
        ee["offset_finger_right"],
        ee["pitch_circle_radius"],
    ]


def description() -> dict[str, Any]:
    """The wxai_v0 description as plain JSON-able data."""
    links = ta.StandardLinks.wxai_v0_20260626
    joints = ta.StandardJoints.wxai_v0_20260626
    assert len(links) == len(LINK_NAMES) and len(joints) == len(JOINT_NAMES)
    return {
        "source": SOURCE,
        "model": "wxai_v0",
        "links_version": "wxai_v0_20260626",
        "links": [{"name": n, **link_dict(k)} for n, k in zip(LINK_NAMES, links, strict=True)],
        "joints": [{"name": n, **joint_dict(j)} for n, j in zip(JOINT_NAMES, joints, strict=True)],
        "end_effectors": {
            name: end_effector_dict(getattr(ta.StandardEndEffector, name)) for name in END_EFFECTORS
        },
        "motor_parameters": {
            name: motor_parameters_list(getattr(ta.StandardMotorParameters, name))
            for name in ("wxai_v0_default", "wxai_v0_20250509")
        },
        "joint_limits": [dict(zip(LIMIT_FIELDS, row, strict=True)) for row in DEFAULT_JOINT_LIMITS],
        "joint_characteristics": [
            {name: DEFAULT_JOINT_CHARACTERISTICS[name][i] for name in CHARACTERISTIC_FIELDS}
            for i in range(7)
        ],
    }


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(description(), indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
