"""Shared fixtures: an in-process emulator daemon on its own loopback address."""

from __future__ import annotations

import random
import socket
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager

import pytest

from emulator.config import load
from emulator.server import Daemon
from protocol.wire import TCP_PORT, UDP_PORT


def ports_free(ip: str) -> bool:
    """Whether the controller's fixed ports can be bound on `ip` (another run may hold them)."""
    with socket.socket() as tcp, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
        try:
            tcp.bind((ip, TCP_PORT))
            udp.bind((ip, UDP_PORT))
        except OSError:
            return False
    return True


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def fresh_loopback() -> str:
    """A random loopback address whose controller ports are free.

    The driver cannot choose ports, so each emulated arm needs its own address; random ones,
    probed, stay apart even when several test runs share the machine.
    """
    rng = random.Random()
    for _ in range(200):
        ip = f"127.{rng.randrange(200, 254)}.{rng.randrange(0, 256)}.{rng.randrange(2, 254)}"
        if ports_free(ip):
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
