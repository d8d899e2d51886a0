"""Several arms in one daemon: each its own plant, firmware, impairment, faults and counters."""

from __future__ import annotations

import numpy as np
import pytest
from lockstep import efforts, truth

from client.driver import ArmDriver
from client.lab import LabClient
from harness.inprocess import address, daemon
from protocol.lab import ImpairmentSpec
from protocol.wire import ErrorState, Mode

VIRTUAL = ("--plant", "double-integrator", "--clock", "virtual")


async def test_arms_are_independent() -> None:
    async with daemon(*VIRTUAL, arms=3) as d, LabClient(*address(d)) as lab:
        await lab.set_impairment(ImpairmentSpec(delay_ms=20.0), "uplink", arm=1)
        await lab.fault("stuck", joint=0, arm=2)
        drivers = [ArmDriver(arm.ip) for arm in d.arms]
        try:
            for driver in drivers:
                await driver.connect()
                await driver.set_modes((Mode.EFFORT,) * 7)
            push = efforts({0: 1.0})
            for _ in range(50):  # 0.5 s at 100 Hz, each driver its own barrier
                for i, driver in enumerate(drivers):
                    driver.send(push)
                    await lab.advance(0.0, expect_inputs=driver.stats.sent, arm=i)
                await lab.advance(0.01)
            last = [driver.drain()[-1].output for driver in drivers]
            q0 = []
            for i in range(3):
                q0.append((await truth(lab, arm=i))["q"][0])  # each advances one tick
            status = (await lab.status())["arms"]
        finally:
            for driver in drivers:
                await driver.close()
    print(f"three arms after 0.5 s of unit effort: true q0 = {np.round(q0, 4)}")
    assert q0[0] == pytest.approx(0.5 * 0.502**2, abs=2e-3)
    assert q0[1] == pytest.approx(0.5 * 0.484**2, abs=2e-3), "its commands arrive 20 ms late"
    assert abs(q0[2]) < 1e-3, "stuck on arm 2 only"
    assert all(out.error_state == ErrorState.NONE for out in last)
    assert [a["datagrams"]["in"] for a in status] == [50, 50, 50]
    assert [a["uplink"]["delayed"] for a in status] == [0, 50, 0]
    assert [a["faults"]["stuck"] for a in status] == [[], [], [0]]
    assert len({a["endpoint"][1] for a in status}) == 3, "one driver endpoint per arm"
    assert [a["firmware"]["ticks"] for a in status] == [253] * 3, "one clock ticks every arm"


@pytest.mark.parametrize("plant", ["double-integrator", "wxai"])
async def test_the_status_says_which_plant_each_arm_drives(plant: str) -> None:
    """The client reads it to know whether joint 0 is the lesson's double integrator."""
    async with daemon("--plant", plant, "--clock", "virtual") as d, LabClient(*address(d)) as lab:
        assert [arm["plant"] for arm in (await lab.status())["arms"]] == [plant]
