"""Emulator daemons as subprocesses (the interop harness's), and a lab call with a deadline.

A hang is a daemon that stops answering: every lab call here has a timeout, and a daemon
that misses it is reported, never waited for.
"""

from __future__ import annotations

import os
import signal
import socket
import sys
import time
from pathlib import Path
from typing import Any

import msgpack

REPO = Path(__file__).resolve().parents[1]
_INTEROP = str(REPO / "tests" / "interop")
if _INTEROP not in sys.path:
    sys.path.insert(0, _INTEROP)

import interop_harness as harness  # noqa: E402
from interop_harness import (  # noqa: E402
    START_TIMEOUT_S,
    Emulator,
    RawClient,
    launch,
    shutdown,
    wait_until,
)

__all__ = [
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


class LabTimeout(RuntimeError):
    """The lab did not answer in time: the daemon hangs (or is gone)."""


def lab_call(
    port: int,
    op: str,
    timeout_s: float = 2.0,
    token: str | None = None,
    host: str = "127.0.0.1",
    **fields: Any,
) -> dict[str, Any]:
    """One lab request on a fresh connection; raises `LabTimeout` after `timeout_s`."""
    message = {"op": op, **fields}
    if token is not None:
        message["token"] = token
    deadline = time.monotonic() + timeout_s
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as s:
            s.sendall(msgpack.packb(message, use_bin_type=True))
            unpacker = msgpack.Unpacker(raw=False, strict_map_key=False)
            while True:
                s.settimeout(max(0.01, deadline - time.monotonic()))
                chunk = s.recv(65536)
                if not chunk:
                    raise LabTimeout(f"lab {host}:{port} closed the connection before answering")
                unpacker.feed(chunk)
                for reply in unpacker:
                    return dict(reply)
    except (TimeoutError, OSError) as exc:
        raise LabTimeout(f"lab {host}:{port}: no answer to {op} in {timeout_s:g}s: {exc}") from None


def status(emu: Emulator, timeout_s: float = 2.0, **fields: Any) -> dict[str, Any]:
    """The whole lab status (daemon timing and every arm); raises `LabTimeout`."""
    reply = lab_call(emu.lab_port, "status", timeout_s, **fields)
    if not reply.get("ok"):
        raise RuntimeError(f"lab status failed: {reply}")
    return reply


def kill(emu: Emulator, sig: int = signal.SIGKILL) -> None:
    """Kill the daemon (no cleanup: the kernel closes its sockets)."""
    if emu.alive:
        emu.process.send_signal(sig)
        emu.process.wait(5.0)
    emu.stopped = (emu.process.returncode, 0.0)


def respawn(emu: Emulator) -> Emulator:
    """A new daemon on the same address with the same flags (a new lab port), not yet up.

    Call it from a thread that outlives the daemon (not `asyncio.to_thread`): the daemon's
    parent-death signal fires when the thread that spawned it exits.
    """
    return harness._spawn(emu.ip, emu.args)


def started(new: Emulator) -> Emulator:
    """`new` once it serves (any thread may wait); killed if it never does."""
    try:
        new.wait_event("start", START_TIMEOUT_S)
    except AssertionError:
        if new.alive:
            new.process.kill()
            new.process.wait(5.0)
        raise
    return new


def load() -> str:
    """The machine's 1-minute load average over its CPU count (the timing figures' context)."""
    one, five, _ = os.getloadavg()
    return f"{one:.2f}/{os.cpu_count()} (5 min {five:.2f})"
