"""Shared fixtures: an in-process emulator daemon on its own loopback address."""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager

import pytest

from emulator.config import load
from emulator.io import Daemon
from hostio.ports import free_loopback, free_port


@asynccontextmanager
async def running_daemon(*args: str) -> AsyncIterator[Daemon]:
    argv = ["--lab-port", str(free_port()), *args]
    if "--arm-ip" not in args:
        argv += ["--arm-ip", free_loopback()]
    daemon = Daemon(load(argv))
    await daemon.start()
    try:
        yield daemon
    finally:
        await daemon.stop()


@pytest.fixture
def emulator() -> Callable[..., object]:
    """`async with emulator("--plant", "double-integrator", "--clock", "virtual") as daemon:`"""
    return running_daemon
