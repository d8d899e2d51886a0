"""The lesson's Bryson design, closed over a real UDP socket against the emulated controller."""

from __future__ import annotations

import numpy as np

from client.driver import ArmDriver
from client.joint_control import JointStateFeedback
from client.lab import LabClient
from client.loop import HostLoop
from protocol.wire import Mode

STEP = 0.05


def settling_time(t: np.ndarray, error: np.ndarray, frac: float = 0.01) -> float:
    inside = np.abs(error) < frac * STEP
    for i in range(len(t)):
        if inside[i:].all():
            return float(t[i])
    return float("inf")


async def run_step(daemon, K: np.ndarray, steps: int = 300) -> dict[str, np.ndarray]:  # type: ignore[no-untyped-def]
    ip = daemon.arms[0].ip
    async with LabClient(*daemon.lab_address) as lab:
        driver = ArmDriver(ip)
        await driver.connect()
        try:
            await driver.set_modes((Mode.EFFORT,) * 7)
            trace = await HostLoop(driver, JointStateFeedback(K, reference=STEP), lab=lab).run(
                steps
            )
        finally:
            await driver.close()
    return trace.arrays()


async def test_bryson_gain_settles_like_the_lesson(emulator) -> None:  # type: ignore[no-untyped-def]
    async with emulator("--plant", "double-integrator", "--clock", "virtual") as daemon:
        a = await run_step(daemon, np.array([145.1, 18.5]))
    settle = settling_time(a["t"], a["q"][:, 0] - STEP)
    peak = float(np.abs(a["command"][:, 0]).max())
    assert round(settle, 2) == 0.52
    assert round(peak, 1) == 7.3


async def test_lockstep_is_deterministic(emulator) -> None:  # type: ignore[no-untyped-def]
    runs = []
    for _ in range(2):
        async with emulator(
            "--plant", "double-integrator", "--clock", "virtual", "--seed", "7"
        ) as d:
            runs.append(await run_step(d, np.array([145.1, 18.5]), steps=60))
    assert np.array_equal(runs[0]["q"], runs[1]["q"])
    assert np.array_equal(runs[0]["command"], runs[1]["command"])
