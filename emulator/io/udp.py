"""One arm's real-time UDP port, with a kernel queue of its own for the handshaken driver.

A plain non-blocking socket rather than asyncio's DatagramTransport, which reads one datagram
per loop iteration: the firmware sees its channels in arrival order only if the configuration
channel can drain every datagram queued ahead of a TCP request (a mode change must not
overtake the inputs the driver sent before it).

Two sockets share the port (SO_REUSEPORT): one open to everybody, and, once a handshake names
the driver's endpoint, one connected to it. Linux hands a datagram to the connected socket
whose peer matches its source, so a stranger flooding the port fills only the open socket's
queue and the driver's inputs are never dropped with his. The connected socket is read first.
A second daemon on the same address still fails to bind: the port is probed without
SO_REUSEPORT before it is taken.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import select
import socket
from collections.abc import Callable

Address = tuple[str, int]
RCVBUF_BYTES = 1 << 20

log = logging.getLogger("emulator")


def _udp_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    return sock


def _claim(ip: str, port: int) -> int:
    """Bind the port once without SO_REUSEPORT (EADDRINUSE if anyone holds it); its number."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind((ip, port))
        return int(probe.getsockname()[1])


class DriverSockets:
    """Which arms' drivers have datagrams waiting, for every arm in one syscall.

    The daemon asks in the middle of each tick, to answer them there rather than after the
    tick. A non-blocking read per arm would ask the same, but a read that finds nothing
    raises in Python, which on a loop that has just woken costs some 20 µs per arm per tick;
    a zero-timeout epoll costs one syscall for all of them. Each endpoint keeps its driver's
    socket registered here: the connected one once a handshake names the driver, the open
    one before."""

    def __init__(self) -> None:
        self._epoll = select.epoll()
        self._endpoints: dict[int, UdpEndpoint] = {}

    def watch(self, sock: socket.socket, endpoint: UdpEndpoint) -> None:
        self._epoll.register(sock.fileno(), select.EPOLLIN)
        self._endpoints[sock.fileno()] = endpoint

    def unwatch(self, sock: socket.socket) -> None:
        if self._endpoints.pop(sock.fileno(), None) is not None:
            self._epoll.unregister(sock.fileno())

    def drain_waiting(self) -> int:
        """Hand on what every driver's socket holds now, without the endpoints' `on_batch`
        (the caller sends the replies); how many datagrams that was."""
        count = 0
        for fd, _ in self._epoll.poll(0):
            endpoint = self._endpoints.get(fd)
            if endpoint is not None:
                count += endpoint.drain_driver()
        return count

    @property
    def closed(self) -> bool:
        return self._epoll.closed

    def close(self) -> None:
        self._epoll.close()
        self._endpoints.clear()


class UdpEndpoint:
    """The arm's real-time port: `drain` hands each datagram to `on_datagram(data, source)`."""

    def __init__(
        self,
        ip: str,
        port: int,
        on_datagram: Callable[[bytes, Address], None],
        on_batch: Callable[[], None],
        drivers: DriverSockets | None = None,
    ) -> None:
        self.ip = ip
        self.port = _claim(ip, port)
        self.sock = _udp_socket()
        self.sock.bind((ip, self.port))
        self.peer: Address | None = None
        """The endpoint the connected socket is connected to (None: no connected socket)."""
        self.send_dropped = 0
        self._on_datagram, self._on_batch = on_datagram, on_batch
        self._connected: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._batch = 4096
        self._drivers = drivers
        if drivers is not None:
            drivers.watch(self.sock, self)

    def start(self, loop: asyncio.AbstractEventLoop, batch: int) -> None:
        """Read on every wake-up, at most `batch` datagrams (the reader is level-triggered)."""
        self._loop, self._batch = loop, batch
        loop.add_reader(self.sock.fileno(), self.drain, batch)

    def follow(self, endpoint: Address | None) -> None:
        """Connect the driver's own socket to `endpoint` (the handshake's), or drop it."""
        if endpoint == self.peer:
            return
        self._drop_connected()
        if endpoint is None:
            return
        sock = _udp_socket()
        try:
            sock.bind((self.ip, self.port))
            sock.connect(endpoint)
        except OSError as exc:  # e.g. no route to the named endpoint: the open socket serves it
            sock.close()
            log.warning("no socket of its own for %s:%d: %s", *endpoint, exc)
            return
        self._connected, self.peer = sock, endpoint
        if self._loop is not None:
            self._loop.add_reader(sock.fileno(), self._drain_connected)
        if self._drivers is not None:
            self._drivers.unwatch(self.sock)
            self._drivers.watch(sock, self)

    def drain(self, limit: int = 4096, *, open_socket: bool = True, notify: bool = True) -> int:
        """Handle the datagrams already queued (at most `limit`, the driver's first).

        The connected socket's own wake-up reads only it: the open one has its own reader,
        and an empty read per driver datagram would be a wasted syscall on the reply path.
        """
        count = 0
        if self._connected is not None:
            count = self._read(self._connected, limit)
        if open_socket:
            count += self._read(self.sock, limit - count)
        if count and notify:
            self._on_batch()
        return count

    def _drain_connected(self) -> None:
        self.drain(self._batch, open_socket=False)

    def drain_driver(self) -> int:
        """What the driver's own socket holds now (the open one's before a handshake names
        it), without `on_batch`."""
        return self.drain(self._batch, open_socket=self._connected is None, notify=False)

    def _read(self, sock: socket.socket, limit: int) -> int:
        count = errors = 0
        while count < limit and errors < limit:
            try:
                data, addr = sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # ICMP errors surface here; the socket stays usable
                errors += 1
                log.debug("udp error on %s: %s", self.ip, exc)
                continue
            count += 1
            self._on_datagram(data, (str(addr[0]), int(addr[1])))
        return count

    def sendto(self, data: bytes, address: Address) -> None:
        try:
            self.sock.sendto(data, address)
        except OSError:
            self.send_dropped += 1  # a full buffer or a vanished peer: UDP may lose it

    def _drop_connected(self, read_rest: bool = True) -> None:
        sock, self._connected, self.peer = self._connected, None, None
        if sock is None:
            return
        if read_rest:
            self._read(sock, 4096)  # what it still holds arrived before the change
        if self._loop is not None:
            self._loop.remove_reader(sock.fileno())
        if self._drivers is not None:
            self._drivers.unwatch(sock)
            if read_rest:  # not closing: the open socket serves the driver again
                self._drivers.watch(self.sock, self)
        sock.close()

    def close(self) -> None:
        self._drop_connected(read_rest=False)
        if self._loop is not None:
            with contextlib.suppress(ValueError, OSError):
                self._loop.remove_reader(self.sock.fileno())
        if self._drivers is not None:
            self._drivers.unwatch(self.sock)
        self.sock.close()
