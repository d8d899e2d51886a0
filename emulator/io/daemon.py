"""The asyncio shell around the station: sockets, one timer, and `transmit()`.

Everything that decides anything lives in `emulator.core`; this module reads sockets, tells
the station what arrived and when, then `transmit()`s what the station wants sent and
re-arms its one timer from `get_timer()`. A datagram's path: socket → `receive_datagram` →
`transmit` → socket. The timer runs the station's ticks step by step (`timer_steps`), and
between two steps the shell answers what its drivers sent meanwhile, the same path.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import functools
import logging
import os
import resource
import socket

from hostio.timerfd import TimerFd, monotonic

from ..config import DaemonConfig
from ..core import AddressChanged, CloseConnection, EndpointChanged, Log, Station, cascade
from ..core.arm import Address, ArmCore
from ..settings import RT_AUTO, RT_AUTO_PRIORITY
from .lab_server import LabServer
from .logs import RateLimitedLog
from .tcp import TcpSession
from .udp import DriverSockets, UdpEndpoint

log = logging.getLogger("emulator")
READER_BATCH = 16
"""Datagrams one socket wake-up handles before the loop serves its timers again: a driver
that answers every reply at once keeps the socket non-empty, and reading it to empty would
starve the tick (the reader is level-triggered, so the rest is read on the next pass)."""


class Daemon:
    def __init__(self, config: DaemonConfig) -> None:
        self.config = config
        self.station = Station(config)
        self.lab_address: tuple[str, int] | None = None
        self.sessions: dict[int, TcpSession] = {}
        self.lab = LabServer(self)
        self._udp: list[UdpEndpoint | None] = [None] * len(self.station.arms)
        self._drivers = DriverSockets()
        self._servers: list[asyncio.AbstractServer] = []
        self._tcp: list[asyncio.AbstractServer | None] = [None] * len(self.station.arms)
        self._timer: TimerFd | None = None
        self._armed: float | None = None
        """The deadline the timer is armed for as a one-shot (None: not armed as one)."""
        self._grid: tuple[float, float] | None = None
        """The tick grid the timer fires on as a periodic timer (None: not periodic)."""
        period_ns = 1e9 / config.rate_hz
        self._periodic = abs(period_ns - round(period_ns)) < 1e-6
        """Whether the kernel can keep the tick grid itself: its interval is whole
        nanoseconds, so the timer's expiries and the station's ticks never drift apart."""
        self._logs: dict[str, RateLimitedLog] = {}
        self._moving: set[asyncio.Task[None]] = set()
        self._stopped = asyncio.Event()
        self.rt_priority = 0
        """The SCHED_FIFO priority the loop got (0: the normal scheduler)."""
        self._scheduler: tuple[int, os.sched_param] = (os.SCHED_OTHER, os.sched_param(0))
        """The loop thread's policy and priority before, restored by `stop`."""

    @property
    def arms(self) -> list[ArmCore]:
        return self.station.arms

    @property
    def virtual(self) -> bool:
        return self.station.virtual

    @property
    def virtual_now(self) -> float:
        return self.station.now_s

    def now(self) -> float:
        return self.station.now_s if self.virtual else monotonic()

    # --- lifecycle ---------------------------------------------------------------------------

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        if self._drivers.closed:  # stopped before: started again
            self._drivers = DriverSockets()
        for arm in self.arms:
            await self._serve_arm(arm, arm.ip)
        if self.config.lab_enabled:
            host, port = self.config.lab_host, self.config.lab_port
            try:
                lab = await asyncio.start_server(self.lab.serve, host, port)
            except OSError as exc:
                raise _unbindable(exc, host, f"lab TCP {port}") from exc
            self._servers.append(lab)
            self.lab_address = lab.sockets[0].getsockname()[:2]
        if not self.virtual:
            self._scheduler = (os.sched_getscheduler(0), os.sched_getparam(0))
            self.rt_priority = _run_fifo(self.config.rt_priority)
            self._timer = TimerFd()
            loop.add_reader(self._timer.fd, self._on_timer)
            self.station.start(monotonic())
        self.transmit()
        if not cascade.CACHED:
            log.warning(
                "numba has no directory to cache its compiled loops in (set NUMBA_CACHE_DIR "
                "to a writable one): each start compiles them afresh",
                extra={"event": "numba_cache"},
            )
        lab_at = f"on {self.lab_address[0]}:{self.lab_address[1]}" if self.lab_address else "off"
        log.info(
            "serving %d arm(s) on %s, lab %s, %s clock at %g Hz%s, firmware %s",
            len(self.arms),
            ", ".join(a.ip for a in self.arms),
            lab_at,
            self.config.clock,
            self.config.rate_hz,
            f" (SCHED_FIFO {self.rt_priority})" if self.rt_priority else "",
            self.config.firmware,
            extra={"event": "start"},
        )

    async def _serve_arm(self, arm: ArmCore, ip: str) -> None:
        udp, sock = self._bind(arm.index, ip)
        await self._listen(arm.index, udp, sock)

    def _bind(self, index: int, ip: str) -> tuple[UdpEndpoint, socket.socket]:
        """The arm's two ports on `ip`, bound (OSError if either cannot be, its message naming
        the address and the port: a person reads it, not an errno)."""
        port = self.config.udp_port
        try:
            on_datagram = functools.partial(self._datagram, index)
            udp = UdpEndpoint(ip, port, on_datagram, self._batch, self._drivers)
        except OSError as exc:
            raise _unbindable(exc, ip, f"UDP {port}") from exc
        try:
            sock = socket.create_server((ip, self.config.tcp_port))
        except OSError as exc:
            udp.close()
            raise _unbindable(exc, ip, f"TCP {self.config.tcp_port}") from exc
        return udp, sock

    async def _listen(self, index: int, udp: UdpEndpoint, sock: socket.socket) -> None:
        loop = asyncio.get_running_loop()
        udp.start(loop, READER_BATCH)
        self._udp[index] = udp
        server = await loop.create_server(lambda: TcpSession(self, index), sock=sock)
        self._tcp[index] = server
        self._servers.append(server)

    async def stop(self) -> None:
        loop = asyncio.get_running_loop()
        if self._timer is not None:
            loop.remove_reader(self._timer.fd)
            self._timer.close()
            self._timer = None
        if self.rt_priority:  # an in-process daemon (tests, scripts) leaves its host as it was
            os.sched_setscheduler(0, *self._scheduler)
            self.rt_priority = 0
        for server in self._servers:
            server.close()
        for subscriber in self.lab.subscribers:
            subscriber.writer.close()
        for session in list(self.sessions.values()):
            session.close()
        for udp in self._udp:
            if udp is not None:
                udp.close()
        self._udp = [None] * len(self.arms)
        self._drivers.close()
        for server in self._servers:
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(server.wait_closed(), 0.5)
        self._stopped.set()

    async def wait_stopped(self) -> None:
        await self._stopped.wait()

    # --- what arrives -------------------------------------------------------------------------

    def _datagram(self, arm: int, data: bytes, source: Address) -> None:
        self.station.receive_datagram(data, source, self.now(), arm)

    def _batch(self) -> None:
        self.lab.arrivals.set()
        self.transmit()

    def drain_udp(self, arm: int) -> None:
        """Read what the arm's real-time socket already holds (before a TCP request)."""
        udp = self._udp[arm]
        if udp is not None:
            udp.drain()

    def _on_timer(self) -> None:
        assert self._timer is not None
        if self._timer.expirations():
            self._armed = None  # if it was a one-shot, it is disarmed now
            # Between a tick's steps, what the drivers sent meanwhile is answered: a tick
            # takes a tenth of a period or more, and a datagram that waited for all of it was
            # the round trip's tail (p99 1.8× the bare echo's; 1.2–1.5× answered mid-tick).
            for _ in self.station.timer_steps(monotonic()):
                if self._drivers.drain_waiting():
                    self.lab.arrivals.set()
                    self._send_datagrams()
            self.transmit()

    def run_until(self, target: float) -> None:
        """Virtual clock: run the station to `target` and send what it produced."""
        self.station.run_until(target)
        self.transmit()

    # --- what leaves --------------------------------------------------------------------------

    def transmit(self) -> None:
        """Send what the station wants sent, act on its events, re-arm the timer."""
        station = self.station
        self._send_datagrams()
        for conn, tcp in list(self.sessions.items()):
            data = station.data_to_send(conn)
            if data:
                tcp.write(data)
        while (event := station.next_event()) is not None:
            if isinstance(event, Log):
                self._log(event)
            elif isinstance(event, EndpointChanged):
                endpoint = self._udp[event.arm]
                if endpoint is not None:
                    endpoint.follow(event.endpoint)
            elif isinstance(event, CloseConnection):
                session = self.sessions.get(event.conn)
                if session is not None:
                    session.close()
            elif isinstance(event, AddressChanged):
                self._move(event)
        if self.lab.subscribers:
            self.lab.flush()
        if self._timer is not None:
            self._rearm(station.get_timer())

    def _rearm(self, deadline: float | None) -> None:
        """Set the timer for `deadline`, with as few `timerfd_settime` calls as it can: one
        costs some 5 µs warm and several times that after the loop slept, and a loop that
        re-armed on every tick and datagram paid it 500 times a second and more.

        When the deadline is the next tick, the timer is made periodic on the tick grid and
        then left alone: the kernel re-arms it. A release or a held request due before the
        next tick takes a one-shot, and the next call puts the timer back on the grid."""
        timer, station = self._timer, self.station
        assert timer is not None
        if deadline is None:
            if self._armed is not None or self._grid is not None:
                timer.disarm()
            self._armed = self._grid = None
        elif self._periodic and deadline == station.next_tick_s:
            if self._grid != station.tick_grid or self._armed is not None:
                self._grid, self._armed = station.tick_grid, None
                timer.arm(deadline, station.period_s)
        elif deadline != self._armed:
            self._armed, self._grid = deadline, None
            timer.arm(deadline)

    def _send_datagrams(self) -> None:
        udp = self._udp
        for index, data, address in self.station.datagrams_to_send():
            endpoint = udp[index]
            if endpoint is not None:
                endpoint.sendto(data, address)

    def _log(self, event: Log) -> None:
        limiter = self._logs.get(event.arm)
        if limiter is None:
            limiter = self._logs[event.arm] = RateLimitedLog(
                logging.getLogger("emulator.arm" if event.arm else "emulator"), arm=event.arm
            )
        limiter.emit(event.level, event.event, event.message)

    def _move(self, event: AddressChanged) -> None:
        """A reboot brought the arm up on its new manual IP: serve it there, or say why not.

        The ports are bound here, synchronously, so a driver that reconnects at once finds
        them (the kernel queues its connection until the server accepts it)."""
        try:
            udp, sock = self._bind(event.arm, event.new)
        except OSError as exc:
            log.warning(
                "arm %s cannot move to its new manual IP %s: %s; it stays at %s",
                event.old,
                event.new,
                exc.strerror or exc,
                event.old,
                extra={"event": "address", "arm": event.old},
            )
            return
        old_udp, old_tcp = self._udp[event.arm], self._tcp[event.arm]
        if old_udp is not None:
            old_udp.close()
        if old_tcp is not None:
            old_tcp.close()
        self.arms[event.arm].moved(event.new)
        task = asyncio.get_running_loop().create_task(self._listen(event.arm, udp, sock))
        self._moving.add(task)
        task.add_done_callback(self._moving.discard)

    def send_failed(self, arm: int) -> int:
        udp = self._udp[arm]
        return udp.send_dropped if udp is not None else 0


def _run_fifo(priority: int) -> int:
    """This thread (the loop's) under SCHED_FIFO at `priority`; the priority it got: 0 if none
    was asked for or the kernel refused (said once, and the daemon runs as it would).

    `RT_AUTO` (the default) asks for `RT_AUTO_PRIORITY`, or for the RLIMIT_RTPRIO an
    administrator granted when it is lower; its refusal is the common case for a user without
    privileges, so it is said at info, not as a warning."""
    if priority == 0:
        return 0
    auto = priority == RT_AUTO
    wanted = [RT_AUTO_PRIORITY] if auto else [priority]
    if auto:
        granted = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
        if 0 < granted < RT_AUTO_PRIORITY:
            wanted.append(granted)
    why = ""
    for asked in wanted:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(asked))
        except OSError as exc:
            why = exc.strerror or str(exc)
            continue
        return asked
    if auto:
        log.info(
            "the loop runs under the normal scheduler: SCHED_FIFO %d refused (%s); root, "
            "CAP_SYS_NICE or an RLIMIT_RTPRIO would give it, --rt-priority 0 skips the attempt",
            RT_AUTO_PRIORITY,
            why,
            extra={"event": "rt_priority"},
        )
    else:
        log.warning(
            "rt_priority %d refused (%s): the loop runs under the normal scheduler; it needs "
            "root, CAP_SYS_NICE or an RLIMIT_RTPRIO of %d",
            priority,
            why,
            priority,
            extra={"event": "rt_priority"},
        )
    return 0


def _unbindable(exc: OSError, ip: str, port: str) -> OSError:
    """`exc` retold: which address and port, and what would help."""
    why = exc.strerror or str(exc)
    if exc.errno == errno.EADDRNOTAVAIL:
        why += " (not an address of this host: any of 127.0.0.0/8, or one an interface has)"
    elif exc.errno == errno.EADDRINUSE:
        why += " (another emulator or simulator serves it)"
    return OSError(exc.errno, f"{ip} {port}: {why}")
