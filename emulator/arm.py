"""One emulated arm: firmware + plant + its two impaired network directions, still sans-IO.

The shell hands it bytes with the time they arrived and sends what it returns; the arm
decides what reaches the firmware, when, and from whom. Telemetry counters live here
because only here are both the wire and the firmware visible.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from ipaddress import IPv4Address
from typing import Any

import numpy as np

from protocol.errors import ProtocolError
from protocol.lab import ImpairmentSpec
from protocol.wire import (
    ErrorState,
    HandshakeReply,
    HandshakeRequest,
    Mode,
    OutputRequest,
    StatusReply,
    UnknownConfigurationAddress,
    UnknownMode,
    UnknownUdpCommand,
    decode_tcp_request,
    decode_udp_request,
    encode_tcp_reply,
)

from .firmware import Firmware
from .impairment import ImpairedLink, Scheduled
from .logs import RateLimitedLog

Address = tuple[str, int]
Datagram = tuple[bytes, Address]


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
class DelayRecord:
    """One datagram's trip through the uplink, for the lab's ground-truth stream."""

    sent_s: float
    release_s: float
    duplicate: bool


@dataclass
class Arm:
    ip: str
    firmware: Firmware
    uplink: ImpairedLink[Datagram]
    downlink: ImpairedLink[Datagram]
    log: RateLimitedLog
    counters: ArmCounters = field(default_factory=ArmCounters)
    endpoint: Address | None = None
    tcp_peer: Address | None = None
    on_uplink: Callable[[Scheduled[Datagram]], None] | None = None

    # --- TCP ------------------------------------------------------------------------------

    def tcp_connect(self, peer: Address, now: float) -> bool:
        """The controller accepts one driver at a time."""
        if self.tcp_peer is not None:
            self.counters.tcp_refused += 1
            self.log.warning("tcp_refused", "refused a second TCP client %s:%d", *peer)
            return False
        self.tcp_peer = peer
        return True

    def tcp_disconnect(self, peer: Address, now: float) -> None:
        if self.tcp_peer != peer:
            return
        self.tcp_peer = None
        self.endpoint = None
        self.firmware.connection_lost(now)

    def tcp_payload(self, payload: bytes, now: float) -> bytes:
        """One request payload in, one reply payload out (every request is answered)."""
        self.counters.tcp_requests += 1
        fw = self.firmware
        try:
            request = decode_tcp_request(payload)
        except UnknownConfigurationAddress as exc:
            self.counters.tcp_malformed += 1
            self.log.warning("tcp_address", "%s", exc)
            return encode_tcp_reply(fw.bad_address(exc.value))
        except ProtocolError as exc:
            self.counters.tcp_malformed += 1
            self.log.warning("tcp_malformed", "%s", exc)
            return encode_tcp_reply(StatusReply(fw.error_state))
        if isinstance(request, HandshakeRequest):
            self.counters.handshakes += 1
            self.endpoint = (str(request.client_ip), request.udp_port)
            fw.handshake(now)
            self.log.info("handshake", "driver real-time endpoint %s:%d", *self.endpoint)
            reply = HandshakeReply(fw.error_state, fw.settings.model, fw.settings.firmware)
            return encode_tcp_reply(reply)
        try:
            return encode_tcp_reply(fw.handle_tcp(request, now))
        except Exception:  # a bug must not end the driver's session; say what it was
            self.log.exception("tcp_bug", "request %r failed", request)
            return encode_tcp_reply(StatusReply(fw.error_state))

    # --- UDP ------------------------------------------------------------------------------

    def udp_datagram(self, data: bytes, source: Address, now: float) -> list[Datagram]:
        """A datagram arrived at the daemon; it enters the uplink. Returns what is due now."""
        self.counters.udp_received += 1
        if source != self.endpoint:
            # Dropped before the link: a stranger is not on the driver's path, so he neither
            # queues behind its delay nor draws from its loss and jitter streams.
            self._foreign(source)
            return []
        self.counters.udp_from_endpoint += 1
        for entry in self.uplink.submit((data, source), now):
            if self.on_uplink is not None:
                self.on_uplink(entry)
        return self.process(now)

    def process(self, now: float) -> list[Datagram]:
        """Deliver what the uplink releases by `now` and return what the downlink releases."""
        fw = self.firmware
        fw.publish(now)
        for entry in self.uplink.due(now):
            data, source = entry.packet
            if source != self.endpoint:  # a new handshake while it was on the link
                self._foreign(source)
                continue
            output = self._answer(data, entry.release_s)
            self.downlink.submit((self.firmware.encode(output), source), entry.release_s)
        out = [entry.packet for entry in self.downlink.due(now)]
        self.counters.udp_sent += len(out)
        return out

    def _foreign(self, source: Address) -> None:
        self.counters.udp_foreign += 1
        self.log.warning(
            "udp_foreign",
            "dropped a datagram from %s:%d (handshake names %s)",
            source[0],
            source[1],
            self.endpoint,
        )

    def _answer(self, data: bytes, now: float):
        fw = self.firmware
        try:
            request = decode_udp_request(data)
        except UnknownMode as exc:
            self.counters.udp_malformed += 1
            self.log.warning("udp_mode", "%s", exc)
            return fw.reject_udp(
                ErrorState.INVALID_MODE,
                f"Invalid mode {exc.value} received for joint {exc.joint}",
                now,
            )
        except UnknownUdpCommand as exc:
            self.counters.udp_malformed += 1
            self.log.warning("udp_command", "%s", exc)
            return fw.reject_udp(
                ErrorState.INVALID_ROBOT_COMMAND,
                f"Invalid robot command indicator {exc.value} received",
                now,
            )
        except ProtocolError as exc:
            # A truncated or oversized input is not a command at all: answer, change nothing.
            self.counters.udp_malformed += 1
            self.log.warning("udp_malformed", "%s", exc)
            return fw.reply(now)
        return fw.handle_udp(None if isinstance(request, OutputRequest) else request, now)

    # --- loop and lab --------------------------------------------------------------------

    def tick(self, now: float) -> None:
        self.firmware.tick(now)

    def next_release(self) -> float | None:
        times = [
            t for t in (self.uplink.next_release(), self.downlink.next_release()) if t is not None
        ]
        return min(times) if times else None

    def set_impairment(self, spec: ImpairmentSpec, direction: str) -> None:
        if direction in ("uplink", "both"):
            self.uplink.set_spec(spec)
        if direction in ("downlink", "both"):
            self.downlink.set_spec(spec)

    def reset(self, now: float) -> None:
        self.uplink.clear()
        self.downlink.clear()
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
        faults = fw.faults
        return {
            "ip": self.ip,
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
            "faults": {
                "free_spin": sorted(faults.free_spin),
                "stuck": sorted(faults.stuck),
                "encoder_noise_std": [float(x) for x in faults.encoder_noise_std],
                "encoder_bias": [float(x) for x in faults.encoder_bias],
                "overheat_rate": [float(x) for x in faults.heat_w],
            },
            "datagrams": {
                "in": c.udp_received,
                "out": c.udp_sent,
                "dropped": up.dropped + down.dropped,
                "delayed": up.delayed + down.delayed,
                "duplicated": up.duplicated + down.duplicated,
                "rejected": c.udp_foreign + c.udp_malformed,
                "in_flight": self.uplink.pending() + self.downlink.pending(),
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


def make_links(seed: int, arm_index: int, uplink: ImpairmentSpec, downlink: ImpairmentSpec):
    """Independent, reproducible random streams per arm and direction."""
    seq = np.random.SeedSequence([seed, arm_index])
    up_seed, down_seed = seq.spawn(2)
    return (
        ImpairedLink[Datagram](uplink, np.random.default_rng(up_seed)),
        ImpairedLink[Datagram](downlink, np.random.default_rng(down_seed)),
    )


def is_loopback(ip: str) -> bool:
    return IPv4Address(ip).is_loopback
