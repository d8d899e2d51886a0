"""Client-side reconnect: what `client/driver.py` lacks when the controller goes away.

`ResilientHold` is a small fixed-rate loop on `ArmDriver` that holds a pose. When no output
has arrived for `silence_s` (or the configuration channel fails), it declares the controller
lost, closes the driver, and reconnects with backoff until `give_up_s`; after a reconnect it
re-applies its modes and records a `Gap`. Every tick is recorded (`Tick`), connected or not,
so the record before the fault is complete and the gap is visible in it.

What `client/driver.py` should offer instead (see the report): `ConnectionLost` for every
channel failure (today a second request after the controller died raises the transport's
`ConnectionResetError`), a liveness deadline in `HostLoop` (today it runs on stale outputs
forever), and this reconnect-and-report policy as an option.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from dataclasses import dataclass, field
from typing import Any

from client.driver import ArmDriver
from protocol.wire import JointInput, Mode, RobotInput


@dataclass(frozen=True)
class Tick:
    t_s: float
    connected: bool
    output_id: int | None
    controller_us: int | None
    q0: float | None


@dataclass(frozen=True)
class Gap:
    """One outage as the client saw it."""

    host: str
    reason: str
    last_output_s: float
    detected_s: float
    restored_s: float
    attempts: int
    last_output_id: int | None
    first_output_id: int | None
    controller_restarted: bool
    """The controller's output ids (and clock) started again: it rebooted, not just the path."""

    @property
    def seconds(self) -> float:
        return self.restored_s - self.last_output_s

    def message(self) -> str:
        what = "the controller restarted" if self.controller_restarted else "the path recovered"
        return (
            f"controller {self.host} lost ({self.reason}) for {self.seconds:.2f} s: no output "
            f"after id {self.last_output_id}; reconnected after {self.attempts} attempt(s), "
            f"{what} (output id {self.first_output_id})"
        )

    def as_dict(self) -> dict[str, Any]:
        return {**self.__dict__, "seconds": self.seconds, "message": self.message()}


@dataclass
class ResilientHold:
    host: str
    rate_hz: float = 100.0
    silence_s: float = 0.25
    retry_s: float = 0.1
    give_up_s: float = 30.0
    modes: tuple[Mode, ...] = (Mode.POSITION,) * 7
    ticks: list[Tick] = field(default_factory=list)
    gaps: list[Gap] = field(default_factory=list)
    log: list[str] = field(default_factory=list)
    _driver: ArmDriver | None = None
    _pose: list[float] | None = None

    async def _connect(self) -> ArmDriver:
        driver = ArmDriver(self.host, timeout_s=1.0)
        await driver.connect(clear_error=True)
        await driver.set_modes(self.modes)
        return driver

    async def _drop(self) -> None:
        if self._driver is not None:
            with contextlib.suppress(Exception):
                await self._driver.close()
            self._driver = None

    async def _reconnect(self, reason: str, last_s: float, last_id: int | None) -> bool:
        detected = time.monotonic()
        self.log.append(f"controller {self.host} lost: {reason}; reconnecting")
        await self._drop()
        attempts = 0
        while time.monotonic() - detected < self.give_up_s:
            attempts += 1
            try:
                self._driver = await self._connect()
                self._driver.poll()
                first = await self._driver.wait_output(1.0)
            except (OSError, RuntimeError, asyncio.TimeoutError) as exc:
                await self._drop()
                if attempts == 1 or attempts % 20 == 0:
                    self.log.append(f"attempt {attempts}: {type(exc).__name__}: {exc}")
                await asyncio.sleep(min(self.retry_s * attempts, 1.0))
                continue
            first_id = first.output.output_id
            gap = Gap(
                self.host,
                reason,
                last_s,
                detected,
                time.monotonic(),
                attempts,
                last_id,
                first_id,
                last_id is not None and first_id <= last_id,
            )
            self.gaps.append(gap)
            self.log.append(gap.message())
            return True
        self.log.append(f"gave up on {self.host} after {self.give_up_s:g} s ({attempts} attempts)")
        return False

    async def run(self, seconds: float) -> None:
        """Hold the pose at the start for `seconds`, surviving outages."""
        self._driver = await self._connect()
        period = 1.0 / self.rate_hz
        t0 = time.monotonic()
        last_s, last_id = t0, None
        next_t = t0
        while (now := time.monotonic()) - t0 < seconds:
            driver = self._driver
            fresh = None
            if driver is not None:
                receptions = driver.drain()
                fresh = receptions[-1] if receptions else None
            if fresh is not None:
                last_s, last_id = fresh.received_s, fresh.output.output_id
                if self._pose is None:
                    self._pose = [j.position for j in fresh.output.joints]
            self.ticks.append(
                Tick(
                    now - t0,
                    driver is not None,
                    None if fresh is None else fresh.output.output_id,
                    None if fresh is None else fresh.output.timestamp_us,
                    None if fresh is None else fresh.output.joints[0].position,
                )
            )
            if now - last_s > self.silence_s:
                reason = f"no output for {self.silence_s * 1e3:.0f} ms"
                if not await self._reconnect(reason, last_s, last_id):
                    return
                last_s = time.monotonic()
                next_t = last_s
                continue
            if driver is not None:
                pose = self._pose or [0.0] * 7
                driver.send(RobotInput(tuple(JointInput.position_command(x) for x in pose)))
                driver.poll()
            next_t += period
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
        await self._drop()
