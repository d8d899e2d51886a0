"""The lab's disturbance: an external effort on the physics, invisible to the firmware."""

from __future__ import annotations

import math

import numpy as np
import pytest

from client.driver import ArmDriver
from client.lab import LabClient, LabError
from protocol.wire import JointInput, Mode, RobotInput

ZERO_EFFORT = RobotInput(tuple(JointInput.effort_command(0.0) for _ in range(7)))
DI = ("--plant", "double-integrator", "--clock", "virtual")


async def test_a_disturbance_accelerates_the_joint_and_is_not_reported_as_effort(
    emulator,  # type: ignore[no-untyped-def]
) -> None:
    async with emulator(*DI) as daemon, LabClient(*daemon.lab_address) as lab:
        driver = ArmDriver(daemon.arms[0].ip)
        await driver.connect()
        await driver.set_modes((Mode.EFFORT,) * 7)
        reply = await lab.disturbance(joint=0, effort=2.0)
        assert reply["disturbance"] == [2.0, 0, 0, 0, 0, 0, 0]
        driver.send(ZERO_EFFORT)
        await lab.advance(1.0, expect_inputs=driver.stats.sent)
        driver.poll()
        await lab.advance(0.0, expect_inputs=driver.stats.sent)
        out = driver.drain()[-1].output
        status = await lab.status()
        await driver.close()
    # A unit inertia under 2 rad/s² for 1 s: q = ½·2·1² = 1 rad, q̇ = 2 rad/s (exact ZOH).
    assert np.isclose(out.joints[0].position, 1.0, atol=1e-6)
    assert np.isclose(out.joints[0].velocity, 2.0, atol=1e-6)
    assert out.joints[0].effort == 0.0  # the controller applied nothing
    assert status["arms"][0]["error_state"] == "none"


@pytest.mark.parametrize(
    "body",
    [{"efforts": [1.0] * 6}, {"joint": 9, "effort": 1.0}, {"joint": 0, "effort": math.nan}, {}],
)
async def test_a_malformed_disturbance_is_refused(emulator, body) -> None:  # type: ignore[no-untyped-def]
    async with emulator(*DI) as daemon, LabClient(*daemon.lab_address) as lab:
        with pytest.raises(LabError, match=r"disturbance|effort"):
            await lab.call("disturbance", **body)
        assert (await lab.status())["arms"][0]["error_state"] == "none"
