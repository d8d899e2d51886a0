"""Every arm of one daemon as a single sans-IO object, driven like aioquic's connection.

The shell feeds it what arrives and when (`receive_datagram`, `tcp_connected`,
`receive_tcp`, `tcp_closed`, `handle_timer`), then reads what to do: `datagrams_to_send()`,
`data_to_send(conn)`, `next_event()`, and `get_timer()` for when to call again. Time is
always an argument: the realtime shell passes CLOCK_MONOTONIC, the virtual clock passes the
time its `advance` reached, and tests pass whatever they like.

A datagram's path: `receive_datagram` → the arm (foreign sources dropped, the links skipped
when both are clean and idle) → the firmware's reply → the outbox. A configuration request
waits, in realtime, until every real-time datagram that reached the arm before it has left
the uplink and been read by the firmware (`--reply-delay-us` after it arrived), so a mode
change cannot overtake the inputs sent before it (on a real delayed network the TCP segment
would wait behind them). The virtual clock does not wait: time passes only on `advance`, and
waiting would deadlock a lockstep client.
"""

from __future__ import annotations

import itertools
import logging
import math
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from typing import Any

from protocol.errors import ProtocolError
from protocol.lab import (
    DisturbanceRequest,
    FaultRequest,
    GetImpairmentRequest,
    PayloadRequest,
    ResetRequest,
    SetImpairmentRequest,
    StatusRequest,
    WatchdogRequest,
)
from protocol.model import PlantExtras
from protocol.wire import FrameDecoder, FrameTooLarge, TcpCommand, frame

from ..config import DaemonConfig
from .arm import Address, ArmCore, Outbox
from .assemble import build_arm
from .events import CloseConnection, Event, Log
from .plants import MujocoPlant
from .streams import Subscription, datagram_records, refresh_recording, tick_records
from .timing import LoopTiming

MAX_CATCH_UP = 5
"""Overdue ticks one wake-up may run; older ones are dropped (and counted)."""
REBOOT_REQUEST = bytes([TcpCommand.REBOOT])
EPS = 1e-9


@dataclass
class TcpConnection:
    arm: int
    peer: Address
    decoder: FrameDecoder = field(default_factory=FrameDecoder)
    out: bytearray = field(default_factory=bytearray)
    held: deque[tuple[float, bytes]] = field(default_factory=deque)
    """Requests waiting for the uplink to deliver what arrived first: (not before, payload)."""
    closing: bool = False


class Station:
    """All arms of a daemon, their clock, TCP sessions, lab operations and streams."""

    def __init__(self, config: DaemonConfig, now: float = 0.0) -> None:
        self.config = config
        self.virtual = config.clock == "virtual"
        self.period_s = 1.0 / config.rate_hz
        self._events: deque[Event] = deque()
        self.arms = [build_arm(a, config, i, self._events, now) for i, a in enumerate(config.arms)]
        taken = {arm.ip for arm in self.arms}
        for arm in self.arms:
            arm.taken = taken
        self.timing = LoopTiming(period_s=self.period_s)
        self.timing.reset(now)
        self.now_s = now
        self.tick_index = 0
        self._t0 = now
        self._outbox: Outbox = []
        self._conns: dict[int, TcpConnection] = {}
        self._conn_ids = itertools.count(1)
        self.subscriptions: list[Subscription] = []
        self._sub_ids = itertools.count(1)

    def start(self, now: float) -> None:
        """The controllers power on at `now`; the first tick is due then."""
        self._t0 = self.now_s = now
        self.timing.reset(now)
        for arm in self.arms:
            arm.firmware.power_on(now)

    # --- what the shell reads ---------------------------------------------------------------

    def datagrams_to_send(self) -> Outbox:
        """(arm index, datagram, destination) due to leave now, in order."""
        out, self._outbox = self._outbox, []
        return out

    def data_to_send(self, conn: int) -> bytes:
        c = self._conns.get(conn)
        if c is None or not c.out:
            return b""
        data = bytes(c.out)
        c.out.clear()
        return data

    def next_event(self) -> Event | None:
        return self._events.popleft() if self._events else None

    @property
    def tick_grid(self) -> tuple[float, float]:
        """(the first tick's time, the period): every tick falls on this grid until `start`."""
        return self._t0, self.period_s

    @property
    def next_tick_s(self) -> float:
        return self._t0 + self.tick_index * self.period_s

    def get_timer(self) -> float | None:
        """When `handle_timer` must next run: the next tick, a delayed datagram's release, or
        a configuration request's turn. None in virtual time (only `run_until` moves it)."""
        if self.virtual:
            return None
        t = self.next_tick_s
        for arm in self.arms:
            release = arm.next_release()
            if release is not None and release < t:
                t = release
        for c in self._conns.values():
            if c.held and c.held[0][0] < t:
                t = c.held[0][0]
        return t

    # --- what the shell feeds -----------------------------------------------------------------

    def receive_datagram(self, data: bytes, addr: Address, now: float, arm: int = 0) -> None:
        self.arms[arm].receive_datagram(data, addr, now, self._outbox)

    def handle_timer(self, now: float) -> None:
        """Realtime: every tick due by `now` (at most MAX_CATCH_UP; the rest are dropped and
        counted, as a stalled firmware loses that time), every release due, the held
        configuration requests whose turn has come."""
        for _ in self.timer_steps(now):
            pass

    def timer_steps(self, now: float) -> Iterator[None]:
        """`handle_timer` in steps (each arm's drive substeps, `Firmware.tick_steps`): between
        two the shell may hand in the datagrams that arrived meanwhile, and send their
        replies, so that a datagram that lands during a tick is answered within it."""
        if self.virtual:
            return
        period = self.period_s
        nominal = self._t0 + self.tick_index * period
        if now + EPS >= nominal:
            due = int((now - nominal) / period + EPS) + 1
            skipped = max(0, due - MAX_CATCH_UP)
            # A starved loop catches up a few ticks at a time: running every overdue tick back
            # to back makes each wake-up later than the last (sockets and signals unserved).
            self.tick_index += skipped
            self.timing.skipped += skipped
            for _ in range(due - skipped):
                nominal = self._t0 + self.tick_index * period
                yield from self._tick_steps(nominal)
            self.timing.record(now - nominal, due - 1)
        self.now_s = max(self.now_s, now)
        self._release(now)
        self._serve_held(now)

    def run_until(self, target: float) -> None:
        """Virtual clock: every tick and release up to `target` (ticks at `target` wait)."""
        while True:
            t_tick = self.tick_index * self.period_s
            releases = [t for t in (a.next_release() for a in self.arms) if t is not None]
            t_release = min(releases) if releases else math.inf
            if t_tick < target - EPS and t_tick <= t_release + EPS:
                self.now_s = max(self.now_s, t_tick)
                self._tick(t_tick)
                self.timing.record(0.0, 0)
            elif t_release <= target + EPS:
                self.now_s = max(self.now_s, t_release)
                self._release(self.now_s)
            else:
                break
        self.now_s = target
        self._release(target)

    def _tick(self, t: float) -> None:
        for _ in self._tick_steps(t):
            pass

    def _tick_steps(self, t: float) -> Iterator[None]:
        self._release(t)
        for arm in self.arms:
            fw = arm.firmware
            fw.publish(t)  # the previous tick's sample is due now: replies carry it from here
            yield from fw.tick_steps(t)
        self.tick_index += 1
        if self.subscriptions:
            tick_records(self.subscriptions, t, self.timing, self.arms)

    def _release(self, now: float) -> None:
        for arm in self.arms:
            if not arm.quiet:
                arm.release(now, self._outbox)
        if self.subscriptions:
            datagram_records(self.subscriptions, self.arms)

    # --- TCP --------------------------------------------------------------------------------

    def tcp_connected(self, arm: int, peer: Address) -> int | None:
        """A new connection to an arm's configuration port: its id, or None if refused (the
        controller accepts one driver at a time)."""
        if not self.arms[arm].tcp_connect(peer):
            return None
        conn = next(self._conn_ids)
        self._conns[conn] = TcpConnection(arm, peer)
        return conn

    def receive_tcp(self, conn: int, data: bytes, now: float) -> None:
        c = self._conns.get(conn)
        if c is None or c.closing:
            return
        arm = self.arms[c.arm]
        try:
            payloads = list(c.decoder.feed(data))
        except FrameTooLarge as exc:
            arm.counters.tcp_malformed += 1
            arm.log(logging.WARNING, "tcp_oversized", f"closed {c.peer}: {exc}")
            self._close(conn, c, str(exc))
            return
        not_before = -math.inf if self.virtual else arm.horizon
        c.held.extend((not_before, p) for p in payloads)
        self._serve(conn, c, now)

    def frame_pending(self, conn: int) -> bool:
        """Part of a frame is buffered (the shell bounds how long that may last)."""
        c = self._conns.get(conn)
        return c is not None and c.decoder.pending > 0

    def tcp_closed(self, conn: int, now: float) -> None:
        c = self._conns.pop(conn, None)
        if c is not None:
            self.arms[c.arm].tcp_disconnect(c.peer, now)

    def _serve(self, conn: int, c: TcpConnection, now: float) -> None:
        arm = self.arms[c.arm]
        while c.held and not c.closing:
            not_before, payload = c.held[0]
            if not_before > now:
                return  # handle_timer serves it once the uplink has delivered what came first
            c.held.popleft()
            self._release(now)  # inputs that arrived first reach the firmware first
            c.out += frame(arm.tcp_payload(payload, now))
            if payload == REBOOT_REQUEST:
                self._close(conn, c, "the controller restarts: the driver must reconnect")

    def _serve_held(self, now: float) -> None:
        for conn, c in list(self._conns.items()):
            if c.held:
                self._serve(conn, c, now)

    def _close(self, conn: int, c: TcpConnection, reason: str) -> None:
        c.closing = True
        c.held.clear()
        self._events.append(CloseConnection(conn, reason))

    # --- lab ----------------------------------------------------------------------------------

    def arm_index(self, selector: int | str | None) -> int:
        if selector is None:
            return 0
        if isinstance(selector, int):
            if selector >= len(self.arms):
                raise ProtocolError(f"arm: index {selector} but {len(self.arms)} arm(s) served")
            return selector
        for arm in self.arms:
            if arm.ip == selector:
                return arm.index
        raise ProtocolError(
            f"arm: no arm at {selector!r}; served: {', '.join(a.ip for a in self.arms)}"
        )

    def status(self, request: StatusRequest, now: float) -> dict[str, Any]:
        indexes = range(len(self.arms)) if request.arm is None else [self.arm_index(request.arm)]
        timing = self.timing.summary(now)
        if request.reset_timing:
            self.timing.reset(now)
        return {
            "clock": self.config.clock,
            "now_s": now,
            "rate_hz": self.config.rate_hz,
            "reply_delay_us": 0.0 if self.virtual else self.config.reply_delay_us,
            "firmware": str(self.config.firmware),
            "timing": timing,
            "timing_reset": request.reset_timing,
            "arms": [self.arms[i].status() for i in indexes],
        }

    def lab_operation(self, request: Any, now: float) -> dict[str, Any]:
        """Every lab operation but status, advance and subscribe (which the shell needs)."""
        arm = self.arms[self.arm_index(getattr(request, "arm", None))]
        info = logging.INFO
        if isinstance(request, GetImpairmentRequest):
            return self.impairments(arm)
        if isinstance(request, SetImpairmentRequest):
            arm.set_impairment(request.spec, request.direction)
            spec = request.spec.to_dict()
            arm.log(info, "impairment", f"{request.direction} impairment now {spec}")
            return self.impairments(arm)
        if isinstance(request, ResetRequest):
            arm.reset(now)
            arm.log(info, "reset", "the arm was reset (faults cleared, firmware rebooted)")
            return {}
        if isinstance(request, PayloadRequest):
            plant = arm.firmware.plant
            if not isinstance(plant, MujocoPlant):
                raise ProtocolError("payload: the double-integrator plant has no payload")
            extras = PlantExtras(**{**plant.extras.__dict__, "payload_kg": request.kg})
            plant.rebuild(arm.firmware.config.desc, extras)
            arm.log(info, "payload", f"payload now {request.kg:.3f} kg")
            return {"payload_kg": request.kg}
        if isinstance(request, DisturbanceRequest):
            arm.firmware.plant.external[:] = request.efforts
            arm.log(info, "disturbance", f"external effort now {list(request.efforts)}")
            return {"disturbance": list(request.efforts)}
        if isinstance(request, FaultRequest):
            fw = arm.firmware
            fw.faults.apply(request, fw.temperature)
            fw.temperatures_changed()
            where = "every joint" if request.joint is None else f"joint {request.joint}"
            arm.log(info, "fault", f"{request.action} {request.kind} on {where} {request.params}")
            return {"faults": fw.faults.summary()}
        if isinstance(request, WatchdogRequest):
            fw = arm.firmware
            fw.settings = replace(
                fw.settings,
                watchdog_action=request.action,
                watchdog_timeout_s=request.timeout_ms / 1e3,
            )
            arm.log(info, "watchdog", f"watchdog {request.action} after {request.timeout_ms} ms")
            return {"watchdog": request.action, "timeout_ms": request.timeout_ms}
        raise ProtocolError(f"unhandled request {request!r}")  # pragma: no cover

    @staticmethod
    def impairments(arm: ArmCore) -> dict[str, Any]:
        return {"uplink": arm.uplink.spec.to_dict(), "downlink": arm.downlink.spec.to_dict()}

    def subscribe(self, rate_hz: float, topics: tuple[str, ...], arm: int | None, now: float):
        sub = Subscription(
            next(self._sub_ids), rate_hz, topics, arm, now, wakeups_seen=self.timing.wakeups
        )
        self.subscriptions.append(sub)
        refresh_recording(self.subscriptions, self.arms)
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        if sub in self.subscriptions:
            self.subscriptions.remove(sub)
            refresh_recording(self.subscriptions, self.arms)

    def log(self, level: int, event: str, message: str) -> None:
        self._events.append(Log(level, event, message))
