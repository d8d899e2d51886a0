"""Free ports and addresses on this machine, for starting emulators beside each other.

The driver cannot choose the controller's ports (TCP 50001, UDP 50000), so every emulated arm
needs an address of its own; the lab's and a viewer's ports are picked free.
"""

from __future__ import annotations

import random
import socket

from protocol.wire import TCP_PORT, UDP_PORT


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nobody listens on at `host` now (the kernel's pick)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def controller_ports_free(ip: str) -> bool:
    """Whether a controller can bind `ip`'s ports: TCP as asyncio's servers bind it (with
    SO_REUSEADDR, so a closed daemon's TIME_WAIT does not count), UDP plainly."""
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as tcp:
            tcp.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            tcp.bind((ip, TCP_PORT))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
            udp.bind((ip, UDP_PORT))
    except OSError:
        return False
    return True


def free_loopback(rng: random.Random | None = None) -> str:
    """A random loopback address in 127.200.0.2–127.253.255.253 whose controller ports are free.

    The driver cannot choose ports, so each emulated arm needs its own address; random ones,
    probed, stay apart even when several runs (tests, a benchmark, a soak) share the machine.
    """
    rng = rng or random.Random()
    for _ in range(500):
        ip = f"127.{rng.randrange(200, 254)}.{rng.randrange(0, 256)}.{rng.randrange(2, 254)}"
        if controller_ports_free(ip):
            return ip
    raise RuntimeError("no loopback address with the controller's ports 50000/50001 free")


def free_loopbacks(count: int) -> list[str]:
    """`count` distinct free loopback addresses (see `free_loopback`)."""
    out: list[str] = []
    while len(out) < count:
        if (ip := free_loopback()) not in out:
            out.append(ip)
    return out
