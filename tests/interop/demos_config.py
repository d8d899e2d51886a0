"""The vendor's configuration demos (trossen_arm 1.11, `demos/python/*.py`), replayed call for call.

Each function makes the calls its demo makes, in the demo's order and with the demo's
arguments; only the controller addresses are the emulator's loopback ones. What a demo prints
or plots is returned instead (a JSON-able dict of what the driver read), and where the demo
waits for a person (`input()`) or loops until Ctrl-C, the replay waits until the arm has
settled or runs a bounded time, as the function's docstring says. `mark(label)` is called at
the demo's checkpoints so a caller can read the emulator's ground truth there.

This module imports only the vendor driver, numpy and the standard library, so the same
replays run in an older driver's environment: `python vendor_demos.py DEMO IP [IP ...]` prints
one JSON object; with `--marks` it prints `mark LABEL` at each checkpoint and waits for a line
on stdin before going on (the test reads the lab meanwhile). Calls the running driver does
not have (1.10 lacks links and joints) are left out, and the result says which.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import trossen_arm as ta

Mark = Callable[[str], None]
Obs = dict[str, Any]
HOME = [0.0, math.pi / 2, math.pi / 2, 0.0, 0.0, 0.0]
"""The demos' home pose of the arm joints."""


def no_mark(label: str) -> None:
    """The default checkpoint: nothing to read."""


def _floats(values: Any) -> list[float]:
    return [float(v) for v in values]


def _leader(driver: Any, ip: str) -> None:
    """Every demo but the second arm of the two-arm ones: the leader end effector, no clear."""
    driver.configure(ta.Model.wxai_v0, ta.StandardEndEffector.wxai_v0_leader, ip, False)


def settle(driver: Any, timeout: float = 3.0, still: float = 1e-3, quiet: float = 0.3) -> float:
    """Where a demo waits for Enter: poll until every joint has been still (|v| < `still`)
    for `quiet` seconds, or `timeout` passes; the seconds waited. (A command sent just
    before may not have started the motion yet, hence the quiet window.)"""
    t0 = time.monotonic()
    since: float | None = None
    while (now := time.monotonic()) - t0 < timeout:
        if max(abs(v) for v in driver.get_all_velocities()) < still:
            since = now if since is None else since
            if now - since >= quiet:
                break
        else:
            since = None
        time.sleep(0.01)
    return time.monotonic() - t0


def has(name: str) -> bool:
    """Does the running driver have this call (1.10 lacks links and joints)?"""
    return hasattr(ta.TrossenArmDriver, name)


# --- discovery, configuration, cleanup ---------------------------------------------------------


def arm_discovery(ips: Sequence[str], mark: Mark = no_mark) -> Obs:
    """Scan for controllers. The demo scans 192.168.1.1–254; the replay scans only the
    emulator's own host octet (other daemons on this host are not ours to probe). With the
    demo's 10 ms per host, a daemon on a loaded host may answer too late: as a person would,
    the replay scans again half a second later, up to three times."""
    subnet, host = ips[0].rsplit(".", 1)
    scans, found = 0, list[Any]()
    while not found and scans < 3:
        if scans:
            time.sleep(0.5)  # a person's pause before scanning again (a stall passes)
        scans += 1
        found = ta.TrossenArmDriver.discover(
            subnet=subnet, ip_start=int(host), ip_end=int(host), timeout=0.01
        )
    return {
        "scans": scans,
        "found": [
            {
                "ip": r.ip,
                "model": ta.MODEL_NAME[r.model],
                "firmware": r.firmware_version,
                "error_state": ta.ERROR_INFORMATION[r.error_state],
            }
            for r in found
        ],
    }


def _link(link: Any) -> list[float]:
    return [float(link.mass), *link.inertia, *link.origin_xyz, *link.origin_rpy]


def read_configuration(driver: Any) -> Obs:
    """What the configuration demos print: every configuration getter, as data."""
    ee = driver.get_end_effector()
    out: Obs = {
        "factory_reset_flag": driver.get_factory_reset_flag(),
        "ip_method": int(driver.get_ip_method()),
        "manual_ip": driver.get_manual_ip(),
        "dns": driver.get_dns(),
        "gateway": driver.get_gateway(),
        "subnet": driver.get_subnet(),
        "joint_characteristics": [
            [
                c.effort_correction,
                c.friction_constant_term,
                c.friction_transition_velocity,
                c.friction_coulomb_coef,
                c.friction_viscous_coef,
                c.position_offset,
            ]
            for c in driver.get_joint_characteristics()
        ],
        "modes": [int(m) for m in driver.get_modes()],
        "end_effector": [
            *_link(ee.palm),
            *_link(ee.finger_left),
            *_link(ee.finger_right),
            ee.offset_finger_left,
            ee.offset_finger_right,
            ee.pitch_circle_radius,
            *ee.t_flange_tool,
        ],
        "joint_limits": [
            [
                j.position_min,
                j.position_max,
                j.position_tolerance,
                j.velocity_max,
                j.velocity_tolerance,
                j.effort_max,
                j.effort_tolerance,
            ]
            for j in driver.get_joint_limits()
        ],
        "motor_parameters": [
            {
                str(int(mode)): [
                    [p.position.kp, p.position.ki, p.position.kd, p.position.imax],
                    [p.velocity.kp, p.velocity.ki, p.velocity.kd, p.velocity.imax],
                ]
                for mode, p in joint.items()
            }
            for joint in driver.get_motor_parameters()
        ],
        "singularity_threshold": driver.get_algorithm_parameter().singularity_threshold,
    }
    if has("get_links"):
        out["links"] = [_link(link) for link in driver.get_links()]
        out["joints"] = [[*j.axis, *j.origin_xyz, *j.origin_rpy] for j in driver.get_joints()]
    return out


def configuration_in_yaml(ips: Sequence[str], mark: Mark = no_mark, yaml: str = "") -> Obs:
    """Print the configuration, save it to a YAML file, load it back, print it again. The
    file is `yaml` (the demo writes `configurations.yaml` in its working directory)."""
    driver = ta.TrossenArmDriver()
    _leader(driver, ips[0])
    before = read_configuration(driver)
    driver.save_configs_to_file(yaml)
    driver.load_configs_from_file(yaml)
    after = read_configuration(driver)
    driver.cleanup()
    return {"before": before, "after": after, "yaml": Path(yaml).read_text()}


def read_states(driver: Any) -> Obs:
    """What configure_cleanup prints: the configuration plus the live robot output."""
    out = read_configuration(driver)
    out["num_joints"] = driver.get_num_joints()
    out["error_information"] = driver.get_error_information()
    r = driver.get_robot_output()
    out["robot_output"] = {
        "id": int(r.header.id),
        "timestamp": int(r.header.timestamp),
        "positions": _floats(r.joint.all.positions),
        "velocities": _floats(r.joint.all.velocities),
        "efforts": _floats(r.joint.all.efforts),
        "external_efforts": _floats(r.joint.all.external_efforts),
        "compensation_efforts": _floats(r.joint.all.compensation_efforts),
        "driver_temperatures": _floats(r.joint.all.driver_temperatures),
        "rotor_temperatures": _floats(r.joint.all.rotor_temperatures),
        "cartesian_positions": _floats(r.cartesian.positions),
    }
    return out


def configure_cleanup(ips: Sequence[str], mark: Mark = no_mark) -> Obs:
    """Configure the first arm (leader), print, clean up, configure the second (follower)
    with the same driver object, print."""
    driver = ta.TrossenArmDriver()
    _leader(driver, ips[0])
    first = read_states(driver)
    driver.cleanup()
    mark("cleaned_up")
    driver.configure(ta.Model.wxai_v0, ta.StandardEndEffector.wxai_v0_follower, ips[1], False)
    mark("reconfigured")
    second = read_states(driver)
    driver.cleanup()
    standard = [ta.StandardEndEffector.wxai_v0_leader, ta.StandardEndEffector.wxai_v0_follower]
    return {"first": first, "second": second, "palm_masses": [e.palm.mass for e in standard]}


# --- settings that live in the controller (and the reboots that apply them) --------------------


def set_factory_reset_flag(ips: Sequence[str], mark: Mark = no_mark) -> Obs:
    """Set the factory-reset flag, reboot (`cleanup(True)`), reconfigure, read it again."""
    driver = ta.TrossenArmDriver()
    _leader(driver, ips[0])
    out: Obs = {"current": driver.get_factory_reset_flag()}
    driver.set_factory_reset_flag(True)
    out["set_to"] = driver.get_factory_reset_flag()
    driver.cleanup(True)
    mark("rebooted")
    _leader(driver, ips[0])
    out["after_reboot"] = driver.get_factory_reset_flag()
    driver.cleanup()
    return out


def set_ip_method(ips: Sequence[str], mark: Mark = no_mark) -> Obs:
    """Switch to DHCP, reboot, reconfigure at the address the user types in. No DHCP server
    serves loopback, so the emulated arm keeps its address: the 'typed' address is
    `ips[1]` if given, else the same one."""
    driver = ta.TrossenArmDriver()
    _leader(driver, ips[0])
    out: Obs = {"current": int(driver.get_ip_method())}
    driver.set_ip_method(ta.IPMethod.dhcp)
    out["new"] = int(driver.get_ip_method())
    driver.cleanup(True)
    mark("rebooted")
    new_ip = ips[1] if len(ips) > 1 else ips[0]
    driver.configure(ta.Model.wxai_v0, ta.StandardEndEffector.wxai_v0_leader, new_ip, False)
    out["after_reboot"] = int(driver.get_ip_method())
    driver.cleanup()
    return out


def set_manual_ip(ips: Sequence[str], mark: Mark = no_mark) -> Obs:
    """Set a new manual address (`ips[1]`, for the demo's 192.168.1.3), reboot, reconfigure
    at the new address. `mark("rebooted")` lets the caller check where the arm now listens
    before the 20 s configure timeout would tell."""
    driver = ta.TrossenArmDriver()
    _leader(driver, ips[0])
    out: Obs = {"current": driver.get_manual_ip()}
    driver.set_manual_ip(ips[1])
    out["new"] = driver.get_manual_ip()
    driver.cleanup(True)
    mark("rebooted")
    _leader(driver, ips[1])
    out["after_reboot"] = driver.get_manual_ip()
    driver.cleanup()
    return out


EFFORT_CORRECTIONS = [1.1, 1.1, 1.1, 1.25, 1.15, 1.15, 1.15]


def set_joint_characteristics(ips: Sequence[str], mark: Mark = no_mark) -> Obs:
    """Set effort corrections through the characteristics and through the dedicated setter, reboot,
    reconfigure, read them again (they live in the controller's EEPROM)."""
    driver = ta.TrossenArmDriver()
    _leader(driver, ips[0])
    out: Obs = {"current": [c.effort_correction for c in driver.get_joint_characteristics()]}
    characteristics = driver.get_joint_characteristics()
    for j, value in enumerate(EFFORT_CORRECTIONS):
        characteristics[j].effort_correction = value
    driver.set_joint_characteristics(characteristics)
    out["new"] = [c.effort_correction for c in driver.get_joint_characteristics()]
    out["dedicated_current"] = _floats(driver.get_effort_corrections())
    driver.set_effort_corrections(EFFORT_CORRECTIONS)
    out["dedicated_new"] = _floats(driver.get_effort_corrections())
    driver.cleanup(True)
    mark("rebooted")
    _leader(driver, ips[0])
    out["after_reboot"] = _floats(driver.get_effort_corrections())
    driver.cleanup()
    return out


def set_joint_limits(ips: Sequence[str], mark: Mark = no_mark) -> Obs:
    """Raise the arm joints' velocity_max by 20 %, give the gripper a velocity tolerance of
    20 % of its velocity_max, read them back."""
    driver = ta.TrossenArmDriver()
    _leader(driver, ips[0])
    before = read_configuration(driver)["joint_limits"]
    limits = driver.get_joint_limits()
    for j in range(len(limits) - 1):
        limits[j].velocity_max *= 1.2
    limits[-1].velocity_tolerance = limits[-1].velocity_max * 0.2
    driver.set_joint_limits(limits)
    after = read_configuration(driver)["joint_limits"]
    driver.cleanup()
    return {"before": before, "after": after}


def set_joints(ips: Sequence[str], mark: Mark = no_mark) -> Obs:
    """Replace the joint frames with the vendor's dated standard set; read them back."""
    driver = ta.TrossenArmDriver()
    _leader(driver, ips[0])
    before = [[*j.axis, *j.origin_xyz, *j.origin_rpy] for j in driver.get_joints()]
    driver.set_joints(ta.StandardJoints.wxai_v0_20260626)
    after = [[*j.axis, *j.origin_xyz, *j.origin_rpy] for j in driver.get_joints()]
    standard = [[*j.axis, *j.origin_xyz, *j.origin_rpy] for j in ta.StandardJoints.wxai_v0_20260626]
    driver.cleanup()
    return {"before": before, "after": after, "standard": standard}


def set_links(ips: Sequence[str], mark: Mark = no_mark) -> Obs:
    """Replace the link inertials with the vendor's dated standard set; read them back."""
    driver = ta.TrossenArmDriver()
    _leader(driver, ips[0])
    before = [_link(link) for link in driver.get_links()]
    driver.set_links(ta.StandardLinks.wxai_v0_20260626)
    after = [_link(link) for link in driver.get_links()]
    standard = [_link(link) for link in ta.StandardLinks.wxai_v0_20260626]
    driver.cleanup()
    return {"before": before, "after": after, "standard": standard}


def set_motor_parameters(ips: Sequence[str], mark: Mark = no_mark) -> Obs:
    """Replace the motor PID parameters with the vendor's latest standard set; read back."""
    driver = ta.TrossenArmDriver()
    _leader(driver, ips[0])
    before = read_configuration(driver)["motor_parameters"]
    driver.set_motor_parameters(ta.StandardMotorParameters.wxai_v0_latest)
    after = read_configuration(driver)["motor_parameters"]
    driver.cleanup()
    latest = [
        {
            str(int(mode)): [
                [p.position.kp, p.position.ki, p.position.kd, p.position.imax],
                [p.velocity.kp, p.velocity.ki, p.velocity.kd, p.velocity.imax],
            ]
            for mode, p in joint.items()
        }
        for joint in ta.StandardMotorParameters.wxai_v0_latest
    ]
    return {"before": before, "after": after, "latest": latest}


def set_mode(ips: Sequence[str], mark: Mark = no_mark) -> Obs:
    """Gripper to position, then the arm joints to position, then everything idle; the modes
    read after each step (the demo's Enter presses are the checkpoints)."""
    driver = ta.TrossenArmDriver()
    _leader(driver, ips[0])
    out: Obs = {}
    driver.set_gripper_mode(ta.Mode.position)
    out["gripper_position"] = [int(m) for m in driver.get_modes()]
    mark("gripper_position")
    driver.set_arm_modes(ta.Mode.position)
    out["arm_position"] = [int(m) for m in driver.get_modes()]
    mark("arm_position")
    driver.set_all_modes(ta.Mode.idle)
    out["all_idle"] = [int(m) for m in driver.get_modes()]
    mark("all_idle")
    driver.cleanup()
    return out


def joint_characteristics_finetune(
    ips: Sequence[str], mark: Mark = no_mark, increments: Sequence[float] = (1e-3, 2e-3, -3e-3)
) -> Obs:
    """Joint 0 in external effort (zero), the others idle; then the tuning loop, with the
    typed increments given by `increments` instead of a person (the demo loops until
    Ctrl-C), each added to joint 0's friction constant term."""
    driver = ta.TrossenArmDriver()
    _leader(driver, ips[0])
    index = 0
    modes = [ta.Mode.idle] * driver.get_num_joints()
    modes[index] = ta.Mode.external_effort
    driver.set_joint_modes(modes)
    driver.set_joint_external_effort(index, 0.0, False)
    mark("modes_set")
    seen = []
    for increment in increments:
        characteristics = driver.get_joint_characteristics()
        seen.append(characteristics[index].friction_constant_term)
        characteristics[index].friction_constant_term += increment
        driver.set_joint_characteristics(characteristics)
    seen.append(driver.get_joint_characteristics()[index].friction_constant_term)
    modes_read = [int(m) for m in driver.get_modes()]
    driver.cleanup()
    return {"friction_constant_term": seen, "increments": list(increments), "modes": modes_read}
