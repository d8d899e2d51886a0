"""Injected faults and their consequence on the wire (virtual clock, raw client in lockstep).

Each test injects a fault through the lab and reads what a driver would see in the robot
outputs (positions, temperatures, the error state), beside the ground truth the lab's
subscription streams (true positions, applied efforts), which the faults do not bend.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import pytest
from lockstep import Lockstep, efforts, idle, poll_until, positions, rotor_temperatures, truth

from client.driver import ArmDriver
from client.lab import LabClient, LabError
from harness.inprocess import address, daemon
from protocol.wire import ConfigurationAddress, ErrorState, JointInput, Mode, RobotInput

DI = ("--plant", "double-integrator", "--clock", "virtual")


def hold(q: np.ndarray) -> RobotInput:
    return RobotInput(tuple(JointInput.position_command(float(x)) for x in q))


async def connected(ip: str, lab: LabClient, modes: Mode | None = None) -> Lockstep:
    driver = ArmDriver(ip)
    await driver.connect()
    if modes is not None:
        await driver.set_modes((modes,) * 7)
    return Lockstep(driver, lab)


async def test_free_spinning_joint_has_no_torque_and_latches_joint_disabled() -> None:
    """wxai plant: joint 2 (elbow) held in position under gravity, then its actuator fails."""
    pose = np.array([0.0, 0.8, 0.8, 0.0, 0.0, 0.0, 0.0])
    async with daemon("--clock", "virtual") as d, LabClient(*address(d)) as lab:
        step = await connected(d.arms[0].ip, lab, Mode.POSITION)
        try:
            start = positions(await step.output())
            for k in range(1, 101):  # a 1 s ramp to the pose, then 0.5 s of holding it
                await step.step(hold(start + (pose - start) * k / 100), 0.01)
            await step.run(hold(pose), 0.5)
            held = await truth(lab)
            assert abs(held["effort"][2]) > 0.1, "the elbow carries gravity"
            assert np.allclose(positions(await step.output(hold(pose)))[:3], pose[:3], atol=0.02)

            reply = await lab.fault("free_spin", joint=2)
            assert reply["faults"]["free_spin"] == [2]
            await step.step(hold(pose), 0.002)  # the next tick sees it
            out = await step.output(hold(pose))
            assert out.error_state == ErrorState.JOINT_DISABLED_UNEXPECTEDLY
            q_fault = positions(out)
            await step.run(hold(pose), 0.3)
            after = await step.output(hold(pose))
            gt = await truth(lab)
            status = (await lab.status())["arms"][0]

            assert gt["effort"][2] == 0.0, "a free-spinning joint exerts no torque"
            assert abs(positions(after)[2] - q_fault[2]) > 0.05, "the elbow falls"
            assert gt["modes"] == [0] * 7 and gt["error_state"] == 9
            assert status["error_state"] == "joint_disabled_unexpectedly"
            assert "Joint 2 disabled unexpectedly" in await step.driver.get_log()

            await step.driver.clear_error()  # the fault is still there: it latches again
            await lab.advance(0.004)
            assert (await step.output()).error_state == ErrorState.JOINT_DISABLED_UNEXPECTEDLY

            await lab.fault("free_spin", joint=2, action="clear")
            for _ in range(50):  # let the idle brakes settle the fallen arm (≤ 5 s)
                await lab.advance(0.1)
                if max(abs(j.velocity) for j in (await step.output()).joints) < 0.01:
                    break
            await step.driver.clear_error()
            await step.driver.set_modes((Mode.POSITION,) * 7)
            here = positions(await step.output())
            for k in range(1, 101):
                await step.step(hold(here + (pose - here) * k / 100), 0.01)
            await step.run(hold(pose), 0.5)
            out = await step.output(hold(pose))
            gt = await truth(lab)
        finally:
            await step.driver.close()
    assert out.error_state == ErrorState.NONE
    assert np.allclose(positions(out)[:3], pose[:3], atol=0.02), "control is back"
    assert abs(gt["effort"][2]) > 0.1


async def test_overheating_joint_climbs_in_the_outputs_then_latches_joint_overheated() -> None:
    async with daemon(*DI) as d, LabClient(*address(d)) as lab:
        step = await connected(d.arms[0].ip, lab)
        try:
            before = rotor_temperatures(await step.output())
            await lab.fault("overheat", joint=1, rate=10.0)  # °C/s at first
            temps, t_error = [], None
            for k in range(200):  # up to 10 s, a sample every 50 ms
                await lab.advance(0.05)
                out = await step.output()
                temps.append(rotor_temperatures(out)[1])
                if out.error_state != ErrorState.NONE:
                    t_error = (k + 1) * 0.05
                    assert out.error_state == ErrorState.JOINT_OVERHEATED
                    break
            log = await step.driver.get_log()
            with pytest.raises(LabError, match="rate"):
                await lab.fault("overheat", joint=1, rate=-1.0)
            await lab.fault("overheat", joint=1, action="clear", cool=1.0)
            await step.driver.clear_error()
            await lab.advance(0.01)
            cooled = await step.output()
        finally:
            await step.driver.close()
    print(f"overheat rate 10: joint 1 rotor {before[1]:.1f} -> {temps[-1]:.1f} C at {t_error} s")
    assert before[1] == pytest.approx(30.0)
    assert t_error is not None and 4.0 < t_error < 10.0
    assert all(b > a for a, b in itertools.pairwise(temps)), "climbs monotonically"
    assert temps[-1] > 95.0 and temps[-2] < 96.0, "the error comes as 95 °C is crossed"
    assert "Joint 1 overheated" in log
    assert cooled.error_state == ErrorState.NONE
    assert rotor_temperatures(cooled)[1] < 31.0


async def test_encoder_noise_and_bias_bend_the_wire_not_the_truth() -> None:
    async with daemon(*DI) as d, LabClient(*address(d)) as lab:
        step = await connected(d.arms[0].ip, lab)
        try:
            await lab.fault("encoder_bias", joint=0, bias=0.05)
            await lab.fault("encoder_noise", joint=1, std=0.01)
            samples = [positions(r.output) for r in await step.run(idle(), 3.0)]
            gt = await truth(lab)
            # In position mode the controller regulates the biased measurement: the true
            # joint settles `bias` away from the command while the wire shows the command.
            await step.driver.set_modes((Mode.POSITION,) * 7)
            await step.run(hold(np.zeros(7)), 2.0)
            wire = positions(await step.output(hold(np.zeros(7))))
            fooled = await truth(lab)
            await lab.fault("all", action="clear")
            await lab.advance(0.01)
            clean = positions(await step.output(hold(np.zeros(7))))
        finally:
            await step.driver.close()
    q = np.array(samples[1:])  # the first reply carries the sample published before the fault
    print(
        f"encoder: joint 0 wire {q[:, 0].mean():.4f} (truth {gt['q'][0]}), joint 1 std "
        f"{q[:, 1].std():.4f} (truth {gt['q'][1]}); position mode: wire {wire[0]:.4f}, "
        f"truth {fooled['q'][0]:.4f}"
    )
    assert np.allclose(q[:, 0], 0.05, atol=1e-6) and gt["q"][0] == 0.0
    assert 0.008 < q[:, 1].std() < 0.012 and abs(q[:, 1].mean()) < 0.003
    assert gt["q"][1] == 0.0 and gt["qd"] == [0.0] * 7
    assert abs(wire[0]) < 2e-3 and fooled["q"][0] == pytest.approx(-0.05, abs=2e-3)
    assert clean[0] == pytest.approx(-0.05, abs=2e-3), "cleared: the wire tells the truth again"


async def test_stuck_joint_does_not_move_under_effort() -> None:
    async with daemon(*DI) as d, LabClient(*address(d)) as lab:
        step = await connected(d.arms[0].ip, lab, Mode.EFFORT)
        try:
            await lab.fault("stuck", joint=3)
            push = efforts({0: 1.0, 3: 1.0})
            await step.run(push, 0.5)
            stuck = await step.output(push)
            gt = await truth(lab)
            await lab.fault("stuck", joint=3, action="clear")
            await step.run(push, 0.5)
            freed = await step.output(push)
        finally:
            await step.driver.close()
    q = positions(stuck)
    assert q[0] == pytest.approx(0.5 * 0.5**2, rel=0.05), "joint 0: q = t²/2 under unit effort"
    # Stuck: zero velocity, and the position held exactly (the joint is pinned each substep).
    assert stuck.joints[3].velocity == 0.0 and gt["qd"][3] == 0.0
    assert q[3] == 0.0 and gt["q"][3] == 0.0
    assert stuck.error_state == ErrorState.NONE
    assert positions(freed)[3] == pytest.approx(0.5 * 0.5**2, rel=0.05), "moves once freed"


async def test_watchdog_hold_by_default_keeps_applying_the_last_input() -> None:
    """Firmware 1.11 watches TCP only: real-time silence changes nothing."""
    async with daemon(*DI) as d, LabClient(*address(d)) as lab:
        step = await connected(d.arms[0].ip, lab, Mode.EFFORT)
        try:
            await step.step(efforts({0: 1.0}), 1.0)  # one input, then a second of silence
            out = await step.output()
            status = (await lab.status())["arms"][0]
        finally:
            await step.driver.close()
    assert status["watchdog"]["action"] == "hold"
    assert out.error_state == ErrorState.NONE and status["modes"] == ["effort"] * 7
    assert out.joints[0].velocity == pytest.approx(1.0, rel=0.01), "effort 1 for 1 s"


async def test_watchdog_idle_after_silence() -> None:
    args = ("--watchdog", "idle", "--watchdog-ms", "50")
    async with daemon(*DI, *args) as d, LabClient(*address(d)) as lab:
        step = await connected(d.arms[0].ip, lab, Mode.EFFORT)
        try:
            assert (await lab.status())["arms"][0]["watchdog"]["timeout_ms"] == 50.0
            await step.run(efforts({0: 1.0}), 0.2)  # inputs every 10 ms: no watchdog
            assert (await lab.status())["arms"][0]["modes"] == ["effort"] * 7
            await lab.advance(0.1)  # silence
            status = (await lab.status())["arms"][0]
            modes = await step.driver.get(ConfigurationAddress.MODES)
            out = await step.output()
        finally:
            await step.driver.close()
    assert status["modes"] == ["idle"] * 7 and list(modes) == [Mode.IDLE] * 7
    assert out.error_state == ErrorState.NONE
    # 0.2 rad/s when the inputs stopped; held, effort 1 would have made it 0.3 by now.
    assert out.joints[0].velocity < 0.2 and out.joints[0].effort < 0, "the idle loop brakes"


async def test_watchdog_error_after_silence_set_live() -> None:
    async with daemon(*DI) as d, LabClient(*address(d)) as lab:
        step = await connected(d.arms[0].ip, lab, Mode.EFFORT)
        try:
            reply = await lab.watchdog("error", 30.0)
            assert reply == {"ok": True, "id": reply["id"], "watchdog": "error", "timeout_ms": 30.0}
            await step.step(efforts({0: 1.0}), 0.02)
            assert (await step.output()).error_state == ErrorState.NONE  # polls count as input
            await lab.advance(0.05)
            out = await step.output()
            log = await step.driver.get_log()
        finally:
            await step.driver.close()
    assert out.error_state == ErrorState.JOINT_COMMAND_FAILED
    assert "No robot input for 30 ms (watchdog)" in log


async def test_tcp_loss_idles_the_joints_even_with_hold() -> None:
    async with daemon(*DI) as d, LabClient(*address(d)) as lab:
        step = await connected(d.arms[0].ip, lab, Mode.EFFORT)
        await step.run(efforts({0: 1.0}), 0.1)
        assert (await lab.status())["arms"][0]["modes"] == ["effort"] * 7
        await step.driver.close()

        async def released() -> dict[str, Any] | None:
            arm = (await lab.status())["arms"][0]
            return arm if arm["tcp_peer"] is None else None

        status = await poll_until(released, 2.0, "the daemon to see the TCP close")
    assert status["modes"] == ["idle"] * 7 and status["endpoint"] is None


async def test_fault_requests_are_validated() -> None:
    async with daemon(*DI) as d, LabClient(*address(d)) as lab:
        with pytest.raises(LabError, match="needs a joint"):
            await lab.fault("stuck")
        with pytest.raises(LabError, match="joint 7 but the arm has 7"):
            await lab.fault("stuck", joint=7)
        with pytest.raises(LabError, match=r"unknown params \['sd'\]"):
            await lab.fault("encoder_noise", joint=0, sd=0.1)
        with pytest.raises(LabError, match="unknown params"):
            await lab.fault("free_spin", joint=0, rate=1.0)
        reply = await lab.fault("encoder_noise", joint=4)  # the default figure
        assert reply["faults"]["encoder_noise_std"][4] == 0.001
        assert (await lab.status())["arms"][0]["faults"]["encoder_noise_std"][4] == 0.001
