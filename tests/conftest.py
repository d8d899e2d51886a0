"""Shared fixtures: an in-process emulator daemon on its own loopback address."""

from __future__ import annotations

import random
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager

import pytest

from emulator.config import load
from emulator.io import Daemon
from protocol.ports import controller_ports_free, free_port


def fresh_loopback() -> str:
    """A random loopback address whose controller ports are free.

    The driver cannot choose ports, so each emulated arm needs its own address; random ones,
    probed, stay apart even when several test runs share the machine.
    """
    rng = random.Random()
    for _ in range(200):
        ip = f"127.{rng.randrange(200, 254)}.{rng.randrange(0, 256)}.{rng.randrange(2, 254)}"
        if controller_ports_free(ip):
            return ip
    raise RuntimeError("no loopback address with ports 50000/50001 free")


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
