"""Shared fixtures: an in-process emulator daemon on its own loopback address."""

from __future__ import annotations

import itertools
import socket
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager

import pytest

from emulator.config import load
from emulator.server import Daemon

_hosts = itertools.count(2)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def fresh_loopback() -> str:
    """A loopback address no other test in this run uses (the ports are fixed by the driver)."""
    n = next(_hosts)
    return f"127.0.{100 + n // 250}.{n % 250 + 2}"


@asynccontextmanager
async def running_daemon(*args: str) -> AsyncIterator[Daemon]:
    argv = ["--lab-port", str(free_port()), *args]
    if "--arm-ip" not in args:
        argv += ["--arm-ip", fresh_loopback()]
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
