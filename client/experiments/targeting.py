"""Which controller a session drives, and on what terms.

The target (`auto` asks the emulator's lab and takes silence for a real arm), the clock (the
emulator's own, or realtime), the plant behind the arm, and where a delay goes; and the errors
for a session that cannot be opened as asked. `Session.open` (session.py) decides with these.
"""

from __future__ import annotations

import asyncio
from typing import Any

from ..lab import LabClient

TARGETS = ("emulator", "hardware", "auto")
DELAY_AT = ("host", "link")
LAB_PROBE_S = 0.5
"""`auto`: how long the lab has to answer before the target is taken to be a real arm."""


class SessionError(RuntimeError):
    """The session cannot be opened as asked (target, clock, delay placement)."""


class Unreachable(SessionError):
    """No controller (or, for the emulator, no lab) answered where the session was pointed."""


class RefusedOnHardware(SessionError):
    """The experiment needs an emulator-only op (reset, payload, disturbance, link delay)."""


async def probe_lab(
    host: str, port: int, token: str | None, timeout_s: float = LAB_PROBE_S
) -> tuple[LabClient, dict[str, Any]] | None:
    """The emulator's lab and its status, if it answers a status request within `timeout_s`;
    else None."""
    lab = LabClient(host, port, token=token)
    try:
        await asyncio.wait_for(lab.connect(), timeout_s)
        status = await asyncio.wait_for(lab.status(), timeout_s)
    except (OSError, asyncio.TimeoutError, RuntimeError):
        await lab.close()
        return None
    return lab, status


def clock_for(status: dict[str, Any] | None, clock: str | None) -> str:
    """The clock to run on: the emulator's own (its lab's `status`, checked against `clock`),
    or realtime (no lab)."""
    if status is None:
        if clock == "virtual":
            raise SessionError("a real arm has no virtual clock; use --clock realtime")
        return "realtime"
    if clock is not None and status["clock"] != clock:
        raise SessionError(
            f"the emulator runs the {status['clock']} clock; pass --clock {status['clock']}"
        )
    return str(status["clock"])


def plant_of(status: dict[str, Any], host: str) -> str:
    """The plant behind the arm at `host`, as the emulator's lab `status` reports it."""
    arms = status["arms"]
    arm = next((a for a in arms if a["ip"] == host), arms[0])
    return str(arm.get("plant", "wxai"))


def delay_placement(target: str, delay_at: str | None) -> str:
    if delay_at is None:
        return "host" if target == "hardware" else "link"
    if delay_at not in DELAY_AT:
        raise SessionError(f"unknown delay placement {delay_at!r} (host or link)")
    if target == "hardware" and delay_at == "link":
        raise RefusedOnHardware("--delay-at link needs the emulator's uplink; use --delay-at host")
    return delay_at
