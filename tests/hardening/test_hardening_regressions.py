"""Regression tests for what the hardening work found: each bug the fuzzers, floods and faults
turned up, pinned so it stays fixed.
"""

from __future__ import annotations

import asyncio
import math
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from client.driver import ArmDriver, ConnectionLost
from client.joint_control import JointStateFeedback
from client.lab import LabClient
from client.loop import HostLoop
from emulator.config import load
from emulator.core.arm import ArmCore
from emulator.core.assemble import build_arm
from emulator.core.plants import MujocoPlant
from emulator.io import tcp
from fuzz.seeds import captures
from harness.process import wait_until_async
from hostio.ports import free_loopback, free_port
from protocol.lab import ImpairmentSpec
from protocol.wire import (
    ConfigurationAddress,
    ErrorState,
    JointOutput,
    Mode,
    RobotOutput,
    decode_robot_output,
    encode_robot_output,
)
from soak.daemon import REPO, Emulator, LabTimeout, kill, lab_call

HANDSHAKE = bytes([0, 127, 0, 0, 1]) + struct.pack("<H", 40000)


def _wxai_arm() -> ArmCore:
    config = load(["--arm-ip", "127.0.0.1", "--plant", "wxai"])
    arm = build_arm(config.arms[0], config, 0)
    arm.tcp_payload(HANDSHAKE, 0.0)
    return arm


def _captured(address: ConfigurationAddress) -> bytes:
    return next(p for p in captures().tcp_requests if p[:2] == bytes([2, address]))


# --- the configuration channel --------------------------------------------------------------


@pytest.mark.parametrize(
    ("address", "value"),
    [
        (ConfigurationAddress.LINKS, struct.pack("<f", math.nan) * (16 * 9)),
        (ConfigurationAddress.END_EFFECTOR, struct.pack("<f", math.nan) * 51),
        (ConfigurationAddress.JOINTS, bytes(12 * 8 * 4)),  # every axis zero
    ],
)
def test_a_description_mujoco_rejects_is_answered_and_changes_nothing(
    address: ConfigurationAddress, value: bytes
) -> None:
    """Found by probing (a ValueError from MuJoCo's compiler escaped Arm.tcp_payload and the
    daemon dropped the connection unanswered); fixed meanwhile in emulator/firmware.py
    (`invalid_value`, and the rollback in `_set_configuration`). Kept as the regression test."""
    arm = _wxai_arm()
    before = arm.firmware.config.desc
    reply = arm.tcp_payload(bytes([2, address]) + value, 0.0)
    assert len(reply) == 1, "every request is answered"
    assert arm.firmware.config.desc == before
    for k in range(5):
        arm.firmware.tick(0.002 * k)
    assert np.isfinite(arm.firmware.plant.q).all()


def test_reboot_and_lab_reset_restore_the_plant() -> None:
    arm = _wxai_arm()
    plant = arm.firmware.plant
    assert isinstance(plant, MujocoPlant)
    boot_mass = plant.model.body_mass.copy()
    heavy = bytearray(_captured(ConfigurationAddress.END_EFFECTOR))
    heavy[2:6] = struct.pack("<f", 5.0)  # the palm at 5 kg
    assert arm.tcp_payload(bytes(heavy), 0.0) == b"\x00"
    assert not np.allclose(plant.model.body_mass, boot_mass)
    arm.tcp_payload(b"\x06", 0.0)  # reboot
    assert np.allclose(plant.model.body_mass, boot_mass), "after reboot"
    arm.tcp_payload(bytes(heavy), 0.0)
    arm.reset(0.0)
    assert np.allclose(plant.model.body_mass, boot_mass), "after lab reset"


async def _closed_within(reader: asyncio.StreamReader, seconds: float) -> bool:
    try:
        return await asyncio.wait_for(reader.read(65536), seconds) == b""
    except asyncio.TimeoutError:
        return False
    except ConnectionResetError:
        return True


async def test_a_trickled_frame_is_closed_after_the_bound(
    emulator: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(tcp, "SLOW_FRAME_S", 0.3)
    async with emulator("--plant", "double-integrator", "--clock", "virtual") as daemon:
        reader, writer = await asyncio.open_connection(daemon.arms[0].ip, 50001)
        writer.write(b"\xc8\x00")  # a 200-byte frame, then one byte per 0.15 s
        t0 = time.monotonic()
        closed = False
        while not closed and time.monotonic() - t0 < 1.5:
            with_byte = b"\x00"
            try:
                writer.write(with_byte)
                await writer.drain()
            except ConnectionError:
                closed = True
                break
            closed = await _closed_within(reader, 0.15)
        writer.close()
        assert closed and time.monotonic() - t0 < 1.2, "the frame stayed incomplete 5× the bound"


# --- the real-time channel and the loop --------------------------------------------------------


async def test_one_wakeup_handles_a_bounded_number_of_datagrams(emulator: Any) -> None:
    async with emulator("--plant", "double-integrator", "--clock", "virtual") as daemon:
        udp = daemon._udp[0]
        real = udp.sock

        class Flooded:
            """A socket with 20 000 datagrams from a stranger queued."""

            left = 20_000

            def recvfrom(self, _size: int) -> tuple[bytes, tuple[str, int]]:
                if self.left == 0:
                    raise BlockingIOError
                self.left -= 1
                return b"\x01", ("127.0.0.1", 9)

            def __getattr__(self, name: str) -> Any:
                return getattr(real, name)

        udp.sock = Flooded()
        try:
            handled = udp.drain()
        finally:
            udp.sock = real
        assert handled <= 4096, f"one wake-up handled {handled} datagrams"


def test_an_output_beyond_float32_still_encodes() -> None:
    """The bug: every float was packed with struct '<f', which raises OverflowError for a
    finite value beyond float32 (about 3.4e38). Once the physics reported such a value (found
    by the black-box fuzzer on the wxai plant after mutated configuration and commands), the
    exception escaped the UDP drain into asyncio's handler, and every datagram of that wake-up
    went unanswered (28 of 24 030 endpoint datagrams in the soak). Values now saturate to
    ±inf, as a C float cast does."""
    joints = (JointOutput(position=1e39, velocity=-1e300),) * 7
    data = encode_robot_output(RobotOutput(ErrorState.NONE, 1, 0, joints))
    out = decode_robot_output(data)
    assert out.joints[0].position == math.inf and out.joints[0].velocity == -math.inf


def test_an_arm_whose_physics_left_float32_still_answers() -> None:
    flags = ["--plant", "double-integrator", "--reply-delay-us", "0"]  # the answer, at once
    config = load(["--arm-ip", "127.0.0.1", *flags])
    arm = build_arm(config.arms[0], config, 0)
    arm.tcp_payload(HANDSHAKE, 0.0)
    arm.firmware.plant.q[0] = 1e39  # what a blown-up simulation reports
    arm.firmware.tick(0.0)
    replies: list = []
    arm.receive_datagram(b"\x01", ("127.0.0.1", 40000), 0.01, replies)
    assert len(replies) == 1


async def test_foreign_datagrams_do_not_release_the_lockstep_barrier(emulator: Any) -> None:
    async with emulator("--plant", "double-integrator", "--clock", "virtual") as daemon:
        arm = daemon.arms[0]
        async with LabClient(*daemon.lab_address) as lab:
            driver = ArmDriver(arm.ip)
            await driver.connect()
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
                for _ in range(5):
                    stranger.sendto(b"\x01", (arm.ip, 50000))
                for _ in range(100):
                    if arm.counters.udp_foreign >= 5:
                        break
                    await asyncio.sleep(0.01)
            assert arm.counters.udp_foreign == 5

            async def late_poll() -> None:
                await asyncio.sleep(0.3)
                driver.poll()

            task = asyncio.create_task(late_poll())
            t0 = time.monotonic()
            await lab.advance(0.0, expect_inputs=driver.stats.sent + 1)
            waited = time.monotonic() - t0
            await task
            await driver.close()
        assert waited >= 0.25, f"advance returned after {waited:.3f} s, before the client's input"


def _slow_tick_daemon(ip: str, lab_port: int) -> subprocess.Popen[bytes]:
    """`python -m emulator` whose every firmware tick takes 3 ms (the period is 2 ms)."""
    code = (
        "import time, emulator.core.firmware as fw\n"
        "tick = fw.Firmware.tick\n"
        "def slow(self, now):\n"
        "    time.sleep(0.003)\n"
        "    tick(self, now)\n"
        "fw.Firmware.tick = slow\n"
        "from emulator.__main__ import main\n"
        f"raise SystemExit(main(['--arm-ip', '{ip}', '--lab-port', '{lab_port}', "
        "'--plant', 'double-integrator']))\n"
    )
    return subprocess.Popen(
        [sys.executable, "-c", code], cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )


def test_an_overrunning_tick_does_not_starve_the_daemon() -> None:
    """Found by the black-box fuzzer on the wxai plant: mutated end-effector / joints writes
    made MuJoCo steps slow ('Inertia matrix is too close to singular', 'Linesearch objective
    is not convex'); Daemon._on_tick_timer then ran every expired tick back to back, the
    backlog grew without bound and the daemon stopped answering the lab and ignored SIGINT
    (faulthandler: plants.py step ← firmware.py tick ← server.py _run_tick ← _on_tick_timer).
    Fixed meanwhile (server.py MAX_CATCH_UP); kept as the regression test, with every tick
    slowed to 3 ms against the 2 ms period."""
    ip, port = free_loopback(), free_port()
    proc = _slow_tick_daemon(ip, port)
    try:
        assert proc.stderr is not None
        assert b'"start"' in proc.stderr.readline()
        time.sleep(2.0)
        t0 = time.monotonic()
        try:
            lab_call(port, "status", 1.0)
        except LabTimeout:
            pytest.fail(f"the lab did not answer within 1 s ({time.monotonic() - t0:.1f} s)")
        proc.send_signal(signal.SIGINT)
        assert proc.wait(2.0) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5.0)


# --- the client --------------------------------------------------------------------------------


async def test_the_host_loop_notices_a_dead_controller(
    launch_emulator: Callable[..., Emulator],
) -> None:
    emu = launch_emulator("--plant", "double-integrator")
    driver = ArmDriver(emu.ip)
    await driver.connect()
    await driver.set_modes((Mode.EFFORT,) * 7)
    loop = HostLoop(driver, JointStateFeedback(np.array([145.1, 18.5]), reference=0.05))

    async def killer() -> None:
        await asyncio.sleep(0.5)
        kill(emu)

    task = asyncio.create_task(killer())
    try:
        with pytest.raises(ConnectionLost):
            await loop.run(200)
    finally:
        await task
        await driver.close()


async def test_priming_survives_a_lost_first_poll(emulator: Any) -> None:
    async with emulator("--plant", "double-integrator", "--clock", "virtual") as daemon:
        async with LabClient(*daemon.lab_address) as lab:
            driver = ArmDriver(daemon.arms[0].ip)
            await driver.connect()
            await driver.set_modes((Mode.EFFORT,) * 7)
            await lab.set_impairment(ImpairmentSpec(loss_pct=100.0), "uplink")
            loop = HostLoop(
                driver, JointStateFeedback(np.array([145.1, 18.5]), reference=0.05), lab=lab
            )
            run = asyncio.create_task(loop.run(10))
            # The first poll is lost; once the loop has polled again, nothing more is (a fixed
            # wait here raced the loop, whose 1 000 tries took less on a fast machine).
            await wait_until_async(lambda: driver.stats.sent >= 2, 10, "the loop's second poll")
            await lab.set_impairment(ImpairmentSpec(), "uplink")
            try:
                trace = await run
            finally:
                await driver.close()
        assert len(trace) == 10


async def test_every_channel_failure_is_connection_lost(
    launch_emulator: Callable[..., Emulator],
) -> None:
    emu = launch_emulator("--plant", "double-integrator")
    driver = ArmDriver(emu.ip)
    await driver.connect()
    kill(emu)
    try:
        for _ in range(3):
            with pytest.raises(ConnectionLost):
                await driver.get_log()
    finally:
        await driver.close()
