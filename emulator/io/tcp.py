"""The configuration port (TCP 50001) of one arm: bytes in and out of the station.

A plain `asyncio.Protocol`: the station decodes frames, answers and decides when to close;
this only moves bytes, drains the real-time socket first (inputs that arrived before a
configuration request must reach the firmware before it) and bounds a frame that never
completes (a slow-loris), which is a matter of wall time, not of the emulated clock.
"""

from __future__ import annotations

import asyncio
import logging
import socket
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .daemon import Daemon

SLOW_FRAME_S = 10.0
"""A TCP frame that stays incomplete this long is a slow-loris: the connection is closed."""

log = logging.getLogger("emulator")


class TcpSession(asyncio.Protocol):
    def __init__(self, daemon: Daemon, arm: int) -> None:
        self.daemon = daemon
        self.arm = arm
        self.conn: int | None = None
        self.transport: asyncio.Transport | None = None
        self._slow: asyncio.TimerHandle | None = None

    def connection_made(self, transport: Any) -> None:
        self.transport = transport
        sock = transport.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        peer = transport.get_extra_info("peername")
        self.conn = self.daemon.station.tcp_connected(self.arm, (str(peer[0]), int(peer[1])))
        if self.conn is None:
            transport.close()
            self.daemon.transmit()  # the refusal's log line
            return
        self.daemon.sessions[self.conn] = self

    def data_received(self, data: bytes) -> None:
        if self.conn is None:
            return
        daemon = self.daemon
        daemon.drain_udp(self.arm)
        daemon.station.receive_tcp(self.conn, data, daemon.now())
        if daemon.station.frame_pending(self.conn):
            if self._slow is None:  # the bound is on the frame, not on each read
                loop = asyncio.get_running_loop()
                self._slow = loop.call_later(SLOW_FRAME_S, self._too_slow)
        elif self._slow is not None:
            self._slow.cancel()
            self._slow = None
        daemon.transmit()

    def _too_slow(self) -> None:
        arm = self.daemon.station.arms[self.arm]
        arm.log(logging.WARNING, "tcp_slow", f"a frame stayed incomplete {SLOW_FRAME_S:.0f} s")
        self.close()
        self.daemon.transmit()

    def write(self, data: bytes) -> None:
        if self.transport is not None and not self.transport.is_closing():
            self.transport.write(data)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()

    def connection_lost(self, exc: Exception | None) -> None:
        if self._slow is not None:
            self._slow.cancel()
        if self.conn is None:
            return
        daemon = self.daemon
        daemon.sessions.pop(self.conn, None)
        daemon.station.tcp_closed(self.conn, daemon.now())
        self.conn = None
        daemon.transmit()
