"""A raw real-time client in lockstep with a virtual-clock daemon, for the lab and fault tests.

`client.driver.ArmDriver` does the handshake and sends datagrams over the real UDP socket; the
lab's `advance(dt, expect_inputs=sent)` makes the daemon take every datagram sent so far, then
run the clock forward. After it, every reply the daemon released is already in the driver's
socket, so `drain()` sees it: the order of events is deterministic, nothing sleeps.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from client.driver import ArmDriver, Reception
from client.lab import LabClient
from protocol.wire import JointInput, Mode, RobotInput, RobotOutput

NUM_JOINTS = 7
T = TypeVar("T")


def efforts(values: dict[int, float], mode: Mode = Mode.EFFORT) -> RobotInput:
    """An effort-mode input: `values` per joint, 0 elsewhere."""
    external = mode == Mode.EXTERNAL_EFFORT
    return RobotInput(
        tuple(JointInput.effort_command(values.get(j, 0.0), external) for j in range(NUM_JOINTS))
    )


def idle() -> RobotInput:
    return RobotInput(tuple(JointInput.idle() for _ in range(NUM_JOINTS)))


def positions(output: RobotOutput) -> np.ndarray:
    return np.array([j.position for j in output.joints])


def rotor_temperatures(output: RobotOutput) -> np.ndarray:
    return np.array([j.rotor_temperature for j in output.joints])


@dataclass
class Lockstep:
    driver: ArmDriver
    lab: LabClient
    arm: int | str | None = None
    received: list[Reception] = field(default_factory=list)

    async def sync(self) -> list[Reception]:
        """Let the daemon take every datagram sent so far (no time passes); new outputs."""
        await self.lab.advance(0.0, expect_inputs=self.driver.stats.sent, arm=self.arm)
        return self._collect()

    async def step(self, command: RobotInput | None, dt_s: float) -> list[Reception]:
        """Send `command` (None: ask for the output only), then advance `dt_s`."""
        if command is None:
            self.driver.poll()
        else:
            self.driver.send(command)
        await self.lab.advance(dt_s, expect_inputs=self.driver.stats.sent, arm=self.arm)
        return self._collect()

    async def run(
        self, command: RobotInput | None, seconds: float, period_s: float = 0.01
    ) -> list[Reception]:
        """`command` every `period_s` for `seconds` of virtual time; every output received."""
        out: list[Reception] = []
        for _ in range(round(seconds / period_s)):
            out += await self.step(command, period_s)
        return out

    async def output(self, command: RobotInput | None = None) -> RobotOutput:
        """The controller's current output (one exchange, no time passes)."""
        if command is None:
            self.driver.poll()
        else:
            self.driver.send(command)
        got = await self.sync()
        assert got, "no reply within the exchange (is the downlink delayed?)"
        return got[-1].output

    def _collect(self) -> list[Reception]:
        got = self.driver.drain()
        self.received += got
        return got


async def poll_until(
    condition: Callable[[], Awaitable[T | None]], timeout_s: float, what: str
) -> T:
    """Await `condition` until it returns something other than None (a deadline, no fixed
    sleep: the loop gets a millisecond between tries to run the daemon)."""
    deadline = asyncio.get_running_loop().time() + timeout_s
    while (value := await condition()) is None:
        if asyncio.get_running_loop().time() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        await asyncio.sleep(0.001)
    return value


async def truth(lab: LabClient, arm: int = 0) -> dict[str, Any]:
    """The arm's ground truth now: one `joints` sample from a fresh subscription."""
    sub = await LabClient(lab.host, lab.port, lab.token).connect()
    try:
        await sub.subscribe(1000.0, ["joints"], arm=arm)
        await lab.advance(0.002)  # the next tick publishes a sample
        return await sub.next_event("joints")
    finally:
        await sub.close()
