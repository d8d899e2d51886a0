"""One emulated arm: firmware + plant + its two impaired network directions, sans-IO.

The station hands it bytes with the time they arrived; the arm decides what reaches the
firmware, when, and from whom, and puts what leaves into the station's outbox. Telemetry
counters live here because only here are both the wire and the firmware visible.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import asdict, dataclass, field
from typing import Any

from protocol.errors import ProtocolError
from protocol.lab import ImpairmentSpec
from protocol.wire import (
    ConfigurationAddress,
    ErrorState,
    HandshakeReply,
    HandshakeRequest,
    IPMethod,
    Mode,
    OutputRequest,
    RebootRequest,
    SetConfigurationRequest,
    StatusReply,
    UnknownConfigurationAddress,
    UnknownMode,
    UnknownUdpCommand,
    decode_tcp_request,
    decode_udp_request,
    encode_tcp_reply,
)

from . import configuration_channel
from .events import AddressChanged, EndpointChanged, Event, Log
from .firmware import Firmware
from .impairment import ImpairedLink, Scheduled

Address = tuple[str, int]
Datagram = tuple[bytes, Address]
Outbox = list[tuple[int, bytes, Address]]
"""(arm index, datagram, destination): what the shell sends."""


@dataclass
class ArmCounters:
    udp_received: int = 0
    udp_from_endpoint: int = 0
    """What the lockstep barrier counts: a stranger's datagrams must not release it."""
    udp_sent: int = 0
    udp_foreign: int = 0
    """Datagrams from an endpoint other than the handshake's: dropped, never seen by firmware."""
    udp_malformed: int = 0
    tcp_requests: int = 0
    tcp_malformed: int = 0
    tcp_refused: int = 0
    handshakes: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


@dataclass
class ArmCore:
    index: int
    ip: str
    firmware: Firmware
    uplink: ImpairedLink[Datagram]
    downlink: ImpairedLink[Datagram]
    events: deque[Event]
    """The station's event queue (the shell reads it with `next_event`)."""
    counters: ArmCounters = field(default_factory=ArmCounters)
    endpoint: Address | None = None
    tcp_peer: Address | None = None
    boot_ip: str = ""
    """The address the arm was started on: what a factory reset returns it to."""
    taken: set[str] = field(default_factory=set)
    """Every address the daemon's arms hold (shared): two arms may never share one."""
    adopt_source: bool = False
    """Behind NAT (`--udp-endpoint source`): the datagrams' source is not the handshake's, so
    the first datagram from the TCP peer's host after a handshake becomes the endpoint."""
    _adopt_host: str | None = field(default=None, init=False)
    """The host whose next datagram is adopted (set by a handshake when `adopt_source`)."""
    uplink_records: list[tuple[int, Scheduled[Datagram]]] | None = None
    """Set while someone subscribed to `datagrams`: (seq, passage) of each uplink datagram."""
    reply_delay_s: float = 0.0
    """How long a datagram that reached the controller waits for the firmware's next poll of
    its socket (0 in virtual time; see `emulator.settings.REPLY_DELAY_US`)."""
    _polls: deque[tuple[float, bytes, Address]] = field(default_factory=deque, init=False)
    """Datagrams waiting for that poll: (when the firmware reads it, datagram, source). The
    datagram waits rather than its reply so that the loop sleeps between the two, whatever a
    reply costs to compute: the sender runs meanwhile."""

    def __post_init__(self) -> None:
        self.boot_ip = self.boot_ip or self.ip

    def log(self, level: int, event: str, message: str) -> None:
        self.events.append(Log(level, event, message, self.ip))

    @property
    def links_idle(self) -> bool:
        """Both directions clean with nothing in flight: a datagram may skip the links."""
        return self.uplink.idle and self.downlink.idle

    @property
    def quiet(self) -> bool:
        """Nothing in flight and nothing waiting for the firmware: `release` would do nothing."""
        return not self._polls and self.links_idle

    @property
    def horizon(self) -> float:
        """When the firmware will have read every datagram that has arrived so far: a
        configuration request that came after them waits for it."""
        last = self.uplink.horizon + self.reply_delay_s
        return max(last, self._polls[-1][0]) if self._polls else last

    # --- UDP ------------------------------------------------------------------------------

    def receive_datagram(self, data: bytes, source: Address, now: float, out: Outbox) -> None:
        """A datagram arrived at the arm's port at `now`; what it causes goes to `out`."""
        counters = self.counters
        counters.udp_received += 1
        if source != self.endpoint:
            if source[0] == self._adopt_host:
                self._adopt_host = None
                self._set_endpoint(source)
                self.log(logging.INFO, "udp_adopted", f"real-time endpoint {source} (NAT)")
            else:
                # Dropped before the link: a stranger is not on the driver's path, so he
                # neither queues behind its delay nor draws from its loss and jitter streams.
                self._foreign(source)
                return
        counters.udp_from_endpoint += 1
        if self.links_idle and self.uplink_records is None:
            # Clean both ways with nothing in flight: the links would hand it straight on.
            self.uplink.counters.passed_through()
            if self.reply_delay_s:
                self._polls.append((now + self.reply_delay_s, data, source))
                return
            self.firmware.publish(now)
            self._read(data, source, now, out)
            return
        for entry in self.uplink.submit((data, source), now):
            if self.uplink_records is not None:
                self.uplink_records.append((self.uplink.counters.submitted, entry))
        self.release(now, out)

    def release(self, now: float, out: Outbox) -> None:
        """Deliver what the uplink releases by `now`; send what the downlink releases."""
        fw = self.firmware
        fw.publish(now)
        for entry in self.uplink.due(now):
            data, source = entry.packet
            if self.reply_delay_s:
                self._polls.append((entry.release_s + self.reply_delay_s, data, source))
            elif source != self.endpoint:  # a new handshake while it was on the link
                self._foreign(source)
            else:
                self.downlink.submit((self.answer(data, entry.release_s), source), entry.release_s)
        polls = self._polls
        while polls and polls[0][0] <= now:
            read_s, data, source = polls.popleft()
            self._read(data, source, read_s, out)
        for entry in self.downlink.due(now):
            data, destination = entry.packet
            out.append((self.index, data, destination))
            self.counters.udp_sent += 1

    def _read(self, data: bytes, source: Address, at: float, out: Outbox) -> None:
        """The firmware reads a datagram that reached it at `at` (straight off a clean path,
        or after waiting for its poll) and answers: on a clean, idle downlink the reply
        leaves now, else it enters the downlink."""
        if source != self.endpoint:  # a new handshake while it waited
            self._foreign(source)
        elif self.downlink.idle:
            self.downlink.counters.passed_through()
            out.append((self.index, self.answer(data, at), source))
            self.counters.udp_sent += 1
        else:
            self.downlink.submit((self.answer(data, at), source), at)

    def next_release(self) -> float | None:
        """The earliest of the links' next releases and the next poll (None: none pending)."""
        due = None
        polled = self._polls[0][0] if self._polls else None
        for t in (self.uplink.next_release(), self.downlink.next_release(), polled):
            if t is not None and (due is None or t < due):
                due = t
        return due

    def answer(self, data: bytes, now: float) -> bytes:
        """The firmware's reply to one datagram (every datagram is answered)."""
        fw = self.firmware
        reply = fw.receive_udp(data, now)
        if reply is not None:
            return reply
        try:
            request = decode_udp_request(data)
        except UnknownMode as exc:
            self._malformed("udp_mode", str(exc))
            message = f"Invalid mode {exc.value} received for joint {exc.joint}"
            return fw.reject_udp(ErrorState.INVALID_MODE, message)
        except UnknownUdpCommand as exc:
            self._malformed("udp_command", str(exc))
            message = f"Invalid robot command indicator {exc.value} received"
            return fw.reject_udp(ErrorState.INVALID_ROBOT_COMMAND, message)
        except ProtocolError as exc:
            # A truncated or oversized input is not a command at all: answer, change nothing.
            self._malformed("udp_malformed", str(exc))
            fw.last_input_s = now
            return fw.reply()
        return fw.handle_udp(None if isinstance(request, OutputRequest) else request, now)

    def _malformed(self, event: str, message: str) -> None:
        self.counters.udp_malformed += 1
        self.log(logging.WARNING, event, message)

    def _foreign(self, source: Address) -> None:
        self.counters.udp_foreign += 1
        self.log(
            logging.WARNING,
            "udp_foreign",
            f"dropped a datagram from {source[0]}:{source[1]} (handshake names {self.endpoint})",
        )

    # --- TCP ------------------------------------------------------------------------------

    def tcp_connect(self, peer: Address) -> bool:
        """The controller accepts one driver at a time."""
        if self.tcp_peer is not None:
            self.counters.tcp_refused += 1
            self.log(logging.WARNING, "tcp_refused", f"refused a second TCP client {peer}")
            return False
        self.tcp_peer = peer
        return True

    def tcp_disconnect(self, peer: Address, now: float) -> None:
        if self.tcp_peer != peer:
            return
        self.tcp_peer = None
        self._adopt_host = None
        self._set_endpoint(None)
        self.firmware.connection_lost(now)

    def _set_endpoint(self, endpoint: Address | None) -> None:
        if endpoint != self.endpoint:
            self.endpoint = endpoint
            self.events.append(EndpointChanged(self.index, endpoint))

    def tcp_payload(self, payload: bytes, now: float) -> bytes:
        """One request payload in, one reply payload out (every request is answered)."""
        self.counters.tcp_requests += 1
        fw = self.firmware
        try:
            request = decode_tcp_request(payload)
        except UnknownConfigurationAddress as exc:
            self.counters.tcp_malformed += 1
            self.log(logging.WARNING, "tcp_address", str(exc))
            return encode_tcp_reply(configuration_channel.bad_address(fw, exc.value))
        except ProtocolError as exc:
            self.counters.tcp_malformed += 1
            self.log(logging.WARNING, "tcp_malformed", str(exc))
            return encode_tcp_reply(StatusReply(fw.error_state))
        if isinstance(request, HandshakeRequest):
            self.counters.handshakes += 1
            self._set_endpoint((str(request.client_ip), request.udp_port))
            if self.adopt_source and self.tcp_peer is not None:
                self._adopt_host = self.tcp_peer[0]
            fw.handshake(now)
            self.log(logging.INFO, "handshake", f"driver real-time endpoint {self.endpoint}")
            hello = HandshakeReply(fw.error_state, fw.settings.model, fw.settings.firmware)
            return encode_tcp_reply(hello)
        if (
            isinstance(request, SetConfigurationRequest)
            and request.address == ConfigurationAddress.MANUAL_IP
            and str(request.value) in self.taken - {self.ip}
        ):
            fw.stats.rejected_configurations += 1
            fw.record(f"configuration manual_ip refused: {request.value} is another arm's")
            self.log(logging.WARNING, "manual_ip", f"refused {request.value}: another arm's")
            return encode_tcp_reply(StatusReply(fw.error_state))
        try:
            reply = encode_tcp_reply(configuration_channel.handle_tcp(fw, request, now))
        except Exception as exc:  # a bug must not end the driver's session; say what it was
            self.log(logging.ERROR, "tcp_bug", f"request {request!r} failed: {exc!r}")
            return encode_tcp_reply(StatusReply(fw.error_state))
        if isinstance(request, RebootRequest):
            self._after_reboot()
        return reply

    def _after_reboot(self) -> None:
        """The network settings apply at boot: a manual IP other than the current address
        moves the arm (DHCP keeps the address it has: there is no DHCP server to ask)."""
        config = self.firmware.config
        if config.ip_method != IPMethod.MANUAL:
            return
        wanted = str(config.manual_ip)
        if wanted != self.ip and wanted not in self.taken:
            self.events.append(AddressChanged(self.index, self.ip, wanted))

    def moved(self, ip: str) -> None:
        """The shell serves the arm at `ip` now."""
        self.taken.discard(self.ip)
        self.taken.add(ip)
        self.log(logging.INFO, "address", f"now at {ip} (was {self.ip})")
        self.ip = ip

    # --- lab --------------------------------------------------------------------------------

    def set_impairment(self, spec: ImpairmentSpec, direction: str) -> None:
        if direction in ("uplink", "both"):
            self.uplink.set_spec(spec)
        if direction in ("downlink", "both"):
            self.downlink.set_spec(spec)

    def reset(self, now: float) -> None:
        self.uplink.clear()
        self.downlink.clear()
        self._polls.clear()
        self.firmware.reset(now)

    def status(self) -> dict[str, Any]:
        """What the lab's `status` shows of this arm.

        `datagrams` sums both directions: `in` reached the daemon's socket, `out` left it,
        `dropped` were lost on a link (or discarded in flight by a reset), `delayed` were held
        back by it, `duplicated` were copied by it, `rejected` are wire-level refusals (from
        an endpoint other than the handshake's, or undecodable). The firmware's own refusals
        of decoded inputs (mode mismatch, non-finite values) are `firmware.rejected_inputs`.
        """
        fw = self.firmware
        q, qd = fw.measured()
        up, down = self.uplink.counters, self.downlink.counters
        c = self.counters
        return {
            "index": self.index,
            "ip": self.ip,
            "plant": fw.plant.kind,
            "modes": [m.name.lower() for m in fw.config.modes],
            "effective_modes": [Mode(int(m)).name.lower() for m in fw.effective_modes()],
            "error_state": fw.error_state.name.lower(),
            "error_information": fw.error_information(),
            "endpoint": list(self.endpoint) if self.endpoint else None,
            "tcp_peer": list(self.tcp_peer) if self.tcp_peer else None,
            "positions": [float(x) for x in q],
            "velocities": [float(x) for x in qd],
            "firmware": asdict(fw.stats),
            "watchdog": {
                "action": fw.settings.watchdog_action,
                "timeout_ms": fw.settings.watchdog_timeout_s * 1e3,
            },
            "faults": fw.faults.summary(),
            "datagrams": {
                "in": c.udp_received,
                "out": c.udp_sent,
                "dropped": up.dropped + down.dropped,
                "delayed": up.delayed + down.delayed,
                "duplicated": up.duplicated + down.duplicated,
                "rejected": c.udp_foreign + c.udp_malformed,
                "in_flight": self.uplink.pending() + self.downlink.pending() + len(self._polls),
            },
            "counters": c.as_dict(),
            "uplink": {"impairment": self.uplink.spec.to_dict(), **up.as_dict()},
            "downlink": {"impairment": self.downlink.spec.to_dict(), **down.as_dict()},
        }

    def ground_truth(self) -> dict[str, Any]:
        """The plant's true state (no encoder fault, no impairment) and what drove it.

        Positions are the plant's own (motor) coordinates: the position offsets `set_home`
        writes are not removed, unlike the measured positions on the wire.
        """
        fw = self.firmware
        return {
            "q": [float(x) for x in fw.plant.q],
            "qd": [float(x) for x in fw.plant.qd],
            "effort": [float(x) for x in fw.applied_effort],
            "disturbance": [float(x) for x in fw.plant.external],
            "rotor_temperature": [float(x) for x in fw.temperature[0]],
            "driver_temperature": [float(x) for x in fw.temperature[1]],
            "modes": [int(m) for m in fw.effective_modes()],
            "error_state": int(fw.error_state),
        }
