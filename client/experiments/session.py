"""A connection to one controller plus, for the emulator, its lab channel."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from protocol.lab import ImpairmentSpec
from protocol.wire import ConfigurationAddress, ErrorState, Mode

from ..driver import ArmDriver
from ..joint_control import JointStateFeedback
from ..lab import LabClient
from ..loop import Controller, HostLoop, Trace


async def set_effort_max(driver: ArmDriver, joint: int, effort_max: float) -> None:
    """The controller's effort limit of one joint, through the joint-limits configuration.

    The controller clips every effort command at effort_max (for the double integrator,
    rad/s²), so a loop whose command exceeds it runs clipped at the actuator, as on hardware.
    The limits are not kept across a reboot: set them after every reset.
    """
    limits = list(await driver.get(ConfigurationAddress.JOINT_LIMITS))
    limits[joint] = replace(limits[joint], effort_max=effort_max)
    await driver.set(ConfigurationAddress.JOINT_LIMITS, tuple(limits))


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
    effort_max: float | None = None
    """Joint 0's effort limit, set after every reset (None: the controller's own)."""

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
        if self.effort_max is not None:
            await set_effort_max(self.driver, 0, self.effort_max)
        await self.driver.set_modes((Mode.EFFORT,) * 7)

    async def step_response(
        self,
        K: np.ndarray,
        step: float,
        steps: int,
        delay_ticks: int = 0,
        uplink_delay_ms: float = 0.0,
    ) -> Trace:
        controller = JointStateFeedback(
            np.asarray(K, dtype=float), reference=step, delay_ticks=delay_ticks
        )
        return await self.run(controller, step, steps, uplink_delay_ms)

    async def run(
        self, controller: Controller, step: float, steps: int, uplink_delay_ms: float = 0.0
    ) -> Trace:
        """A step of joint 0 to `step` regulated by `controller`, from a fresh start."""
        await self.fresh_start(uplink_delay_ms)
        lab = self.lab if self.clock == "virtual" else None
        target = np.zeros(7)
        target[0] = step  # the other joints are not regulated (zero effort)
        trace = await HostLoop(
            self.driver, controller, self.rate_hz, lab=lab, reference=lambda t: target
        ).run(steps)
        if trace.error_state != ErrorState.NONE:
            await self.driver.clear_error()
        return trace
