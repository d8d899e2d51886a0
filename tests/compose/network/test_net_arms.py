"""Every replica behind the emulator's service name is a controller of its own.

With `--scale emulator=N` the name resolves to N addresses; EXPECT_ARMS (default 1) says how
many the host started. Each answers the handshake on its own address (the driver cannot
choose ports, so one arm per address) and has a lab of its own that knows only that arm.
"""

from __future__ import annotations

import os

import pytest
from compose_net import addresses

from client.driver import ArmDriver
from client.lab import LabClient

pytestmark = pytest.mark.compose


def test_the_service_name_resolves_to_every_replica(emulator_host: str) -> None:
    assert len(addresses(emulator_host)) == int(os.environ.get("EXPECT_ARMS", "1"))


async def test_each_replica_serves_its_own_arm(emulator_host: str, lab_token: str) -> None:
    for ip in addresses(emulator_host):
        driver = ArmDriver(ip, timeout_s=5.0)
        await driver.connect()
        try:
            driver.poll()
            reception = await driver.wait_output()
            assert reception.output is not None
            assert driver.firmware is not None and driver.firmware[:2] == (1, 11)
        finally:
            await driver.close()
        async with LabClient(ip, token=lab_token) as lab:
            status = await lab.status()
        assert [arm["ip"] for arm in status["arms"]] == [ip]
