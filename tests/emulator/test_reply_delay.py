"""The floor of the controller's answer time over a real socket (`--reply-delay-us`).

The vendor's driver empties its socket between sending a datagram and waiting for the reply,
so a reply that lands before that step is thrown away. The daemon's firmware reads a datagram
no sooner than the reply delay after it arrived, when its timer says so: no reply may come
sooner, and every datagram is still answered. The order and the rule for a configuration
request behind a waiting datagram are the core's, tested in `test_core`.
"""

from __future__ import annotations

import time

from client.driver import ArmDriver
from client.lab import LabClient
from harness.inprocess import daemon

DELAY_US = 300  # well above a round trip answered at once here (~0.1 ms), so the floor shows
POLLS = 50


async def test_no_reply_comes_sooner_than_the_reply_delay_and_none_is_missing() -> None:
    async with daemon("--plant", "double-integrator", "--reply-delay-us", str(DELAY_US)) as d:
        driver = ArmDriver(d.arms[0].ip, timeout_s=1.0)
        await driver.connect()
        try:
            rtts = []
            for _ in range(POLLS):
                sent = time.monotonic()
                driver.poll()
                rtts.append((await driver.wait_output(1.0)).received_s - sent)
        finally:
            await driver.close()
        assert d.lab_address is not None
        async with LabClient(*d.lab_address) as lab:
            status = await lab.status()
    assert status["reply_delay_us"] == DELAY_US
    datagrams = status["arms"][0]["datagrams"]
    assert min(rtts) >= DELAY_US * 1e-6, f"a reply came after {min(rtts) * 1e6:.0f} µs"
    assert datagrams["in_flight"] == 0 and datagrams["out"] >= POLLS
