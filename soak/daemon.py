"""The soak's view of the harness: emulator daemons as subprocesses, lab calls with a deadline.

A hang is a daemon that stops answering: every lab call here has a timeout, and a daemon
that misses it is reported, never waited for.
"""

from __future__ import annotations

import os

from harness.process import (
    REPO,
    Emulator,
    LabTimeout,
    kill,
    lab_call,
    launch,
    respawn,
    shutdown,
    started,
    status,
    wait_until,
)
from harness.raw_client import RawClient

__all__ = [
    "REPO",
    "Emulator",
    "LabTimeout",
    "RawClient",
    "kill",
    "lab_call",
    "launch",
    "load",
    "respawn",
    "shutdown",
    "started",
    "status",
    "wait_until",
]


def load() -> str:
    """The machine's 1-minute load average over its CPU count (the timing figures' context)."""
    one, five, _ = os.getloadavg()
    return f"{one:.2f}/{os.cpu_count()} (5 min {five:.2f})"
