"""Free ports and addresses on this machine, for starting emulators beside each other.

The driver cannot choose the controller's ports (TCP 50001, UDP 50000), so every emulated arm
needs an address of its own; the lab's and a viewer's ports are picked free.
"""

from __future__ import annotations

import socket

from .wire import TCP_PORT, UDP_PORT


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
