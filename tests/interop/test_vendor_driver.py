"""The unmodified vendor driver (`trossen_arm.TrossenArmDriver`) against the emulator daemon.

Every test starts its own `python -m emulator` on a fresh loopback address (see conftest) and
configures the driver with the standard follower end effector:
`configure(Model.wxai_v0, StandardEndEffector.wxai_v0_follower, ip, False, 5.0)`.

Where a test waits real time (velocity for 1 s, a 2 s hold, a 0.2 s fall) that time *is* the
experiment; everything else polls a condition with a deadline.
"""

from __future__ import annotations

import importlib.metadata
import json
import math
import struct
import subprocess
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pytest
from interop_harness import Arm, Emulator, older_driver_python, wait_until

from protocol.description import ArmDescription, standard_wxai_v0

ta = pytest.importorskip(
    "trossen_arm", reason="vendor driver trossen_arm not importable (no wheel for this platform)"
)

pytestmark = pytest.mark.interop

POSE = [0.3, 0.8, 0.8, 0.2, -0.2, 0.3]
"""A pose well inside every joint's limits, away from singularities."""
RAISED = [0.0, 1.2, 0.8, 0.0, 0.0, 0.0]
"""The upper arm raised, so the shoulder (joint 1) carries a large gravity torque."""
LIMIT_FIELDS = (
    "position_min",
    "position_max",
    "position_tolerance",
    "velocity_max",
    "velocity_tolerance",
    "effort_max",
    "effort_tolerance",
)
CHARACTERISTIC_GETTERS = {
    "effort_correction": "get_effort_corrections",
    "friction_transition_velocity": "get_friction_transition_velocities",
    "friction_constant_term": "get_friction_constant_terms",
    "friction_coulomb_coef": "get_friction_coulomb_coefs",
    "friction_viscous_coef": "get_friction_viscous_coefs",
    "position_offset": "get_position_offsets",
}
PID_FIELDS = ("kp", "ki", "kd", "imax")
INFINITE = "Robot input with infinite values received"
LOG_HEADER = "Latest log on the arm controller since powered on"


def f32(x: float) -> float:
    """What a value becomes after a trip through the wire's float32."""
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


def assert_f32(got: Sequence[float], want: Sequence[float], what: str) -> None:
    got, want = [float(g) for g in got], [f32(w) for w in want]
    assert got == want, f"{what}: driver read {got}, emulator holds {want}"


def link_floats(link: Any) -> list[float]:
    return [link.mass, *link.inertia, *link.origin_xyz, *link.origin_rpy]


def tracking_errors(arm: Arm, goal: Sequence[float]) -> list[float]:
    q = arm.driver.get_arm_positions()
    return [abs(q[j] - goal[j]) for j in range(len(goal))]


def assert_reached(arm: Arm, goal: Sequence[float]) -> list[float]:
    """Every arm joint within its position tolerance of `goal` (polled, 2 s deadline)."""
    tolerance = [lim.position_tolerance for lim in arm.driver.get_joint_limits()]
    wait_until(
        lambda: all(e <= tolerance[j] for j, e in enumerate(tracking_errors(arm, goal))),
        2.0,
        f"the arm to reach {goal} within {tolerance[:6]}",
    )
    return tracking_errors(arm, goal)


def hold_deviation(arm: Arm, seconds: float) -> tuple[list[float], str | None]:
    """Largest |q − q(0)| per arm joint over `seconds`; and the driver's error, if one came."""
    driver = arm.driver
    q0 = list(driver.get_arm_positions())
    worst = [0.0] * len(q0)
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < seconds:
            q = driver.get_arm_positions()
            worst = [max(w, abs(q[j] - q0[j])) for j, w in enumerate(worst)]
            time.sleep(0.005)
    except RuntimeError as exc:  # e.g. a joint that fell into its limit
        q = arm.emu.status()["positions"]
        worst = [max(w, abs(q[j] - q0[j])) for j, w in enumerate(worst)]
        return worst, str(exc)
    return worst, None


# --- the configuration battery (also run by the firmware-version tests) ------------------------


def check_configuration(driver: Any, desc: ArmDescription, firmware: str, ip: str) -> None:
    """Every get_* configuration call returns what the emulator booted with."""
    limits = driver.get_joint_limits()
    assert len(limits) == desc.num_joints
    for j, (got, want) in enumerate(zip(limits, desc.joint_limits, strict=True)):
        assert_f32(
            [getattr(got, n) for n in LIMIT_FIELDS],
            [getattr(want, n) for n in LIMIT_FIELDS],
            f"joint {j} limits",
        )

    motor = driver.get_motor_parameters()
    vendor = ta.StandardMotorParameters.wxai_v0_default
    assert len(motor) == len(vendor) == desc.num_joints
    for j, joint in enumerate(motor):
        for mode in ta.Mode.__members__.values():
            ours = desc.motor_parameters[j].for_mode(int(mode))
            for loop in ("position", "velocity"):
                got = [getattr(getattr(joint[mode], loop), f) for f in PID_FIELDS]
                assert_f32(
                    got,
                    [getattr(getattr(vendor[j][mode], loop), f) for f in PID_FIELDS],
                    f"joint {j} {mode.name} {loop} PID vs the vendor's wxai_v0_default",
                )
                assert_f32(
                    got,
                    [getattr(getattr(ours, loop), f) for f in PID_FIELDS],
                    f"joint {j} {mode.name} {loop} PID vs the emulator's boot description",
                )

    if hasattr(driver, "get_links"):  # 1.11: links and joints are configuration too
        links = driver.get_links()
        assert len(links) == len(desc.links) == 9
        for i, (got, want) in enumerate(zip(links, desc.links, strict=True)):
            assert_f32(
                link_floats(got),
                [want.mass, *want.inertia, *want.origin_xyz, *want.origin_rpy],
                f"link {i}",
            )
        joints = driver.get_joints()
        assert len(joints) == len(desc.joints) == 8
        for i, (got, want) in enumerate(zip(joints, desc.joints, strict=True)):
            assert_f32(
                [*got.axis, *got.origin_xyz, *got.origin_rpy],
                [*want.axis, *want.origin_xyz, *want.origin_rpy],
                f"joint frame {i}",
            )

    ee, follower = driver.get_end_effector(), ta.StandardEndEffector.wxai_v0_follower
    for part in ("palm", "finger_left", "finger_right"):
        assert_f32(
            link_floats(getattr(ee, part)),
            link_floats(getattr(follower, part)),
            f"end effector {part}",
        )
    assert_f32(
        [ee.offset_finger_left, ee.offset_finger_right, ee.pitch_circle_radius],
        [follower.offset_finger_left, follower.offset_finger_right, follower.pitch_circle_radius],
        "end effector geometry",
    )
    assert list(ee.t_flange_tool) == list(follower.t_flange_tool)  # driver-side, never sent

    chars = driver.get_joint_characteristics()
    assert len(chars) == desc.num_joints
    for name, getter in CHARACTERISTIC_GETTERS.items():
        want = [getattr(c, name) for c in desc.joint_characteristics]
        assert_f32([getattr(c, name) for c in chars], want, f"joint characteristics {name}")
        assert_f32(list(getattr(driver, getter)()), want, getter)

    assert list(driver.get_modes()) == [ta.Mode.idle] * desc.num_joints
    assert driver.get_ip_method() == ta.IPMethod.manual
    # A factory-fresh controller's manual IP is the address it answers on (the vendor's
    # 192.168.1.2; the emulator's own address here).
    assert driver.get_manual_ip() == ip
    assert driver.get_dns() == "8.8.8.8"
    assert driver.get_gateway() == "192.168.1.1"
    assert driver.get_subnet() == "255.255.255.0"
    assert driver.get_factory_reset_flag() is False
    assert driver.get_controller_version() == firmware
    assert driver.get_error_information() == "No error"


def check_nan_error(arm: Arm, send_nan: Callable[[Any], None]) -> str:
    """Position mode, a non-finite command → robot_input_infinite with the controller log;
    then configure(clear_error=True) recovers and a move works again. Returns the message."""
    arm.move_to(POSE)
    send_nan(arm.driver)
    message = arm.driver_error()
    assert isinstance(message, str)
    assert INFINITE in message
    assert LOG_HEADER in message, "the driver appends the controller log to the error"
    assert "Joint 0" in message and "NaN" in message, message
    status = arm.emu.status()
    assert status["error_state"] == "robot_input_infinite"
    assert status["modes"] == ["position"] * 7  # configured modes kept; effective modes idle

    arm.recover()
    assert arm.driver.get_error_information() == "No error"
    assert arm.emu.status()["error_state"] == "none"
    goal = [0.1, 0.9, 0.7, 0.0, 0.1, 0.0]
    arm.move_to(goal)
    assert_reached(arm, goal)
    return message


# --- 1. configuration ------------------------------------------------------------------------


def test_configure_reads_the_emulator_configuration_and_writes_stick(
    emulator: Emulator, connect: Callable[..., Arm]
) -> None:
    arm = connect(emulator)
    driver = arm.driver
    assert driver.get_is_configured()
    check_configuration(driver, standard_wxai_v0(), "1.11.1", emulator.ip)

    limits = driver.get_joint_limits()
    limits[0].velocity_max = 5.0
    driver.set_joint_limits(limits)
    motor = driver.get_motor_parameters()
    motor[1][ta.Mode.position].position.kp = 20.0
    driver.set_motor_parameters(motor)
    driver.set_manual_ip("192.168.1.42")

    def check_written() -> None:
        read = driver.get_joint_limits()
        assert read[0].velocity_max == 5.0
        assert read[1].velocity_max == f32(2 * math.pi)  # the others untouched
        gains = driver.get_motor_parameters()
        assert gains[1][ta.Mode.position].position.kp == 20.0
        assert gains[0][ta.Mode.position].position.kp == 16.0
        assert driver.get_manual_ip() == "192.168.1.42"

    check_written()
    # A fresh session reads them from the controller, not from the driver's memory.
    driver.cleanup()
    arm.configure()
    check_written()
    driver.cleanup()


# --- 2. position ---------------------------------------------------------------------------


def test_position_move_reaches_the_goal(emulator: Emulator, connect: Callable[..., Arm]) -> None:
    arm = connect(emulator)
    t0 = time.monotonic()
    arm.move_to(POSE, goal_time=2.0)
    elapsed = time.monotonic() - t0
    errors = assert_reached(arm, POSE)
    print(f"position: move took {elapsed:.3f} s, |q - goal| = {[round(e, 4) for e in errors]}")
    assert elapsed >= 2.0  # blocking: the driver ran the whole trajectory
    arm.driver.cleanup()


# --- 3. velocity ---------------------------------------------------------------------------


def test_velocity_mode_integrates_to_the_commanded_distance(
    emulator: Emulator, connect: Callable[..., Arm]
) -> None:
    arm = connect(emulator)
    driver = arm.driver
    arm.move_to(POSE)
    arm.switch(lambda: driver.set_joint_modes([ta.Mode.velocity] + [ta.Mode.position] * 6))
    q0 = driver.get_joint_position(0)
    t0 = time.monotonic()
    driver.set_joint_velocity(0, 0.2, 0.0, False)
    time.sleep(max(0.0, t0 + 1.0 - time.monotonic()))  # the experiment: 1 s at 0.2 rad/s
    driver.set_joint_velocity(0, 0.0, 0.0, False)
    elapsed = time.monotonic() - t0
    wait_until(lambda: abs(driver.get_joint_velocity(0)) < 1e-3, 2.0, "joint 0 to stop")
    moved = driver.get_joint_position(0) - q0
    expected = 0.2 * elapsed
    print(f"velocity: moved {moved:.4f} rad in {elapsed:.4f} s (expected {expected:.4f})")
    assert moved == pytest.approx(expected, abs=0.02)
    assert arm.emu.status()["error_state"] == "none"
    driver.cleanup()


# --- 4. external effort ----------------------------------------------------------------------


def _external_effort_hold(arm: Arm) -> tuple[list[float], str | None]:
    arm.move_to(POSE)
    arm.switch(lambda: arm.driver.set_arm_modes(ta.Mode.external_effort))
    assert arm.emu.status()["modes"] == ["external_effort"] * 6 + ["position"]
    return hold_deviation(arm, 2.0)


def test_external_effort_zero_holds_the_arm_without_payload(
    start_emulator: Callable[..., Emulator], connect: Callable[..., Arm]
) -> None:
    """Zero external effort = gravity compensation: the arm floats where it was left.

    The emulator runs with `--payload-kg 0`: the controller's model (links + the configured end
    effector) then matches the plant. A payload the controller was not told of is an external
    effort it does not compensate (see the next test).
    """
    arm = connect(start_emulator("--payload-kg", "0"))
    worst, error = _external_effort_hold(arm)
    print(f"external effort, no payload: max |Δq| over 2 s = {[f'{w:.2e}' for w in worst]}")
    assert error is None
    assert max(worst) < 0.01
    arm.driver.cleanup()


def test_external_effort_zero_sags_with_an_unknown_payload(
    start_emulator: Callable[..., Emulator], connect: Callable[..., Arm]
) -> None:
    """0.2 kg at the tool that the controller was not told of: the hold sags."""
    arm = connect(start_emulator("--payload-kg", "0.2"))
    worst, error = _external_effort_hold(arm)
    print(
        f"external effort, 0.2 kg unknown payload: max |Δq| over 2 s = "
        f"{[round(w, 4) for w in worst]} (error: {error and error.splitlines()[0]})"
    )
    assert max(worst) > 0.01
    arm.driver.cleanup()


# --- 5. effort -------------------------------------------------------------------------------


def test_effort_zero_lets_the_shoulder_fall(
    start_emulator: Callable[..., Emulator], connect: Callable[..., Arm]
) -> None:
    """Effort mode has no built-in compensation: zero effort on joint 1 and it falls."""
    arm = connect(start_emulator("--payload-kg", "0"))
    driver = arm.driver
    mark: dict[str, float] = {}

    def release_shoulder() -> None:
        mark["gravity"] = driver.get_joint_compensation_effort(1)
        mark["q"] = driver.get_joint_position(1)
        mark["t"] = time.monotonic()
        driver.set_joint_modes([ta.Mode.position, ta.Mode.effort] + [ta.Mode.position] * 5)

    arm.move_to(RAISED)
    arm.switch(release_shoulder)
    error = None
    try:
        wait_until(lambda: time.monotonic() - mark["t"] >= 0.2, 1.0, "0.2 s of falling")
        q, v = driver.get_joint_position(1), driver.get_joint_velocity(1)
    except RuntimeError as exc:  # fell into a limit before we looked: the lab still knows
        error = str(exc)
        status = arm.emu.status()
        q, v = status["positions"][1], status["velocities"][1]
    fell = q - mark["q"]
    print(
        f"effort: joint 1 moved {fell:+.4f} rad at {v:+.3f} rad/s 0.2 s after release "
        f"(holding torque was {mark['gravity']:+.3f} Nm; error: {error and error[:60]})"
    )
    assert abs(fell) > 0.05
    assert math.copysign(1, fell) == -math.copysign(1, mark["gravity"]), "falls with gravity"
    driver.cleanup()


# --- 6. NaN ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "send_nan",
    [
        pytest.param(lambda d: d.set_joint_position(0, math.nan, 0.0, False), id="joint"),
        pytest.param(lambda d: d.set_all_positions([math.nan] * 7, 0.0, False), id="all"),
    ],
)
def test_nan_input_latches_robot_input_infinite_and_clears(
    emulator: Emulator, connect: Callable[..., Arm], send_nan: Callable[[Any], None]
) -> None:
    arm = connect(emulator)
    message = check_nan_error(arm, send_nan)
    print("nan:", message.splitlines()[:2])
    arm.driver.cleanup()


# --- 7. limits -------------------------------------------------------------------------------


def test_step_beyond_the_velocity_limit_latches_joint_limit_exceeded(
    start_emulator: Callable[..., Emulator], connect: Callable[..., Arm]
) -> None:
    """A 2.5 rad step in 0 s on joint 0 overshoots its velocity limit (tolerance 0).

    With 0.2 kg at the tool the base's swing overshoots; the bare arm's reaches the limit
    within 0.01 rad/s and stays under it (see the emulator's notes on limit trips)."""
    arm = connect(start_emulator("--payload-kg", "0.2"))
    driver = arm.driver
    arm.move_to(POSE)
    driver.set_joint_position(0, POSE[0] + 2.5, 0.0, False)
    message = arm.driver_error()
    print("limit:", message.splitlines()[:2])
    assert "Joint limit exceeded" in message
    assert LOG_HEADER in message
    assert "Joint 0" in message, "the controller log names the joint"
    assert arm.emu.status()["error_state"] == "joint_limit_exceeded"
    arm.recover()
    assert driver.get_error_information() == "No error"
    driver.cleanup()


# --- 8. other firmware lines -----------------------------------------------------------------


def _driver_minor() -> tuple[int, int]:
    major, minor, *_ = importlib.metadata.version("trossen_arm").split(".")
    return int(major), int(minor)


@pytest.mark.parametrize("line", ["1.9", "1.10"])
def test_battery_against_an_older_firmware_with_its_driver(
    start_emulator: Callable[..., Emulator], line: str
) -> None:
    """The same battery with the 1.9 / 1.10 driver, each in its own environment
    (`make test` builds `.venv-driver-1.9` and `.venv-driver-1.10`, or for another Python
    `.venv-py3.X-driver-1.9` ...; see `older_driver_python`), against
    `--firmware-version 1.9` / `1.10`."""
    python = older_driver_python(line)
    if not python.exists():
        pytest.skip(f"{python.parent.parent.name} not built (make driver-venvs; x86_64 only)")
    emu = start_emulator("--firmware-version", line)
    run = subprocess.run(
        [str(python), str(Path(__file__).with_name("older_driver_battery.py")), emu.ip],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    result = json.loads(run.stdout.strip().splitlines()[-1])
    print(f"{line}: driver {result['driver']}, controller {result['controller']}")
    assert result["driver"].startswith(f"v{line}.") or result["driver"].startswith(f"{line}.")
    assert result["controller"].lstrip("v").startswith(f"{line}.")
    desc = standard_wxai_v0()
    for got, lim in zip(result["limits"], desc.joint_limits, strict=True):
        want = [
            lim.position_min,
            lim.position_max,
            lim.position_tolerance,
            lim.velocity_max,
            lim.effort_max,
        ]
        assert got == pytest.approx(want, rel=1e-6, abs=1e-6)
    assert result["position_kp"] == [p.position.position.kp for p in desc.motor_parameters]
    assert all(abs(e) < tol for e, tol in zip(result["reached"], result["tolerances"], strict=True))
    assert "Robot input with infinite values received" in result["nan_error"]
    assert result["after_clear"] == "No error"


def test_driver_1_11_refuses_firmware_1_10(start_emulator: Callable[..., Emulator]) -> None:
    if _driver_minor() != (1, 11):
        pytest.skip("this check is written for the 1.11 driver")
    emu = start_emulator("--firmware-version", "1.10")
    driver = ta.TrossenArmDriver()
    with pytest.raises(Exception, match="major and minor versions of the driver and controller"):
        driver.configure(
            ta.Model.wxai_v0, ta.StandardEndEffector.wxai_v0_follower, emu.ip, False, 5.0
        )
    assert not driver.get_is_configured()
    assert emu.counters()["handshakes"] == 1  # it got as far as the handshake's version bytes
    driver.cleanup()
