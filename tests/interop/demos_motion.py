"""The vendor's motion demos (trossen_arm 1.11, `demos/python/*.py`), replayed call for call.

See demos_config.py for the conventions: the demo's calls in its order with its arguments,
what it prints returned as data, `mark(label)` at its checkpoints; where a demo loops for 20 s
or until Ctrl-C the replay runs `seconds` (its docstring says how long and why that is enough).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import trossen_arm as ta
from demos_config import HOME, Mark, Obs, _floats, _leader, no_mark, settle

CARTESIAN = ta.InterpolationSpace.cartesian


def _after(driver: Any) -> None:
    """Before reading where a blocking move went: at most 1 s for the arm to come to rest.
    A blocking call returns at its goal time; on a loaded host the driver's last setpoints
    may still be on their way (a read-only pause; the demo's next command is unchanged)."""
    settle(driver, timeout=1.0, quiet=0.1)


def _cartesian(driver: Any) -> list[float]:
    _after(driver)
    return _floats(driver.get_cartesian_positions())


def _joints(driver: Any) -> list[float]:
    _after(driver)
    return _floats(driver.get_all_positions())


# --- Cartesian ----------------------------------------------------------------------------------


def cartesian_position(ips: Sequence[str], mark: Mark = no_mark) -> Obs:
    """Tool frame moved onto the flange, then 14 Cartesian moves (up, up, left, forward,
    yaw/pitch/roll +0.5 rad and back, down, right, back, down), each the driver's default
    2 s blocking move. Returns each move's goal and the pose the driver read after it."""
    driver = ta.TrossenArmDriver()
    _leader(driver, ips[0])
    end_effector = driver.get_end_effector()
    end_effector.t_flange_tool[0] = 0.0
    driver.set_end_effector(end_effector)
    driver.set_arm_modes(ta.Mode.position)
    p = driver.get_cartesian_positions()
    start = _floats(p)
    steps = [(2, 0.1), (2, 0.1), (1, 0.1), (0, 0.1), (5, 0.5), (4, 0.5), (3, 0.5)]
    steps += [(5, -0.5), (4, -0.5), (3, -0.5), (2, -0.1), (1, -0.1), (0, -0.1), (2, -0.1)]
    moves = []
    for axis, delta in steps:
        p[axis] += delta
        driver.set_cartesian_positions(p, CARTESIAN)
        moves.append({"goal": _floats(p), "reached": _cartesian(driver)})
    driver.cleanup()
    return {"start": start, "moves": moves}


def _up_and_forward(driver: Any) -> tuple[np.ndarray, Obs]:
    """The start of both Cartesian-compliance demos: position mode, up 0.1 m, forward 0.1 m."""
    driver.set_arm_modes(ta.Mode.position)
    p = np.array(driver.get_cartesian_positions())
    out: Obs = {"start": _floats(p)}
    p[2] += 0.1
    driver.set_cartesian_positions(p, CARTESIAN)
    out["up"] = _cartesian(driver)
    p[0] += 0.1
    driver.set_cartesian_positions(p, CARTESIAN)
    out["forward"] = _cartesian(driver)
    out["setpoint"] = _floats(p)
    return p, out


def _back_and_down(driver: Any, p: np.ndarray, out: Obs) -> Obs:
    driver.set_arm_modes(ta.Mode.position)
    p[0] -= 0.1
    driver.set_cartesian_positions(p, CARTESIAN)
    out["back"] = _cartesian(driver)
    p[2] -= 0.1
    driver.set_cartesian_positions(p, CARTESIAN)
    out["end"] = _cartesian(driver)
    driver.cleanup()
    return out


def cartesian_external_effort(
    ips: Sequence[str], mark: Mark = no_mark, seconds: float = 2.0
) -> Obs:
    """A virtual Cartesian spring-damper in external-effort mode around the raised pose. The
    demo runs it 20 s for a person to push the arm; unpushed it is a hold, and `seconds` of
    it show whether it holds. Returns the largest distance from the setpoint meanwhile."""
    driver = ta.TrossenArmDriver()
    _leader(driver, ips[0])
    p, out = _up_and_forward(driver)
    r = driver.get_robot_output()
    stiffness = np.array([200.0, 40.0, 200.0, 20.0, 20.0, 20.0])
    damping = np.array([2.0, 0.4, 2.0, 0.2, 0.2, 0.2])
    driver.set_arm_modes(ta.Mode.external_effort)
    mark("compliant")
    worst, loops = 0.0, 0
    end = time.time() + seconds
    while time.time() < end:
        r = driver.get_robot_output()
        r.cartesian.external_efforts = stiffness * (p - r.cartesian.positions) - damping * (
            r.cartesian.velocities
        )
        driver.set_cartesian_external_efforts(r.cartesian.external_efforts, CARTESIAN, 0.0, False)
        worst = max(worst, float(np.linalg.norm((p - r.cartesian.positions)[:3])))
        loops += 1
    out.update(hold_worst_m=worst, loops=loops)
    return _back_and_down(driver, p, out)


def cartesian_velocity(ips: Sequence[str], mark: Mark = no_mark, seconds: float = 2.0) -> Obs:
    """A virtual Cartesian mass-spring-damper integrated at 1 kHz into velocity commands
    around the raised pose; the demo runs it 20 s (and, like the demo, the loop gives up the
    moment one iteration overruns 1 ms). `seconds` of the unpushed hold show whether it
    holds."""
    driver = ta.TrossenArmDriver()
    _leader(driver, ips[0])
    p, out = _up_and_forward(driver)
    r = driver.get_robot_output()
    mass = np.array([0.5, 0.5, 0.5, 0.05, 0.05, 0.05])
    stiffness = np.array([1000.0, 200.0, 1000.0, 200.0, 200.0, 200.0])
    damping = np.array([100.0, 20.0, 100.0, 20.0, 20.0, 20.0])
    driver.set_arm_modes(ta.Mode.velocity)
    mark("compliant")
    end, dt = time.time() + seconds, 1e-3
    worst, loops, overran = 0.0, 0, False
    while True:
        t0 = time.time()
        if t0 > end:
            break
        r = driver.get_robot_output()
        r.cartesian.velocities += (
            dt
            * (
                stiffness * (p - r.cartesian.positions)
                - damping * r.cartesian.velocities
                - r.cartesian.external_efforts
            )
            / mass
        )
        driver.set_cartesian_velocities(r.cartesian.velocities, CARTESIAN, 0.0, False)
        worst = max(worst, float(np.linalg.norm((p - r.cartesian.positions)[:3])))
        loops += 1
        elapsed = time.time() - t0
        if elapsed > dt:
            overran = True
            break
        time.sleep(dt - elapsed)
    out.update(hold_worst_m=worst, loops=loops, overran=overran)
    return _back_and_down(driver, p, out)


def mixed_interpolation_space(ips: Sequence[str], mark: Mark = no_mark) -> Obs:
    """Cartesian up 0.1 m, joint-space home to zeros, Cartesian forward 0.1 m and up 0.2 m,
    gripper opened by +20 N, back by a joint-space-interpolated Cartesian goal, gripper
    closed by -20 N (each the driver's default 2 s blocking goal)."""
    driver = ta.TrossenArmDriver()
    _leader(driver, ips[0])
    out: Obs = {}
    p = driver.get_cartesian_positions()
    out["start"] = _floats(p)
    p[2] += 0.1
    driver.set_all_modes(ta.Mode.position)
    driver.set_cartesian_positions(p, CARTESIAN)
    out["up_goal"], out["up"] = _floats(p), _cartesian(driver)
    driver.set_all_positions([0.0] * driver.get_num_joints())
    out["zeros"] = _joints(driver)
    p = driver.get_cartesian_positions()
    out["zeros_cartesian"] = _floats(p)
    p[0] += 0.1
    p[2] += 0.2
    driver.set_arm_modes(ta.Mode.position)
    driver.set_cartesian_positions(p, CARTESIAN)
    out["raised_goal"], out["raised"] = _floats(p), _cartesian(driver)
    driver.set_gripper_mode(ta.Mode.external_effort)
    driver.set_gripper_external_effort(20)
    _after(driver)
    out["gripper_opened"] = float(driver.get_gripper_position())
    mark("gripper_opened")
    p[0] -= 0.1
    p[2] -= 0.2
    driver.set_cartesian_positions(p, ta.InterpolationSpace.joint)
    out["back_goal"], out["back"] = _floats(p), _cartesian(driver)
    driver.set_gripper_external_effort(-20)
    _after(driver)
    out["gripper_closed"] = float(driver.get_gripper_position())
    mark("gripper_closed")
    driver.cleanup()
    return out


# --- joint space --------------------------------------------------------------------------------


def simple_move(ips: Sequence[str], mark: Mark = no_mark) -> Obs:
    """Open the gripper (+20 N over 5 s), arm to home (2 s), close the gripper (-20 N over
    5 s), arm to zeros (2 s), all blocking; the positions after each step."""
    driver = ta.TrossenArmDriver()
    _leader(driver, ips[0])
    out: Obs = {}
    driver.set_gripper_mode(ta.Mode.external_effort)
    driver.set_gripper_external_effort(20.0, 5.0, True)
    out["opened"] = _joints(driver)
    mark("opened")
    driver.set_arm_modes(ta.Mode.position)
    driver.set_arm_positions(np.array(HOME), 2.0, True)
    out["home"] = _joints(driver)
    mark("home")
    driver.set_gripper_mode(ta.Mode.external_effort)
    driver.set_gripper_external_effort(-20.0, 5.0, True)
    out["closed"] = _joints(driver)
    mark("closed")
    driver.set_arm_modes(ta.Mode.position)
    driver.set_arm_positions(np.zeros(driver.get_num_joints() - 1), 2.0, True)
    out["zeros"] = _joints(driver)
    mark("zeros")
    driver.cleanup()
    return out


def gripper_torque(ips: Sequence[str], mark: Mark = no_mark) -> Obs:
    """Gripper external effort +20 N (at once), +100 N (over 5 s), -20 N, -100 N; where the
    demo waits for Enter after each, the replay waits until the gripper is still."""
    driver = ta.TrossenArmDriver()
    _leader(driver, ips[0])
    out: Obs = {}
    settle(driver)
    for label, effort, goal_time, blocking in (
        ("open", 20.0, 0.0, False),
        ("open_harder", 100.0, 5.0, True),
        ("close", -20.0, 0.0, False),
        ("close_harder", -100.0, 5.0, True),
    ):
        driver.set_gripper_mode(ta.Mode.external_effort)
        driver.set_gripper_external_effort(effort, goal_time, blocking)
        settle(driver)
        out[label] = {
            "position": float(driver.get_gripper_position()),
            "external_effort": float(driver.get_gripper_external_effort()),
            "effort": float(driver.get_gripper_effort()),
        }
        mark(label)
    driver.cleanup()
    return out


def _pchip_run(drivers: Sequence[Any], trajectories: Sequence[Any], seconds: float) -> list[Obs]:
    """Stream each driver its PCHIP trajectory as fast as the loop runs (as move.py and
    move_two.py do), with feedforward velocity and acceleration; per driver, the largest
    |q - q_ref| and the largest |q - home| while the trajectory holds home (3.2 s to 4 s)."""
    deriv = [(f, f.derivative(), f.derivative().derivative()) for f in trajectories]
    worst = [0.0] * len(drivers)
    at_home = [0.0] * len(drivers)
    loops = 0
    start = time.time()
    end = start + seconds
    while time.time() < end:
        t = time.time() - start
        for k, driver in enumerate(drivers):
            pos, vel, acc = (f(t) for f in deriv[k])
            driver.set_all_positions(pos, 0.0, False, vel, acc)
        for k, driver in enumerate(drivers):
            q = np.array(driver.get_all_positions())
            driver.get_all_velocities()
            driver.get_all_efforts()
            driver.get_all_external_efforts()
            worst[k] = max(worst[k], float(np.max(np.abs(q - deriv[k][0](t)))))
            if 3.2 <= t <= 4.0:
                at_home[k] = max(at_home[k], float(np.max(np.abs(q[:6] - HOME))))
        loops += 1
    return [
        {"worst_tracking": w, "home_error": h, "loops": loops}
        for w, h in zip(worst, at_home, strict=True)
    ]


def _sleep_home_sleep(sleep_positions: np.ndarray) -> Any:
    from scipy.interpolate import PchipInterpolator

    home = np.zeros(len(sleep_positions))
    home[1] = home[2] = np.pi / 2
    s = sleep_positions
    waypoints = np.array([s, s, home, home, s, s])
    return PchipInterpolator(np.array([0, 1, 3, 4, 6, 7]), waypoints, axis=0)


def move(ips: Sequence[str], mark: Mark = no_mark) -> Obs:
    """A 7 s PCHIP trajectory sleep → home → sleep streamed with feedforward; the demo logs
    positions, velocities and efforts for a plot (not drawn here: it returns the tracking)."""
    driver = ta.TrossenArmDriver()
    _leader(driver, ips[0])
    driver.set_all_modes(ta.Mode.position)
    sleep_positions = np.array(driver.get_all_positions())
    (out,) = _pchip_run([driver], [_sleep_home_sleep(sleep_positions)], 7.0)
    out["end"] = _joints(driver)
    out["sleep"] = _floats(sleep_positions)
    driver.cleanup()
    return out


def move_two(ips: Sequence[str], mark: Mark = no_mark) -> Obs:
    """move.py on two arms at once (leader and follower end effectors)."""
    leader, follower = ta.TrossenArmDriver(), ta.TrossenArmDriver()
    _leader(leader, ips[0])
    follower.configure(ta.Model.wxai_v0, ta.StandardEndEffector.wxai_v0_follower, ips[1], False)
    leader.set_all_modes(ta.Mode.position)
    follower.set_all_modes(ta.Mode.position)
    sleeps = [np.array(leader.get_all_positions()), np.array(follower.get_all_positions())]
    runs = _pchip_run([leader, follower], [_sleep_home_sleep(s) for s in sleeps], 7.0)
    for run, driver in zip(runs, (leader, follower), strict=True):
        run["end"] = _joints(driver)
        driver.cleanup()
    return {"leader": runs[0], "follower": runs[1], "sleeps": [_floats(s) for s in sleeps]}


def error_recovery_and_logging(ips: Sequence[str], mark: Mark = no_mark, log: str = "") -> Obs:
    """Python logging for the driver (a stream and a file handler, the file being `log`),
    home, then a π step of joint 5 in 0 s that the arm cannot follow; the error is caught,
    the driver cleaned up and reconfigured with clear_error, and the arm sent to sleep."""
    formatter = logging.Formatter("[%(asctime)s] [%(name)s] [%(levelname)s] %(message)s")
    handlers: list[logging.Handler] = [logging.StreamHandler(), logging.FileHandler(log)]
    loggers = [
        logging.getLogger(ta.TrossenArmDriver.get_default_logger_name()),
        logging.getLogger(ta.TrossenArmDriver.get_logger_name(ta.Model.wxai_v0, ips[0])),
    ]
    for logger in loggers:
        logger.setLevel(logging.INFO)
        for handler in handlers:
            handler.setFormatter(formatter)
            logger.addHandler(handler)
    out: Obs = {"error": None}
    try:
        driver = ta.TrossenArmDriver()
        driver.configure(ta.Model.wxai_v0, ta.StandardEndEffector.wxai_v0_leader, ips[0], False)
        driver.set_all_modes(ta.Mode.position)
        sleep_positions = np.array(driver.get_all_positions())
        home = np.zeros(driver.get_num_joints())
        home[1] = home[2] = np.pi / 2
        try:
            driver.set_all_positions(home)
            out["home"] = _joints(driver)
            home[5] += np.pi
            driver.set_all_positions(home, 0.0)
            mark("stepped")
            time.sleep(1.0)
            driver.set_all_positions(sleep_positions)
        except Exception as exc:
            out["error"] = str(exc)
            driver.cleanup()
            driver.configure(ta.Model.wxai_v0, ta.StandardEndEffector.wxai_v0_leader, ips[0], True)
            driver.set_all_modes(ta.Mode.position)
            driver.set_all_positions(sleep_positions)
        out["end"] = _joints(driver)
        out["sleep"] = _floats(sleep_positions)
        out["error_information"] = driver.get_error_information()
        driver.cleanup()
    finally:
        for logger in loggers:
            for handler in handlers:
                logger.removeHandler(handler)
        for handler in handlers:
            handler.close()
    out["log"] = Path(log).read_text()
    return out


# --- effort modes -------------------------------------------------------------------------------


def gravity_compensation(
    ips: Sequence[str],
    mark: Mark = no_mark,
    end_effector: str = "wxai_v0_leader",
    poses: Sequence[Sequence[float] | None] = (None,),
) -> Obs:
    """External-effort mode with zero external effort: the arm floats where it is left. The
    demo holds until Enter; `mark("floating:i")` is where the caller watches the hold. For
    each pose after the first (None: wherever the arm is), the arm is first moved there in
    position mode, as a person would place it, and the demo's two calls follow."""
    driver = ta.TrossenArmDriver()
    ee = getattr(ta.StandardEndEffector, end_effector)
    driver.configure(ta.Model.wxai_v0, ee, ips[0], False)
    for i, pose in enumerate(poses):
        if pose is not None:
            driver.set_all_modes(ta.Mode.position)
            driver.set_arm_positions(list(pose), 2.0, True)
            settle(driver, 1.0)
        driver.set_all_modes(ta.Mode.external_effort)
        driver.set_all_external_efforts([0, 0, 0, 0, 0, 0, 0], 0.0, False)
        mark(f"floating:{i}")
    driver.cleanup()
    return {}


def gravity_compensation_partial(
    ips: Sequence[str], mark: Mark = no_mark, seconds: float = 1.0, pose: Sequence[float] = HOME
) -> Obs:
    """Effort mode, commanding half the controller's gravity compensation, in a loop the demo
    runs until Ctrl-C (here `seconds`). The arm is first placed at `pose` in position mode;
    with half of gravity uncompensated it sinks, more slowly than with none."""
    driver = ta.TrossenArmDriver()
    _leader(driver, ips[0])
    driver.set_all_modes(ta.Mode.position)
    driver.set_arm_positions(list(pose), 2.0, True)
    settle(driver, 1.0)
    q0 = _floats(driver.get_all_positions())
    factor = 0.5
    driver.set_all_modes(ta.Mode.effort)
    mark("released")
    sent, loops, heights, last = [], 0, [], None
    t0 = time.monotonic()
    end = t0 + seconds
    try:
        while time.monotonic() < end:
            last = driver.get_robot_output()
            efforts = np.array(last.joint.all.compensation_efforts) * factor
            driver.set_all_efforts(efforts, goal_time=0.0, blocking=False)
            sent = _floats(efforts)
            heights.append(float(last.cartesian.positions[2]))
            loops += 1
    except RuntimeError as exc:  # sank into a joint limit: the controller latched an error
        return {"q0": q0, "error": str(exc), "seconds": time.monotonic() - t0, "loops": loops}
    mark("stopped")
    # Read from the loop's last output: the arm keeps falling after the loop, as the demo's
    # does after Ctrl-C, and a further request could meet an error latched since.
    assert last is not None
    out = {"q0": q0, "q1": _floats(last.joint.all.positions), "sent": sent, "loops": loops}
    out["tool_z"] = [heights[0], heights[-1]]
    out["compensation"] = _floats(last.joint.all.compensation_efforts)
    out["seconds"] = time.monotonic() - t0
    driver.cleanup()
    return out


def teleoperation(ips: Sequence[str], mark: Mark = no_mark, seconds: float = 4.0) -> Obs:
    """Leader (ips[0]) in external effort with 0.1 × the follower's external effort fed back,
    follower (ips[1]) in position tracking the leader's positions and velocities. Both go
    home first and, after the loop, home and to zeros. The demo loops 20 s for a person to
    move the leader; `mark("teleoperating")` is where the caller starts pushing the leader,
    and `seconds` bounds the loop."""
    leader, follower = ta.TrossenArmDriver(), ta.TrossenArmDriver()
    _leader(leader, ips[0])
    follower.configure(ta.Model.wxai_v0, ta.StandardEndEffector.wxai_v0_follower, ips[1], False)
    home = np.array([*HOME, 0.0])
    for driver in (leader, follower):
        driver.set_all_modes(ta.Mode.position)
        driver.set_all_positions(home, 2.0, True)
    time.sleep(1)  # the demo's pause before teleoperation starts (a second of rest at home)
    leader.set_all_modes(ta.Mode.external_effort)
    follower.set_all_modes(ta.Mode.position)
    mark("teleoperating")
    loops = 0
    end = time.time() + seconds
    while time.time() < end:
        leader.set_all_external_efforts(
            -0.1 * np.array(follower.get_all_external_efforts()), 0.0, False
        )
        follower.set_all_positions(
            leader.get_all_positions(), 0.0, False, leader.get_all_velocities()
        )
        loops += 1
    mark("released")
    for driver in (leader, follower):
        driver.set_all_modes(ta.Mode.position)
        driver.set_all_positions(home, 2.0, True)
    for driver in (leader, follower):
        driver.set_all_modes(ta.Mode.position)
        driver.set_all_positions(np.zeros(driver.get_num_joints()), 2.0, True)
    out = {"loops": loops, "end": [_joints(d) for d in (leader, follower)]}
    for driver in (leader, follower):
        driver.cleanup()
    return out
