"""The asyncio shell: sockets, the clock, and the lab control plane around the sans-IO arms.

Everything that decides anything lives in `arm`, `firmware`, `plants` and `impairment`; this
module moves bytes between sockets and those cores and tells them what time it is.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import hmac
import itertools
import logging
import math
import socket
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from protocol.description import standard_wxai_v0
from protocol.errors import ProtocolError
from protocol.lab import (
    AdvanceRequest,
    DisturbanceRequest,
    FaultRequest,
    GetImpairmentRequest,
    LabStream,
    PayloadRequest,
    ResetRequest,
    SetImpairmentRequest,
    StatusRequest,
    SubscribeRequest,
    WatchdogRequest,
    error_reply,
    ok_reply,
    pack,
    parse_request,
)
from protocol.model import ArmDynamics, PlantExtras
from protocol.timerfd import TickTiming, TimerFd, monotonic
from protocol.wire import FrameDecoder, FrameTooLarge, JointCharacteristic, TcpCommand, frame

from .arm import Address, Arm, Datagram, make_links
from .config import ArmConfig, DaemonConfig
from .firmware import AMBIENT_C, Firmware, FirmwareSettings, UnitInertia
from .impairment import Scheduled
from .logs import RateLimitedLog
from .plants import NUM_JOINTS, DoubleIntegratorPlant, MujocoPlant
from .udp_endpoint import UdpEndpoint

log = logging.getLogger("emulator")
SLOW_FRAME_S = 10.0
"""A TCP frame that stays incomplete this long is a slow-loris: the connection is closed."""
BARRIER_TIMEOUT_S = 5.0
MAX_CATCH_UP = 5
"""Overdue ticks one wake-up may run; older ones are dropped (and counted)."""
READER_BATCH = 16
"""Datagrams one socket wake-up handles before the loop serves its timers again: a driver
that answers every reply at once keeps the socket non-empty, and reading it to empty would
starve the tick (the reader is level-triggered, so the rest is read on the next pass)."""
REBOOT_REQUEST = bytes([TcpCommand.REBOOT])
STICTION_MARGIN = 1.1
STICTION_FLOOR = (0.01, 0.01, 0.01, 0.01, 0.01, 0.01, 0.3)
ARM_DAMPING = (0.05, 0.05, 0.05, 0.02, 0.02, 0.02, 5.0)
"""Unmodelled viscous friction of the real joints (N·m·s/rad; N·s/m for the gripper)."""


def build_arm(cfg: ArmConfig, daemon: DaemonConfig, index: int) -> Arm:
    """One arm from its configuration: the plant, the firmware's model of it, the links."""
    boot = standard_wxai_v0(cfg.end_effector)
    settings = FirmwareSettings(
        rate_hz=daemon.rate_hz,
        firmware=daemon.firmware,
        watchdog_action=daemon.watchdog,
        watchdog_timeout_s=daemon.watchdog_ms / 1e3,
    )
    rng = np.random.default_rng(np.random.SeedSequence([daemon.seed, index, 1]))
    if cfg.plant == "double-integrator":
        # A unit inertia per joint: no gravity, no friction, effort is acceleration.
        neutral = JointCharacteristic(1.0, 0.01, 0.0, 0.0, 0.0, 0.0)
        boot = boot.__class__(
            **{**boot.__dict__, "joint_characteristics": (neutral,) * boot.num_joints}
        )
        plant: Any = DoubleIntegratorPlant()
        factory: Any = lambda _desc: UnitInertia()  # noqa: E731
    else:
        chars = boot.joint_characteristics
        extras = PlantExtras(
            payload_kg=cfg.payload_kg,
            # True dry friction a little above the calibrated term (calibration is never exact),
            # so that compensation never overshoots friction and a released joint settles.
            frictionloss=tuple(
                STICTION_MARGIN * max(c.friction_constant_term, 0.0) + STICTION_FLOOR[j]
                for j, c in enumerate(chars)
            ),
            # Bearings and gears damp a little more than the calibrated (zero) viscous term:
            # without it a perfectly friction-compensated joint would coast forever.
            damping=tuple(
                c.friction_viscous_coef + b for c, b in zip(chars, ARM_DAMPING, strict=True)
            ),
            armature=(0.02, 0.02, 0.02, 0.004, 0.004, 0.004, 20.0),
            timestep_s=1.0 / (2 * daemon.rate_hz),
        )
        plant = MujocoPlant(
            boot, extras, coulomb_coef=np.array([c.friction_coulomb_coef for c in chars])
        )
        factory = ArmDynamics
    firmware = Firmware(boot, plant, factory, settings, rng)
    uplink, downlink = make_links(daemon.seed, index, cfg.uplink, cfg.downlink)
    arm_log = RateLimitedLog(logging.getLogger("emulator.arm"), arm=cfg.ip)
    return Arm(cfg.ip, firmware, uplink, downlink, arm_log)


SUBSCRIBER_BUFFER = 1 << 20
"""Bytes a subscriber may leave unread before its samples are dropped (never the loop stalled)."""
SUBSCRIBER_SNDBUF = 256 << 10
"""The kernel send buffer of a subscribed connection, fixed (no autotuning to megabytes), so
what a subscriber that stops reading costs is bounded and its losses start soon."""
LAB_LINGER_S = 1.0
"""After a fatal lab stream error: how long the daemon reads and discards the peer's input so
its error reply is not destroyed by a reset (closing with unread input sends RST)."""
LAB_DISCARD_LIMIT = 4 << 20
"""... and how many bytes it discards at most (a flood is bounded)."""


class LoopTiming(TickTiming):
    """`TickTiming` whose counts and percentiles cover the same, resettable window.

    `ticks`/`missed`/`wakeups` count since the last `reset(now)` (or the start); the percentiles
    come from the last `window` wake-ups, whose own ticks and missed ticks are reported beside
    them (`window_ticks`, `window_missed`): until the window fills, both views are the same.

    Lateness is that of the last tick a wake-up ran (always under one period: the ones before
    it count as missed). `stall_ms_*` is how long the oldest tick a wake-up ran had waited,
    missed ticks included: a loop starved for 100 ms shows 100 ms there, not in `lateness`.
    """

    def __init__(self, window: int = 60_000, period_s: float = 0.002) -> None:
        super().__init__(window=window)
        self.period_s = period_s
        self.wakeups = 0
        self.since_s = 0.0
        self.skipped = 0
        self.missed_per_wake: deque[int] = deque()

    def record(self, lateness: float, missed: int) -> None:
        super().record(lateness, missed)
        self.wakeups += 1
        self.missed_per_wake.append(missed)
        if len(self.missed_per_wake) > self.window:
            self.missed_per_wake.popleft()

    def reset(self, now: float = 0.0) -> None:
        super().reset()
        self.missed_per_wake.clear()
        self.wakeups = 0
        self.skipped = 0
        self.since_s = now

    def recent(self, wakeups: int) -> tuple[list[float], list[int]]:
        """Lateness and missed ticks of the last `wakeups` wake-ups (as many as are kept)."""
        n = min(wakeups, len(self.lateness_s))
        late = list(itertools.islice(reversed(self.lateness_s), n))
        missed = list(itertools.islice(reversed(self.missed_per_wake), n))
        return late[::-1], missed[::-1]

    def summary(self, now: float | None = None) -> dict[str, Any]:
        out: dict[str, Any] = {
            "ticks": self.ticks,
            "missed": self.missed,
            "wakeups": self.wakeups,
            "skipped": self.skipped,
            "since_s": self.since_s,
            **_lateness_stats(list(self.lateness_s), list(self.missed_per_wake), self.period_s),
        }
        out["window_complete"] = out["samples"] == self.wakeups
        if now is not None:
            out["elapsed_s"] = now - self.since_s
        return out


def _lateness_stats(lateness_s: list[float], missed: list[int], period_s: float) -> dict[str, Any]:
    out: dict[str, Any] = {
        "samples": len(lateness_s),
        "window_ticks": len(missed) + sum(missed),
        "window_missed": sum(missed),
    }
    if lateness_s:
        ms = np.asarray(lateness_s) * 1e3
        out.update(
            lateness_ms_mean=float(ms.mean()),
            lateness_ms_p50=float(np.percentile(ms, 50)),
            lateness_ms_p99=float(np.percentile(ms, 99)),
            lateness_ms_max=float(ms.max()),
        )
        stall = ms + np.asarray(missed) * period_s * 1e3
        out.update(stall_ms_p99=float(np.percentile(stall, 99)), stall_ms_max=float(stall.max()))
    return out


@dataclass
class Subscription:
    """One lab connection's stream: `joints` and `ticks` at `rate_hz`, `datagrams` as they
    happen. Samples a subscriber does not read in time are dropped and counted."""

    writer: asyncio.StreamWriter
    rate_hz: float
    topics: tuple[str, ...]
    arm: int | None
    next_s: float = 0.0
    dropped: int = 0
    wakeups_seen: int = 0
    anchored: bool = False

    def send(self, message: dict[str, Any]) -> None:
        transport = self.writer.transport
        if transport.is_closing():
            return
        if transport.get_write_buffer_size() > SUBSCRIBER_BUFFER:
            self.dropped += 1  # a slow subscriber loses samples, never stalls the loop
            return
        self.writer.write(pack(message))

    def wants(self, topic: str, index: int) -> bool:
        return topic in self.topics and (self.arm is None or self.arm == index)


@dataclass
class Daemon:
    config: DaemonConfig
    arms: list[Arm] = field(default_factory=list)
    timing: LoopTiming = field(default_factory=LoopTiming)
    virtual_now: float = 0.0
    _tick_index: int = 0
    _udp: dict[str, UdpEndpoint] = field(default_factory=dict)
    _tcp_clients: set[asyncio.Task[None]] = field(default_factory=set)
    _servers: list[asyncio.AbstractServer] = field(default_factory=list)
    _subscriptions: list[Subscription] = field(default_factory=list)
    _arrivals: asyncio.Event = field(default_factory=asyncio.Event)
    _advance_lock: asyncio.Lock = field(default_factory=asyncio.Lock)
    _tick_timer: TimerFd | None = None
    _release_timer: TimerFd | None = None
    _armed_release: float | None = None
    _t0: float = 0.0
    _stopped: asyncio.Event = field(default_factory=asyncio.Event)
    _uplink_horizon: list[float] = field(default_factory=list)
    """Per arm: the latest release time its uplink has scheduled (see `_after_uplink`)."""
    lab_address: tuple[str, int] | None = None

    def __post_init__(self) -> None:
        self.arms = [build_arm(a, self.config, i) for i, a in enumerate(self.config.arms)]
        self._uplink_horizon = [-math.inf] * len(self.arms)
        for i, arm in enumerate(self.arms):
            arm.on_uplink = functools.partial(self._datagram_record, i)
        self.timing.period_s = self.period_s
        self.timing.reset(self.now())  # the first timing window starts with the daemon

    @property
    def virtual(self) -> bool:
        return self.config.clock == "virtual"

    @property
    def period_s(self) -> float:
        return 1.0 / self.config.rate_hz

    def now(self) -> float:
        return self.virtual_now if self.virtual else monotonic()

    # --- lifecycle -----------------------------------------------------------------------

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        for arm in self.arms:
            udp = UdpEndpoint(
                arm.ip,
                self.config.udp_port,
                functools.partial(self._datagram_in, arm),
                self.inputs_arrived,
            )
            udp.start(loop, READER_BATCH)
            self._udp[arm.ip] = udp
            server = await asyncio.start_server(
                functools.partial(self._serve_tcp, arm), arm.ip, self.config.tcp_port
            )
            self._servers.append(server)
        if self.config.lab_enabled:
            lab = await asyncio.start_server(
                self._serve_lab, self.config.lab_host, self.config.lab_port
            )
            self._servers.append(lab)
            self.lab_address = lab.sockets[0].getsockname()[:2]
        if not self.virtual:
            self._start_realtime(loop)
        log.info(
            "serving %d arm(s) on %s, lab %s, %s clock at %g Hz, firmware %s",
            len(self.arms),
            ", ".join(a.ip for a in self.arms),
            f"on {self.lab_address[0]}:{self.lab_address[1]}" if self.lab_address else "off",
            self.config.clock,
            self.config.rate_hz,
            self.config.firmware,
            extra={"event": "start"},
        )

    def _start_realtime(self, loop: asyncio.AbstractEventLoop) -> None:
        self._tick_timer = TimerFd()
        self._release_timer = TimerFd()
        self._t0 = monotonic() + 0.01
        self._tick_timer.arm(self._t0, self.period_s)
        loop.add_reader(self._tick_timer.fd, self._on_tick_timer)
        loop.add_reader(self._release_timer.fd, self._on_release_timer)

    async def stop(self) -> None:
        loop = asyncio.get_running_loop()
        for timer in (self._tick_timer, self._release_timer):
            if timer is not None:
                loop.remove_reader(timer.fd)
                timer.close()
        self._tick_timer = self._release_timer = None
        for server in self._servers:
            server.close()
        for sub in self._subscriptions:
            sub.writer.close()
        for task in list(self._tcp_clients):
            task.cancel()
        if self._tcp_clients:
            await asyncio.wait(self._tcp_clients, timeout=0.5)
        for udp in self._udp.values():
            udp.close()
        self._udp.clear()
        for server in self._servers:
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(server.wait_closed(), 0.5)
        self._stopped.set()

    # --- time ----------------------------------------------------------------------------

    def _on_tick_timer(self) -> None:
        assert self._tick_timer is not None
        expirations = self._tick_timer.expirations()
        if expirations == 0:
            return
        wake = monotonic()
        # A starved loop catches up a few ticks at a time and drops the rest: running every
        # overdue tick back to back makes each wake-up later than the last (a spiral in which
        # sockets and signals go unserved). Dropped ticks are missed ticks; the plant loses
        # that time, as a stalled firmware would.
        skipped = max(0, expirations - MAX_CATCH_UP)
        self._tick_index += skipped
        self.timing.skipped += skipped
        run = expirations - skipped
        for k in range(run):
            self._tick_index += 1
            nominal = self._t0 + (self._tick_index - 1) * self.period_s
            self._run_tick(nominal)
            if k == run - 1:
                self.timing.record(wake - nominal, expirations - 1)
        self._rearm_release()

    def _on_release_timer(self) -> None:
        assert self._release_timer is not None
        if self._release_timer.expirations():
            self._armed_release = None  # it fired: a one-shot timer is disarmed now
            now = monotonic()
            for arm in self.arms:
                self.send(arm, arm.process(now))
            self._rearm_release()

    def _rearm_release(self) -> None:
        """Precise delivery of delayed datagrams, rather than at the next 2 ms tick."""
        if self._release_timer is None:
            return
        times = [t for t in (arm.next_release() for arm in self.arms) if t is not None]
        deadline = min(times) if times else None
        if deadline == self._armed_release:
            return  # a timerfd_settime per datagram is measurable; skip the unchanged ones
        self._armed_release = deadline
        if deadline is not None:
            self._release_timer.arm(deadline)
        else:
            self._release_timer.disarm()

    def _run_tick(self, t: float) -> None:
        for arm in self.arms:
            self.send(arm, arm.process(t))
            arm.tick(t)
        if self._subscriptions:
            self._stream(t)

    def run_until(self, target: float) -> None:
        """Virtual clock: every tick and release up to `target` (ticks at `target` wait)."""
        eps = 1e-9
        while True:
            t_tick = self._tick_index * self.period_s
            releases = [t for t in (a.next_release() for a in self.arms) if t is not None]
            t_release = min(releases) if releases else math.inf
            if t_tick < target - eps and t_tick <= t_release + eps:
                self.virtual_now = max(self.virtual_now, t_tick)
                self._run_tick(t_tick)
                self._tick_index += 1
                self.timing.record(0.0, 0)
            elif t_release <= target + eps:
                self.virtual_now = max(self.virtual_now, t_release)
                for arm in self.arms:
                    self.send(arm, arm.process(self.virtual_now))
            else:
                break
        self.virtual_now = target
        for arm in self.arms:
            self.send(arm, arm.process(target))

    def send(self, arm: Arm, datagrams: list[Datagram]) -> None:
        udp = self._udp.get(arm.ip)
        if udp is None:
            return
        for data, address in datagrams:
            udp.sendto(data, address)

    def _datagram_in(self, arm: Arm, data: bytes, source: Address) -> None:
        self.send(arm, arm.udp_datagram(data, source, self.now()))

    def inputs_arrived(self) -> None:
        self._arrivals.set()
        if not self.virtual:
            self._rearm_release()

    # --- TCP configuration channel -------------------------------------------------------

    async def _serve_tcp(
        self, arm: Arm, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> None:
        peer = writer.get_extra_info("peername")
        peer = (str(peer[0]), int(peer[1]))
        if not arm.tcp_connect(peer, self.now()):
            writer.close()
            return
        task = asyncio.current_task()
        if task is not None:
            self._tcp_clients.add(task)
        decoder = FrameDecoder()
        frame_started: float | None = None
        udp = self._udp.get(arm.ip)
        try:
            while True:
                if not decoder.pending:
                    frame_started = None
                elif frame_started is None:
                    frame_started = monotonic()
                # The bound is on the frame, not on each read: a trickle cannot hold it open.
                timeout = (
                    None
                    if frame_started is None
                    else max(0.0, SLOW_FRAME_S - (monotonic() - frame_started))
                )
                try:
                    chunk = await asyncio.wait_for(reader.read(4096), timeout)
                except TimeoutError:
                    arm.log.warning(
                        "tcp_slow",
                        "closed %s:%d: a frame stayed incomplete %.0f s",
                        *peer,
                        SLOW_FRAME_S,
                    )
                    break
                if not chunk:
                    break
                try:
                    payloads = list(decoder.feed(chunk))
                except FrameTooLarge as exc:
                    arm.counters.tcp_malformed += 1
                    arm.log.warning("tcp_oversized", "closed %s:%d: %s", peer[0], peer[1], exc)
                    break
                reboot = False
                for payload in payloads:
                    if udp is not None:
                        udp.drain()  # inputs that arrived first are handled first
                    await self._after_uplink(arm)  # ... even when the uplink delays them
                    writer.write(frame(arm.tcp_payload(payload, self.now())))
                    if udp is not None:
                        udp.follow(arm.endpoint)  # a handshake names the driver's endpoint
                    reboot = reboot or payload == REBOOT_REQUEST
                await writer.drain()
                if reboot:
                    break  # the controller restarts: the driver must reconnect
        except (ConnectionError, OSError) as exc:
            arm.log.info("tcp_lost", "connection %s:%d lost: %s", peer[0], peer[1], exc)
        except asyncio.CancelledError:
            pass  # the daemon is stopping
        finally:
            arm.tcp_disconnect(peer, self.now())
            if udp is not None:
                udp.follow(arm.endpoint)
            writer.close()
            if task is not None:
                self._tcp_clients.discard(task)

    # --- lab control plane ----------------------------------------------------------------

    async def _serve_lab(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """One lab connection: msgpack requests in, replies (and subscription samples) out.

        A request that parses but cannot be carried out gets an error reply and the connection
        stays; bytes that are not msgpack, or a message over the size bound, get an error reply
        and then the connection is closed (a msgpack stream cannot be resynchronised).
        """
        stream = LabStream()
        try:
            while chunk := await reader.read(65536):
                try:
                    for message in stream.feed(chunk):  # those before a bad byte are answered
                        writer.write(pack(await self.lab_request(message, writer)))
                except ProtocolError as exc:
                    writer.write(pack(error_reply(str(exc))))
                    await writer.drain()
                    await _linger(reader, writer)
                    break
                await writer.drain()
        except (ConnectionError, OSError):
            pass
        finally:
            self._subscriptions = [s for s in self._subscriptions if s.writer is not writer]
            writer.close()

    def _arm_index(self, selector: int | str | None) -> int:
        if selector is None:
            return 0
        if isinstance(selector, int):
            if selector >= len(self.arms):
                raise ProtocolError(f"arm: index {selector} but {len(self.arms)} arm(s) served")
            return selector
        for i, arm in enumerate(self.arms):
            if arm.ip == selector:
                return i
        raise ProtocolError(
            f"arm: no arm at {selector!r}; served: {', '.join(a.ip for a in self.arms)}"
        )

    def _token_ok(self, message: Any) -> bool:
        expected = self.config.lab_token
        if expected is None:
            return True
        token = message.get("token") if isinstance(message, dict) else None
        return isinstance(token, str) and hmac.compare_digest(token.encode(), expected.encode())

    async def lab_request(
        self, message: Any, writer: asyncio.StreamWriter | None = None
    ) -> dict[str, Any]:
        """Answer one lab message; no exception escapes (the reply says what went wrong)."""
        request_id = message.get("id") if isinstance(message, dict) else None
        if not self._token_ok(message):
            return error_reply("token: missing or wrong lab token", request_id)
        try:
            request = parse_request(message)
            return ok_reply(request_id, **(await self._dispatch(request, writer)))
        except ProtocolError as exc:
            return error_reply(str(exc), request_id)
        except Exception as exc:  # a bug must not take the daemon down; say what it was
            log.exception("lab request failed", extra={"event": "lab_bug"})
            return error_reply(f"internal error: {type(exc).__name__}: {exc}", request_id)

    def arm_status(self, index: int) -> dict[str, Any]:
        """One arm's status, with what only the shell knows (its socket's send failures)."""
        arm = self.arms[index]
        status = arm.status()
        udp = self._udp.get(arm.ip)
        status["index"] = index
        status["datagrams"]["send_failed"] = udp.send_dropped if udp is not None else 0
        return status

    async def _dispatch(self, request: Any, writer: asyncio.StreamWriter | None) -> dict[str, Any]:
        if isinstance(request, StatusRequest):
            indexes = (
                range(len(self.arms)) if request.arm is None else [self._arm_index(request.arm)]
            )
            now = self.now()
            timing = self.timing.summary(now)
            if request.reset_timing:
                self.timing.reset(now)
            return {
                "clock": self.config.clock,
                "now_s": now,
                "rate_hz": self.config.rate_hz,
                "firmware": str(self.config.firmware),
                "timing": timing,
                "timing_reset": request.reset_timing,
                "subscriptions": [
                    {
                        "topics": list(sub.topics),
                        "rate_hz": sub.rate_hz,
                        "arm": sub.arm,
                        "dropped": sub.dropped,
                    }
                    for sub in self._subscriptions
                ],
                "arms": [self.arm_status(i) for i in indexes],
            }
        arm = self.arms[self._arm_index(getattr(request, "arm", None))]
        if isinstance(request, GetImpairmentRequest):
            return _impairments(arm)
        if isinstance(request, SetImpairmentRequest):
            arm.set_impairment(request.spec, request.direction)
            arm.log.info(
                "impairment", "%s impairment now %s", request.direction, request.spec.to_dict()
            )
            return _impairments(arm)
        if isinstance(request, ResetRequest):
            arm.reset(self.now())
            self._uplink_horizon[self.arms.index(arm)] = -math.inf  # nothing is in flight
            arm.log.info("reset", "the arm was reset (faults cleared, firmware rebooted)")
            return {}
        if isinstance(request, AdvanceRequest):
            return await self._advance(request, arm)
        if isinstance(request, PayloadRequest):
            plant = arm.firmware.plant
            if not isinstance(plant, MujocoPlant):
                raise ProtocolError("payload: the double-integrator plant has no payload")
            plant.rebuild(arm.firmware.config.desc, _with_payload(plant.extras, request.kg))
            arm.log.info("payload", "payload now %.3f kg", request.kg)
            return {"payload_kg": request.kg}
        if isinstance(request, DisturbanceRequest):
            arm.firmware.plant.external[:] = request.efforts
            arm.log.info("disturbance", "external effort now %s", list(request.efforts))
            return {"disturbance": list(request.efforts)}
        if isinstance(request, FaultRequest):
            return _apply_fault(arm, request)
        if isinstance(request, WatchdogRequest):
            fw = arm.firmware
            fw.settings = replace(
                fw.settings,
                watchdog_action=request.action,
                watchdog_timeout_s=request.timeout_ms / 1e3,
            )
            arm.log.info("watchdog", "watchdog %s after %g ms", request.action, request.timeout_ms)
            return {"watchdog": request.action, "timeout_ms": request.timeout_ms}
        if isinstance(request, SubscribeRequest):
            if writer is None:
                raise ProtocolError("subscribe: needs a connection to stream on")
            index = None if request.arm is None else self._arm_index(request.arm)
            sock = writer.get_extra_info("socket")
            if sock is not None:
                with contextlib.suppress(OSError):
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SUBSCRIBER_SNDBUF)
            self._subscriptions.append(
                Subscription(
                    writer,
                    request.rate_hz,
                    request.topics,
                    index,
                    self.now(),
                    wakeups_seen=self.timing.wakeups,
                )
            )
            return {"subscribed": list(request.topics), "rate_hz": request.rate_hz}
        raise ProtocolError(f"unhandled request {request!r}")  # pragma: no cover

    async def _advance(self, request: AdvanceRequest, arm: Arm) -> dict[str, Any]:
        if not self.virtual:
            raise ProtocolError("advance: the daemon runs the realtime clock (--clock virtual)")
        async with self._advance_lock:
            if request.expect_inputs is not None:
                deadline = asyncio.get_running_loop().time() + BARRIER_TIMEOUT_S
                while arm.counters.udp_from_endpoint < request.expect_inputs:
                    self._arrivals.clear()
                    remaining = deadline - asyncio.get_running_loop().time()
                    if remaining <= 0:
                        raise ProtocolError(
                            f"advance: expected {request.expect_inputs} real-time datagrams, "
                            f"received {arm.counters.udp_from_endpoint} from the driver's "
                            f"endpoint within {BARRIER_TIMEOUT_S:.0f} s"
                        )
                    with contextlib.suppress(asyncio.TimeoutError):
                        await asyncio.wait_for(self._arrivals.wait(), remaining)
            self.run_until(self.virtual_now + request.dt_s)
        return {"now_s": self.virtual_now, "ticks": self._tick_index}

    # --- ground truth stream --------------------------------------------------------------

    def _stream(self, t: float) -> None:
        """After each tick: the samples of every subscription whose period has come."""
        timing = self.timing
        for sub in self._subscriptions:
            if t + 1e-9 < sub.next_s:
                continue
            # The first sample anchors the schedule; then the rate holds on average.
            sub.next_s = (
                max(sub.next_s + 1.0 / sub.rate_hz, t) if sub.anchored else t + 1.0 / sub.rate_hz
            )
            sub.anchored = True
            if "ticks" in sub.topics:
                new = timing.wakeups - sub.wakeups_seen
                new = timing.wakeups if new < 0 else new  # the timing was reset meanwhile
                sub.wakeups_seen = timing.wakeups
                stats = _lateness_stats(*timing.recent(new), timing.period_s)
                sub.send(
                    {
                        "type": "ticks",
                        "t": t,
                        "wakeups": stats.pop("samples"),
                        "ticks": stats.pop("window_ticks"),
                        "missed": stats.pop("window_missed"),
                        **stats,
                        "dropped": sub.dropped,
                    }
                )
            if "joints" not in sub.topics:
                continue
            lateness = timing.lateness_s[-1] if timing.lateness_s else 0.0
            for i, arm in enumerate(self.arms):
                if sub.wants("joints", i):
                    sub.send(
                        {
                            "type": "joints",
                            "arm": i,
                            "t": t,
                            "lateness_s": lateness,
                            "dropped": sub.dropped,
                            **arm.ground_truth(),
                        }
                    )

    async def _after_uplink(self, arm: Arm) -> None:
        """Realtime: hold a configuration request until every real-time datagram that reached
        the arm before it has left the uplink, so an impaired uplink cannot let a mode change
        overtake the inputs the driver sent before it (on a real delayed network the TCP
        segment would wait behind them). The TCP channel itself is not impaired.

        The virtual clock does not wait: time passes only on `advance`, so waiting here would
        deadlock a lockstep client; there, inputs still in flight meet the new configuration.
        """
        target = self._uplink_horizon[self.arms.index(arm)]
        if self.virtual or target <= monotonic():
            return
        await asyncio.sleep(max(0.0, target - monotonic()))
        while monotonic() < target:  # asyncio may wake a little early
            await asyncio.sleep(0)
        self.send(arm, arm.process(monotonic()))

    def _datagram_record(self, index: int, entry: Scheduled[Datagram]) -> None:
        """One uplink datagram's schedule, as the link drew it (before it reaches firmware).

        `seq` is the datagram's number on entering the link (1, 2, …; a duplicate repeats
        it), so a lost datagram is a gap in `seq`: loss is countable from the stream alone.
        """
        if entry.release_s > self._uplink_horizon[index]:
            self._uplink_horizon[index] = entry.release_s
        if not self._subscriptions:
            return  # the per-datagram fast path
        subs = [s for s in self._subscriptions if s.wants("datagrams", index)]
        if not subs:
            return
        record = {
            "type": "datagram",
            "arm": index,
            "direction": "uplink",
            "seq": self.arms[index].uplink.counters.submitted,
            "sent_s": entry.sent_s,
            "release_s": entry.release_s,
            "delay_s": entry.release_s - entry.sent_s,
            "duplicate": entry.duplicate,
        }
        for sub in subs:
            sub.send(record)

    async def wait_stopped(self) -> None:
        await self._stopped.wait()


async def _linger(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    """Half-close, then read and discard (bounded in time and bytes) until the peer closes."""
    with contextlib.suppress(OSError, RuntimeError):
        if writer.can_write_eof():
            writer.write_eof()
    discarded = 0
    with contextlib.suppress(TimeoutError, ConnectionError, OSError):
        async with asyncio.timeout(LAB_LINGER_S):
            while discarded < LAB_DISCARD_LIMIT and (chunk := await reader.read(65536)):
                discarded += len(chunk)


def _impairments(arm: Arm) -> dict[str, Any]:
    return {"uplink": arm.uplink.spec.to_dict(), "downlink": arm.downlink.spec.to_dict()}


def _with_payload(extras: PlantExtras, kg: float) -> PlantExtras:
    return PlantExtras(**{**extras.__dict__, "payload_kg": kg})


FAULT_PARAMS: dict[str, dict[str, tuple[float, float, float]]] = {
    "free_spin": {},
    "stuck": {},
    "overheat": {"rate": (1.0, 0.0, 1000.0)},
    "encoder_noise": {"std": (0.001, 0.0, 10.0)},
    "encoder_bias": {"bias": (0.01, -10.0, 10.0)},
}
"""Per fault kind, its parameters when injected: (default, min, max).

overheat `rate`: the initial climb of the rotor temperature in °C/s (towards ambient + 120 ×
rate, time constant 120 s); encoder_noise `std` and encoder_bias `bias` in rad (m for the
gripper), added to the measured position the firmware controls on and reports.
"""
CLEAR_PARAMS = {"cool": (0.0, 0.0, 1.0)}
"""Clearing overheat with `cool: 1` also returns the joint's temperatures to ambient (a motor
left to cool); otherwise it cools on its own time constants (minutes)."""


def _fault_params(request: FaultRequest, kind: str) -> dict[str, float]:
    allowed = FAULT_PARAMS[kind] if request.action == "inject" else CLEAR_PARAMS
    unknown = set(request.params) - set(allowed)
    if unknown and request.kind != "all":
        raise ProtocolError(
            f"fault {request.action} {kind}: unknown params {sorted(unknown)}; "
            f"known: {sorted(allowed) or 'none'}"
        )
    out = {}
    for name, (default, lo, hi) in allowed.items():
        value = request.params.get(name, default)
        if not lo <= value <= hi:
            raise ProtocolError(f"fault {kind}: {name} {value!r} is outside [{lo}, {hi}]")
        out[name] = value
    return out


def _apply_fault(arm: Arm, request: FaultRequest) -> dict[str, Any]:
    """Inject or clear a fault; the reply (and `status`) shows every fault in force.

    Only the fault's physics changes here: the error state it makes the firmware latch
    (joint_disabled_unexpectedly for free_spin, joint_overheated once hot) stays until the
    driver clears it, as on the real controller.
    """
    fw = arm.firmware
    faults = fw.faults
    joint = request.joint
    if request.action == "inject" and joint is None:
        raise ProtocolError(f"fault {request.kind}: needs a joint")
    if joint is not None and joint >= NUM_JOINTS:
        raise ProtocolError(f"fault: joint {joint} but the arm has {NUM_JOINTS}")
    kinds = tuple(FAULT_PARAMS) if request.kind == "all" else (request.kind,)
    inject = request.action == "inject"
    joints = range(NUM_JOINTS) if joint is None else [joint]
    for kind in kinds:
        params = _fault_params(request, kind)
        for j in joints:
            if kind == "free_spin":
                (faults.free_spin.add if inject else faults.free_spin.discard)(j)
            elif kind == "stuck":
                (faults.stuck.add if inject else faults.stuck.discard)(j)
            elif kind == "overheat":
                faults.heat_w[j] = params["rate"] if inject else 0.0
                if not inject and params["cool"]:
                    fw.temperature[:, j] = AMBIENT_C
            elif kind == "encoder_noise":
                faults.encoder_noise_std[j] = params["std"] if inject else 0.0
            elif kind == "encoder_bias":
                faults.encoder_bias[j] = params["bias"] if inject else 0.0
    arm.log.info(
        "fault",
        "%s %s on %s %s",
        request.action,
        request.kind,
        "every joint" if joint is None else f"joint {joint}",
        request.params or "",
    )
    return {"faults": arm.status()["faults"]}
