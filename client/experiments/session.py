"""A connection to one controller plus, for the emulator, its lab channel."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocol.lab import ImpairmentSpec
from protocol.wire import ErrorState, Mode

from ..driver import ArmDriver
from ..joint_control import JointStateFeedback
from ..lab import LabClient
from ..loop import HostLoop, Trace


async def connect(
    host: str, lab_host: str, lab_port: int, clock: str, lab_token: str | None = None
) -> tuple[ArmDriver, LabClient]:
    """The emulator's lab (its clock checked against `clock`) and a driver to its controller."""
    lab = await LabClient(lab_host, lab_port, token=lab_token).connect()
    status = await lab.status()
    if status["clock"] != clock:
        await lab.close()
        raise SystemExit(
            f"the emulator runs the {status['clock']} clock; pass --clock {status['clock']}"
        )
    driver = ArmDriver(host)
    await driver.connect(clear_error=True)
    return driver, lab


@dataclass
class Session:
    driver: ArmDriver
    lab: LabClient
    clock: str = "virtual"
    rate_hz: float = 100.0

    @classmethod
    async def open(
        cls,
        host: str,
        lab_host: str,
        lab_port: int,
        clock: str,
        rate_hz: float = 100.0,
        lab_token: str | None = None,
    ) -> Session:
        driver, lab = await connect(host, lab_host, lab_port, clock, lab_token)
        return cls(driver, lab, clock, rate_hz)

    async def close(self) -> None:
        await self.driver.close()
        await self.lab.close()

    async def fresh_start(self, uplink_delay_ms: float = 0.0) -> None:
        """The arm back at rest, the uplink delay set, every joint in effort mode."""
        await self.lab.set_impairment(ImpairmentSpec(delay_ms=uplink_delay_ms), "uplink")
        await self.lab.reset()
        await self.driver.clear_error()
        await self.driver.set_modes((Mode.EFFORT,) * 7)

    async def step_response(
        self,
        K: np.ndarray,
        step: float,
        steps: int,
        delay_ticks: int = 0,
        uplink_delay_ms: float = 0.0,
    ) -> Trace:
        await self.fresh_start(uplink_delay_ms)
        controller = JointStateFeedback(
            np.asarray(K, dtype=float), reference=step, delay_ticks=delay_ticks
        )
        lab = self.lab if self.clock == "virtual" else None
        target = np.zeros(7)
        target[controller.joint] = step  # the other joints are not regulated (zero effort)
        trace = await HostLoop(
            self.driver, controller, self.rate_hz, lab=lab, reference=lambda t: target
        ).run(steps)
        if trace.error_state != ErrorState.NONE:
            await self.driver.clear_error()
        return trace
