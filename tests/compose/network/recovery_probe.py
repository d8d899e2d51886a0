"""Run in the test container: a client streaming to an emulator that goes away and comes back.

    python tests/compose/network/recovery_probe.py --host emulator

Prints one line per phase, for the host test that stops and restarts the emulator container:
`STREAMING` (outputs arriving at 100 Hz), `LOST <exception>` (what client.driver.ArmDriver
reported when they stopped), `RECOVERED ...` (reconnected — the name resolved afresh, the
handshake and outputs again, the lab answering). Exit 0 when recovered, 1 otherwise.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import socket
import sys
import time

from client.driver import ArmDriver, ConnectionLost
from client.lab import LabClient

PERIOD_S = 0.01
OUTPUT_TIMEOUT_S = 1.0


def say(line: str) -> None:
    print(line, flush=True)


async def stream(driver: ArmDriver, outputs: int) -> None:
    for _ in range(outputs):
        driver.poll()
        await driver.wait_output(OUTPUT_TIMEOUT_S)
        await asyncio.sleep(PERIOD_S)


async def connect(host: str) -> tuple[ArmDriver, str]:
    ip = socket.gethostbyname(host)  # a restarted container may have a new address
    driver = ArmDriver(ip, timeout_s=OUTPUT_TIMEOUT_S)
    try:
        await driver.connect(clear_error=True)
        await stream(driver, 20)
    except BaseException:
        await driver.close()
        raise
    return driver, ip


async def main(host: str, wait_loss_s: float, wait_back_s: float) -> int:
    driver, ip = await connect(host)
    say(f"STREAMING to {ip}")
    start = time.monotonic()
    try:
        while time.monotonic() - start < wait_loss_s:
            await stream(driver, 1)
        say(f"FAIL: outputs from {ip} never stopped in {wait_loss_s} s")
        return 1
    except (ConnectionLost, asyncio.TimeoutError, ConnectionError) as exc:
        say(f"LOST {type(exc).__name__}: {exc}")
    finally:
        await driver.close()
    lost = time.monotonic()
    last: BaseException | None = None
    attempts = 0
    while time.monotonic() - lost < wait_back_s:
        attempts += 1
        try:
            driver, ip = await connect(host)
        except (ConnectionLost, asyncio.TimeoutError, OSError) as exc:  # refused, no DNS, silent
            last = exc
            await asyncio.sleep(0.25)
            continue
        try:
            async with LabClient(ip, token=os.environ.get("INERVE_LAB_TOKEN")) as lab:
                status = await lab.status()
        finally:
            await driver.close()
        say(
            f"RECOVERED after {time.monotonic() - lost:.1f} s and {attempts} attempt(s): "
            f"{ip} streams again, lab clock {status['clock']}"
        )
        return 0
    say(f"FAIL: not back within {wait_back_s} s: {type(last).__name__}: {last}")
    return 1


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--host", default=os.environ.get("EMULATOR_HOST", "emulator"))
    p.add_argument("--wait-loss-s", type=float, default=120.0)
    p.add_argument("--wait-back-s", type=float, default=120.0)
    a = p.parse_args()
    sys.exit(asyncio.run(main(a.host, a.wait_loss_s, a.wait_back_s)))
