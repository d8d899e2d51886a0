"""Every vendor demo (trossen_arm 1.11 `demos/python`) against a default emulator.

Each test starts `python -m emulator --plant wxai` with no other flag than its addresses
(two `--arm-ip` for the two-arm demos), replays the demo call for call (demos_config.py,
demos_motion.py) with the 1.11 driver of this environment, and asserts what the demo's
comments promise, on the driver's readings and on the lab's ground truth (demos_checks.py).
Where a demo loops 20 s or until a key press, the replay's docstring says how long it runs.
Real time throughout: the vendor driver cannot follow the emulator's virtual clock.
"""

from __future__ import annotations

import functools
import math
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from interop_harness import Emulator, wait_until

from hostio.ports import free_loopback

ta = pytest.importorskip(
    "trossen_arm", reason="vendor driver trossen_arm not importable (no wheel for this platform)"
)

import demos_checks as chk  # noqa: E402
import demos_config as cfg  # noqa: E402
import demos_motion as mot  # noqa: E402
from demos_checks import CARTESIAN_TOL, CLOSED, HOME, JOINT_TOL, LIMITS, Sampler, Watch, near  # noqa: E402

pytestmark = pytest.mark.interop

POSE = [0.3, 0.8, 0.8, 0.2, -0.2, 0.3]
LOW = [-0.4, 0.5, 0.4, -0.3, 0.3, -0.5]
FIRMWARE = "1.11.1"
HOLD_S = 10.0
DRIFT_RAD = 1e-3
"""Gravity compensation: at most 1 mrad of drift on any arm joint over 10 s."""
TRACK_RAD = 0.05
"""Teleoperation: the follower within 0.05 rad of the leader on every arm joint."""


@pytest.fixture
def one(start_emulator: Callable[..., Emulator]) -> Emulator:
    return start_emulator("--plant", "wxai")


def start_two(start_emulator: Callable[..., Emulator], *flags: str) -> Emulator:
    """A daemon with two arms; the second address is probed free before the start, so if
    another run takes it meanwhile (the daemon exits on the bind), try a fresh one."""
    for attempt in range(3):
        try:
            return start_emulator("--plant", "wxai", *flags, "--arm-ip", free_loopback())
        except AssertionError:
            if attempt == 2:
                raise
    raise AssertionError("unreachable")


@pytest.fixture
def two(start_emulator: Callable[..., Emulator]) -> Emulator:
    return start_two(start_emulator)


def _ips(emu: Emulator) -> list[str]:
    return chk.ips_of(emu)


# --- discovery and the CLI ----------------------------------------------------------------------


def test_arm_discovery(one: Emulator) -> None:
    chk.check_arm_discovery(cfg.arm_discovery([one.ip]), one.ip, FIRMWARE)


CLI = Path(sys.executable).with_name("trossen-arm")


def _cli(*args: str, timeout: float = 30.0) -> subprocess.CompletedProcess[str]:
    pytest.importorskip("typer", reason='the CLI needs its extra: pip install "trossen-arm[cli]"')
    env = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1"}
    return subprocess.run(
        [str(CLI), *args], capture_output=True, text=True, timeout=timeout, env=env
    )


def test_cli_discover(one: Emulator) -> None:
    """`trossen-arm discover`, scanning only the emulator's host octet."""
    subnet, host = one.ip.rsplit(".", 1)
    run = _cli("discover", "--subnet", subnet, "--start", host, "--end", host)
    assert run.returncode == 0, run.stderr
    row = next(line for line in run.stdout.splitlines() if f"│ {one.ip} " in line)
    assert "wxai_v0" in row and FIRMWARE in row and "No error" in row, run.stdout


def test_cli_identify(one: Emulator) -> None:
    """`trossen-arm identify` opens the gripper to 30 mm and closes it to 10 mm."""
    with Sampler(one) as sampler:
        run = _cli("identify", "--ip", one.ip)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "Done." in run.stdout
    gripper = [s[1][0][6] for s in sampler.samples]
    assert max(gripper) == pytest.approx(0.030, abs=0.002)
    assert chk.arms(one)[0]["positions"][6] == pytest.approx(0.010, abs=0.002)


# --- configuration ------------------------------------------------------------------------------


def test_configuration_in_yaml(one: Emulator, tmp_path: Path) -> None:
    obs = cfg.configuration_in_yaml([one.ip], yaml=str(tmp_path / "configurations.yaml"))
    assert obs["after"] == obs["before"], "loading the saved file changes nothing"
    assert one.ip in obs["yaml"] and "8.8.8.8" in obs["yaml"]  # its manual IP: its address
    assert obs["before"]["modes"] == [0] * 7


def test_configure_cleanup(two: Emulator) -> None:
    watch = Watch(two)
    chk.check_configure_cleanup(cfg.configure_cleanup(_ips(two), watch), watch)


def test_set_factory_reset_flag(one: Emulator) -> None:
    chk.check_set_factory_reset_flag(cfg.set_factory_reset_flag([one.ip]))


def test_set_ip_method(one: Emulator) -> None:
    """DHCP, then a reboot: no DHCP server answers on loopback, so the arm keeps its address
    and the demo reconfigures there; the method read after the reboot is DHCP."""
    obs = cfg.set_ip_method([one.ip])
    assert (obs["current"], obs["new"]) == (int(ta.IPMethod.manual), int(ta.IPMethod.dhcp))
    assert obs["after_reboot"] == int(ta.IPMethod.dhcp)


def _answers(ip: str) -> bool:
    try:
        with socket.create_connection((ip, 50001), timeout=0.5):
            return True
    except OSError:
        return False


def test_set_manual_ip(one: Emulator) -> None:
    """After the reboot the arm answers at the new address (a free loopback one standing in
    for 192.168.1.3) and the lab shows it there; the old address no longer answers."""
    old, new = one.ip, free_loopback()

    def moved() -> None:
        wait_until(lambda: chk.ips_of(one) == [new], 3.0, f"the lab to show the arm at {new}")

    obs = cfg.set_manual_ip([old, new], Watch(one, {"rebooted": moved}))
    assert (obs["new"], obs["after_reboot"]) == (new, new)
    assert not _answers(old)


def test_set_joint_characteristics(one: Emulator) -> None:
    """The demo's corrections are the controller's defaults, so a first session sets 1.0
    everywhere (and leaves): the demo must then read 1.0, write its values, and read them
    again after the reboot (joint characteristics live in EEPROM)."""
    driver = ta.TrossenArmDriver()
    driver.configure(ta.Model.wxai_v0, ta.StandardEndEffector.wxai_v0_leader, one.ip, False)
    driver.set_effort_corrections([1.0] * 7)
    driver.cleanup()
    obs = cfg.set_joint_characteristics([one.ip])
    want = [chk.f32(x) for x in cfg.EFFORT_CORRECTIONS]
    assert obs["current"] == [1.0] * 7
    assert obs["new"] == obs["dedicated_current"] == obs["dedicated_new"] == want
    assert obs["after_reboot"] == want


def test_set_joint_limits(one: Emulator) -> None:
    chk.check_set_joint_limits(cfg.set_joint_limits([one.ip]))


def _f32_rows(rows: list[list[float]]) -> list[list[float]]:
    return [[chk.f32(x) for x in row] for row in rows]


def test_set_joints(one: Emulator) -> None:
    obs = cfg.set_joints([one.ip])
    assert obs["after"] == _f32_rows(obs["standard"])


def test_set_links(one: Emulator) -> None:
    obs = cfg.set_links([one.ip])
    assert obs["after"] == _f32_rows(obs["standard"])


def test_set_motor_parameters(one: Emulator) -> None:
    obs = cfg.set_motor_parameters([one.ip])
    want = [{mode: _f32_rows(loops) for mode, loops in joint.items()} for joint in obs["latest"]]
    # The emulator boots with the vendor's defaults, whose values equal wxai_v0_latest in
    # 1.11.0: the write is checked by the read-back, not by a change.
    assert obs["after"] == want


def test_set_mode(one: Emulator) -> None:
    watch = Watch(one)
    chk.check_set_mode(cfg.set_mode([one.ip], watch), watch)


def test_joint_characteristics_finetune(one: Emulator) -> None:
    """Three typed increments (1e-3, 2e-3, -3e-3) instead of a person's."""
    watch = Watch(one)
    chk.check_joint_characteristics_finetune(
        cfg.joint_characteristics_finetune([one.ip], watch), watch
    )


# --- motion -------------------------------------------------------------------------------------


def test_simple_move(one: Emulator) -> None:
    watch = Watch(one)
    chk.check_simple_move(mot.simple_move([one.ip], watch), watch)


def test_gripper_torque(one: Emulator) -> None:
    watch = Watch(one)
    chk.check_gripper_torque(mot.gripper_torque([one.ip], watch), watch)


def test_mixed_interpolation_space(one: Emulator) -> None:
    watch = Watch(one)
    chk.check_mixed_interpolation_space(mot.mixed_interpolation_space([one.ip], watch), watch)


def test_cartesian_position(one: Emulator) -> None:
    """Every one of the 14 Cartesian moves ends at its goal (position within 3 mm, angles
    within 0.01 rad), the tool frame being the flange."""
    obs = mot.cartesian_position([one.ip])
    for k, m in enumerate(obs["moves"][:-1]):
        near(m["reached"][:3], m["goal"][:3], CARTESIAN_TOL, f"move {k} position")
        near(m["reached"][3:], m["goal"][3:], 0.01, f"move {k} orientation")
    # The last goal is the start: the idle arm sagged a little below joint 1's lower limit
    # before the demo, so the move ends at the nearest reachable pose.
    near(obs["moves"][-1]["reached"][:3], obs["start"][:3], 0.01, "back at the start")


def _check_compliance(obs: dict[str, Any]) -> None:
    start, up, fwd = obs["start"], obs["up"], obs["forward"]
    assert up[2] - start[2] == pytest.approx(0.1, abs=CARTESIAN_TOL), "rose 0.1 m"
    near(fwd[:3], obs["setpoint"][:3], CARTESIAN_TOL, "forward 0.1 m")
    assert obs["hold_worst_m"] < 0.005, "the virtual spring holds the raised pose"
    near(obs["back"][:3], [start[0], start[1], start[2] + 0.1], CARTESIAN_TOL, "back 0.1 m")
    near(obs["end"][:3], start[:3], 0.01, "down 0.1 m, at the start")


def test_cartesian_external_effort(one: Emulator) -> None:
    obs = mot.cartesian_external_effort([one.ip], seconds=2.0)
    print(f"cartesian external effort: {obs['loops']} loops, worst {obs['hold_worst_m']:.4f} m")
    _check_compliance(obs)


def test_cartesian_velocity(one: Emulator) -> None:
    """Like the demo, the 1 kHz loop stops at its first overrun (on a shared 2-CPU host that
    is often the first iteration); the hold until then and the way back are asserted."""
    obs = mot.cartesian_velocity([one.ip], seconds=2.0)
    print(f"cartesian velocity: {obs['loops']} loops, overran {obs['overran']}")
    _check_compliance(obs)


def _pchip_ok(run: dict[str, Any], sleep: list[float]) -> None:
    """Home reached during the trajectory's 3–4 s hold, and back at the start at the end. The
    start is where the idle arm sagged after configure, a little below the lower limit of
    joints 1 and 2 (0 rad); the controller clamps that goal to the limit."""
    # Less loaded runs: home within 0.02 rad, tracking within 0.2 rad; with the host loaded
    # (load average 5-6 on 2 CPUs) the streaming loop starves and 0.08 / 0.36 rad were seen. The
    # bounds assert the outcome (home reached, the trajectory followed), not the host.
    assert run["home_error"] < 0.1, "the trajectory's home hold (3–4 s) is reached"
    assert run["worst_tracking"] < 0.5, "the trajectory is followed"
    near(run["end"][:6], _clamped(sleep)[:6], 0.02, "back at the start pose")


def _clamped(pose: list[float]) -> list[float]:
    """Where the controller takes a position command: clamped to the joints' limits."""
    return [
        min(max(q, lim.position_min), lim.position_max)
        for q, lim in zip(pose, LIMITS[:7], strict=True)
    ]


def test_move(one: Emulator) -> None:
    """The 7 s PCHIP trajectory (not plotted: matplotlib is not a dependency here)."""
    obs = mot.move([one.ip])
    print(f"move: {obs['loops']} loops, tracking {obs['worst_tracking']:.4f} rad")
    _pchip_ok(obs, obs["sleep"])


def test_move_two(two: Emulator) -> None:
    obs = mot.move_two(_ips(two))
    _pchip_ok(obs["leader"], obs["sleeps"][0])
    _pchip_ok(obs["follower"], obs["sleeps"][1])


def _peak_wrist_velocity(sampler: Sampler) -> float:
    return max(abs(s[2][0][5]) for s in sampler.samples)


def test_error_recovery_and_logging(one: Emulator, tmp_path: Path) -> None:
    """The step the arm cannot follow raises: the wrist's position loop asks more than its
    velocity limit, the joint overspeeds and the firmware latches joint_limit_exceeded. After
    cleanup + configure(clear_error) the arm returns to sleep (the sagged start pose, clamped
    to the limits as every position command is); the driver's log lines reach the demo's
    Python logging file."""
    with Sampler(one) as sampler:
        obs = mot.error_recovery_and_logging([one.ip], log=str(tmp_path / "demo.log"))
    print(f"error recovery: peak |v5| = {_peak_wrist_velocity(sampler):.3f} rad/s")
    assert "Controller firmware version" in obs["log"], "the driver logs through Python logging"
    near(obs["home"][:6], HOME, JOINT_TOL, "home")
    near(obs["end"][:6], _clamped(obs["sleep"])[:6], JOINT_TOL, "back at sleep")
    assert obs["error_information"] == "No error"
    assert obs["error"] is not None, "the discontinuity raised"
    assert "Joint 5 velocity limit exceeded" in obs["error"], obs["error"]


# --- effort modes -------------------------------------------------------------------------------


def test_gravity_compensation(two: Emulator) -> None:
    """Zero external effort holds the arm where it is left: at most 1 mrad of drift over 10 s,
    at three poses (LOW, home, POSE), with the leader end effector on one arm and the
    follower's on the other, both holding at the same time. (Not the pose the idle arm sags
    to after configure: it lies below joints 1 and 2's lower limit, against the stop.)"""
    ips = _ips(two)
    drift: dict[tuple[int, int], float] = {}

    def hold(arm: int, pose: int) -> None:
        q0 = chk.arms(two)[arm]["positions"]
        worst, t0 = 0.0, time.monotonic()
        while time.monotonic() - t0 < HOLD_S:
            q = chk.arms(two)[arm]["positions"]
            worst = max(worst, *(abs(q[j] - q0[j]) for j in range(6)))
            time.sleep(0.02)
        drift[(arm, pose)] = worst

    poses = (LOW, HOME, POSE)
    errors: list[BaseException] = []

    def run(arm: int, end_effector: str) -> None:
        marks: dict[str, Callable[[], None]] = {
            f"floating:{i}": functools.partial(hold, arm, i) for i in range(3)
        }
        try:
            mot.gravity_compensation([ips[arm]], Watch(two, marks), end_effector, poses)
        except BaseException as exc:
            errors.append(exc)

    threads = [
        threading.Thread(target=run, args=(0, "wxai_v0_leader")),
        threading.Thread(target=run, args=(1, "wxai_v0_follower")),
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60.0)
    assert not errors, errors
    print("gravity compensation drift (rad):", {k: f"{v:.2e}" for k, v in sorted(drift.items())})
    assert len(drift) == 6
    assert max(drift.values()) <= DRIFT_RAD, drift


def test_gravity_compensation_partial(one: Emulator) -> None:
    """Half the gravity compensation: half of gravity is left, so the arm sinks (the tool's
    height, from the driver's robot output, drops). The replay places the arm at POSE
    (home balances the upper arm upright: when it tips is chance) and runs the loop 0.2 s.
    The arm falls at about half of g: 0.44 m in 0.4 s, when the wrist (joint 3) is within
    10 % of its 9.42 rad/s velocity limit, and a slow host that ran the loop a few
    milliseconds longer latched "Joint 3 velocity limit exceeded". Falling from rest, the wrist
    is at about half that speed at 0.2 s (inferred, not measured)."""
    obs = mot.gravity_compensation_partial([one.ip], seconds=0.2, pose=POSE)
    assert "error" not in obs, obs.get("error")
    z0, z1 = obs["tool_z"]
    moved = max(abs(a - b) for a, b in zip(obs["q1"][:6], obs["q0"][:6], strict=True))
    print(f"partial: the tool sank {z0 - z1:+.3f} m, joints moved up to {moved:.3f} rad")
    # Full compensation holds within microradians (test_gravity_compensation); with half the
    # tool sinks centimetres in 0.2 s.
    assert z1 < z0 - 0.02
    assert moved > 0.05


def test_teleoperation(two: Emulator) -> None:
    """The lab pushes the leader's base like a hand (+0.5 Nm for 0.6 s, -0.5 for 0.6 s, then
    nothing) during a 4 s teleoperation (the demo's is 20 s): the follower tracks the leader
    within 0.05 rad on every arm joint while the leader swings by more than 0.1 rad."""
    window: dict[str, float] = {}

    def push() -> None:
        for effort in (0.5, -0.5, 0.0):
            two.lab("disturbance", joint=0, effort=effort, arm=0)
            time.sleep(0.6)  # the hand's push lasts 0.6 s: the experiment, not a sync

    def start() -> None:
        window["t0"] = time.monotonic()
        threading.Thread(target=push, daemon=True).start()

    watch = Watch(
        two, {"teleoperating": start, "released": lambda: window.update(t1=time.monotonic())}
    )
    with Sampler(two) as sampler:
        obs = mot.teleoperation(_ips(two), watch, seconds=4.0)
    during = sampler.between(window["t0"] + 0.1, window["t1"])
    swing = max(s[1][0][0] for s in during) - min(s[1][0][0] for s in during)
    lag = max(max(abs(s[1][1][j] - s[1][0][j]) for j in range(6)) for s in during)
    print(f"teleoperation: leader swing {swing:.3f} rad, worst follower error {lag:.4f} rad")
    assert swing > 0.1
    assert lag < TRACK_RAD
    for end in obs["end"]:
        near(end[:6], [0.0] * 6, JOINT_TOL, "both arms at zeros at the end")
    assert obs["end"][0][6] <= CLOSED


# --- the controller's log, as error_recovery_and_logging prints it -----------------------------


def _log_times(message: str) -> list[float]:
    """The 'driver connection lost at T s' times in the controller log an error carries."""
    import re

    return [float(t) for t in re.findall(r"driver connection lost at ([0-9.]+) s", message)]


def _age_s(pid: int) -> float:
    """How long process `pid` has run (from /proc: its start in clock ticks since boot)."""
    start_ticks = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19])
    uptime = float(Path("/proc/uptime").read_text().split()[0])
    return uptime - start_ticks / os.sysconf("SC_CLK_TCK")


def test_controller_log_counts_from_power_on_and_from_each_reboot(one: Emulator) -> None:
    """The log the driver appends to an error counts 'since powered on': from the daemon's
    start, and again from each reboot (`cleanup(True)`), not from the host's boot."""
    started = time.monotonic()
    driver = ta.TrossenArmDriver()

    def configure() -> None:
        driver.configure(ta.Model.wxai_v0, ta.StandardEndEffector.wxai_v0_follower, one.ip, False)

    def error_log() -> str:
        driver.set_all_modes(ta.Mode.position)
        driver.set_joint_position(0, math.nan, 0.0, False)
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            try:
                driver.get_all_positions()
            except RuntimeError as exc:
                return str(exc)
        raise AssertionError("no error surfaced")

    configure()
    driver.cleanup()  # logged as a lost connection, at the controller's time
    configure()
    first = _log_times(error_log())
    assert first and 0 <= first[-1] <= _age_s(one.process.pid), "counted from the daemon's start"
    driver.cleanup()
    driver.configure(ta.Model.wxai_v0, ta.StandardEndEffector.wxai_v0_follower, one.ip, True)
    # The experiment: let the daemon's clock pass 1 s, so one not reset by the reboot shows.
    time.sleep(max(0.0, started + 1.0 - time.monotonic()))
    rebooted = time.monotonic()  # before the request: the reboot happens within it
    driver.cleanup(True)
    configure()
    driver.cleanup()
    configure()
    second = _log_times(error_log())
    assert second and 0 <= second[-1] <= time.monotonic() - rebooted
    driver.cleanup()
