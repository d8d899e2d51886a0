"""The emulator in the test's own process: a `Daemon` on free loopback addresses.

For tests that drive the daemon through its sockets and its lab on the virtual clock; a
realtime daemon that must not share the test's interpreter lock runs as a process instead
(`harness.process`).
"""

from __future__ import annotations

import errno
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from emulator.config import load
from emulator.io import Daemon
from hostio.ports import free_loopback, free_port

ATTEMPTS = 5


def address(d: Daemon) -> tuple[str, int]:
    """The daemon's lab address (set once started)."""
    assert d.lab_address is not None
    return (str(d.lab_address[0]), int(d.lab_address[1]))


@asynccontextmanager
async def daemon(*args: str, arms: int = 1) -> AsyncIterator[Daemon]:
    """An in-process daemon on `arms` free loopback addresses, unless `args` name them (a
    taken one is retried when the addresses were picked here); `daemon.arms[i].ip` says which.

    It keeps the normal scheduler unless `args` ask for a priority: its loop is the test's
    own thread, which must not turn real-time under a test that did not ask."""
    named = "--arm-ip" in args
    for attempt in range(ATTEMPTS):
        argv = ["--lab-port", str(free_port()), "--rt-priority", "0", *args]
        for _ in range(0 if named else arms):
            argv += ["--arm-ip", free_loopback()]
        d = Daemon(load(argv))
        try:
            await d.start()
        except OSError as exc:
            await d.stop()
            if exc.errno == errno.EADDRINUSE and not named and attempt < ATTEMPTS - 1:
                continue
            raise
        try:
            yield d
        finally:
            await d.stop()
        return
