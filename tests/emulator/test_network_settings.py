"""The controller's network settings across a reboot, as on hardware.

A manual IP set over the wire is written to the EEPROM and applied at the next boot: after a
reboot the arm answers there and no longer at the old address. A daemon with several arms
moves only the one rebooted; two arms never share an address; DHCP keeps the address; the
factory-reset flag brings the arm back to the address it was started on; an address that
cannot be bound leaves the arm where it was, with one log line saying why.
"""

from __future__ import annotations

import asyncio
import logging
from ipaddress import IPv4Address

import pytest

from client.driver import ArmDriver, ConnectionLost
from client.lab import LabClient
from emulator.io import Daemon
from harness.inprocess import daemon
from hostio.ports import free_loopback
from protocol.wire import ConfigurationAddress, IPMethod, RebootRequest

A = ConfigurationAddress


async def reboot(driver: ArmDriver) -> None:
    """Reboot and wait for the controller to close the configuration channel."""
    await driver.request(RebootRequest())
    with pytest.raises(ConnectionLost):
        await driver.get(A.ERROR_STATE)
    await driver.close()


async def answers(ip: str) -> bool:
    try:
        driver = ArmDriver(ip, timeout_s=1.0)
        await driver.connect()
    except (OSError, asyncio.TimeoutError):  # not the builtin TimeoutError on Python 3.10
        return False
    await driver.close()
    return True


async def status_ips(d: Daemon) -> list[str]:
    assert d.lab_address is not None
    async with LabClient(*d.lab_address) as lab:
        return [arm["ip"] for arm in (await lab.status())["arms"]]


async def test_a_manual_ip_applies_at_the_next_boot() -> None:
    async with daemon("--clock", "virtual", "--plant", "double-integrator", arms=2) as d:
        first, second = d.arms[0].ip, d.arms[1].ip
        new = free_loopback()
        driver = ArmDriver(first)
        await driver.connect()
        assert await driver.get(A.MANUAL_IP) == IPv4Address(first), "boots on its address"
        await driver.set(A.MANUAL_IP, IPv4Address(new))
        assert await driver.get(A.MANUAL_IP) == IPv4Address(new), "reads back at once"
        assert await status_ips(d) == [first, second], "applied only at the next boot"
        await reboot(driver)
        assert await answers(new)
        assert not await answers(first)
        assert await answers(second), "the other arm is untouched"
        assert await status_ips(d) == [new, second]
        driver = ArmDriver(new)
        await driver.connect()
        assert await driver.get(A.MANUAL_IP) == IPv4Address(new), "kept across the reboot"
        await driver.set(A.FACTORY_RESET_FLAG, True)
        await reboot(driver)
        assert await answers(first), "a factory reset returns the arm to where it started"
        assert await status_ips(d) == [first, second]


async def test_two_arms_never_share_an_address() -> None:
    async with daemon("--clock", "virtual", "--plant", "double-integrator", arms=2) as d:
        first, second = d.arms[0].ip, d.arms[1].ip
        driver = ArmDriver(first)
        await driver.connect()
        await driver.set(A.MANUAL_IP, IPv4Address(second))
        assert await driver.get(A.MANUAL_IP) == IPv4Address(first), "refused"
        assert "another arm" in await driver.get_log()
        await reboot(driver)
        assert await status_ips(d) == [first, second]
        assert await answers(first)


async def test_dhcp_keeps_the_address() -> None:
    async with daemon("--clock", "virtual", "--plant", "double-integrator") as d:
        ip = d.arms[0].ip
        driver = ArmDriver(ip)
        await driver.connect()
        await driver.set(A.MANUAL_IP, IPv4Address(free_loopback()))
        await driver.set(A.IP_METHOD, IPMethod.DHCP)
        await reboot(driver)
        assert await status_ips(d) == [ip]
        driver = ArmDriver(ip)
        await driver.connect()
        assert await driver.get(A.IP_METHOD) == IPMethod.DHCP
        await driver.close()


async def test_an_address_that_cannot_be_bound_leaves_the_arm_where_it_was(
    caplog: pytest.LogCaptureFixture,
) -> None:
    unbindable = "192.0.2.7"  # TEST-NET-1: on no interface of this host, never sent to
    async with daemon("--clock", "virtual", "--plant", "double-integrator") as d:
        ip = d.arms[0].ip
        driver = ArmDriver(ip)
        await driver.connect()
        await driver.set(A.MANUAL_IP, IPv4Address(unbindable))
        with caplog.at_level(logging.WARNING, logger="emulator"):
            await reboot(driver)
            assert await answers(ip)
        lines = [r.getMessage() for r in caplog.records if unbindable in r.getMessage()]
        assert len(lines) == 1 and "stays at" in lines[0], lines
        assert await status_ips(d) == [ip]


async def test_the_controller_log_counts_from_power_on() -> None:
    """The log's times are the controller's, not the host's uptime."""
    async with daemon("--clock", "virtual", "--plant", "double-integrator") as d:
        ip = d.arms[0].ip
        driver = ArmDriver(ip)
        await driver.connect()
        d.run_until(1.5)
        await driver.close()
        driver = ArmDriver(ip)
        await driver.connect()
        log = await driver.get_log()
        await driver.close()
        assert "driver connection lost at 1.500 s since power-on" in log
