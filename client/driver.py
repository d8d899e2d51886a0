"""An asyncio driver for the iNerve controller's wire protocol (through `protocol`'s codecs).

It speaks to an emulator or to a real arm unchanged: TCP 50001 for the handshake and the
configuration, UDP 50000 for inputs and outputs. Every datagram's send and receive times are
kept, so round trip and loss are measured, not assumed. A controller error state surfaces as
`ControllerError` carrying the controller's own log.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time
from collections import deque
from dataclasses import dataclass, field, replace
from ipaddress import IPv4Address
from typing import Any

from protocol.wire import (
    ERROR_INFORMATION,
    TCP_PORT,
    UDP_PORT,
    ConfigurationAddress,
    ConfigurationReply,
    ErrorState,
    FrameDecoder,
    GetConfigurationRequest,
    GetLogRequest,
    HandshakeReply,
    HandshakeRequest,
    LogReply,
    Mode,
    OutputRequest,
    RobotInput,
    RobotOutput,
    SetConfigurationRequest,
    StatusReply,
    TcpReply,
    TcpRequest,
    decode_robot_output,
    decode_tcp_reply,
    encode_tcp_request,
    encode_udp_request,
    frame,
)

A = ConfigurationAddress
DRIVER_FIRMWARE = (1, 11)
"""The firmware major.minor this driver speaks (the vendor's rule: they must match)."""


class ControllerError(RuntimeError):
    """The controller reports an error state; `log` is its own account of what happened."""

    def __init__(self, state: ErrorState, log: str = "") -> None:
        super().__init__(
            f"{state.name.lower()}: {ERROR_INFORMATION[state]}" + (f"\n{log}" if log else "")
        )
        self.state = state
        self.log = log


class ConnectionLost(RuntimeError):
    """No output for longer than the driver's patience: the controller went away."""


@dataclass
class Reception:
    output: RobotOutput
    received_s: float
    rtt_s: float | None


@dataclass
class LinkStats:
    sent: int = 0
    received: int = 0
    send_failed: int = 0
    rtt_s: deque[float] = field(default_factory=lambda: deque(maxlen=100_000))

    @property
    def lost(self) -> int:
        return max(0, self.sent - self.received)


class ArmDriver:
    """One controller. `await connect()`, then configuration calls and `send`/`poll`."""

    def __init__(self, host: str = "127.0.0.1", timeout_s: float = 5.0) -> None:
        self.host = host
        self.timeout_s = timeout_s
        self.stats = LinkStats()
        self.latest: Reception | None = None
        self.firmware: tuple[int, int, int] | None = None
        self._inflight: deque[float] = deque()
        self._arrived = asyncio.Event()
        self._queue: deque[Reception] = deque(maxlen=4096)
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._udp: socket.socket | None = None
        self._frames = FrameDecoder()
        self._tcp_lock = asyncio.Lock()
        self.error_state = ErrorState.NONE

    # --- connection ----------------------------------------------------------------------

    async def connect(self, clear_error: bool = False) -> HandshakeReply:
        loop = asyncio.get_running_loop()
        reader, writer = await asyncio.wait_for(
            asyncio.open_connection(self.host, TCP_PORT), self.timeout_s
        )
        self._reader, self._writer = reader, writer
        sock = writer.get_extra_info("socket")
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        local_ip = sock.getsockname()[0]
        # The controller's address as connected: a name that resolves to several replicas
        # must not send TCP to one and UDP to another.
        controller_ip = sock.getpeername()[0]
        # A plain non-blocking socket rather than a DatagramTransport: `drain()` must be able
        # to read every datagram already queued, synchronously, for lockstep determinism.
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        udp.setblocking(False)
        udp.bind((local_ip, 0))
        udp.connect((controller_ip, UDP_PORT))
        self._udp = udp
        loop.add_reader(udp.fileno(), self._read_ready)
        port = udp.getsockname()[1]
        reply = await self.request(HandshakeRequest(IPv4Address(local_ip), port))
        assert isinstance(reply, HandshakeReply)
        fw = reply.firmware
        self.firmware = (fw.major, fw.minor, fw.patch)
        if (fw.major, fw.minor) != DRIVER_FIRMWARE:
            await self.close()
            raise RuntimeError(
                f"controller firmware {fw} does not match this driver's {DRIVER_FIRMWARE}"
            )
        if clear_error:
            await self.clear_error()
        return reply

    async def close(self) -> None:
        if self._udp is not None:
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self._udp.fileno())
            self._udp.close()
            self._udp = None
        if self._writer is not None:
            self._writer.close()
            with contextlib.suppress(Exception):
                await self._writer.wait_closed()
            self._writer = None

    async def __aenter__(self) -> ArmDriver:
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        with contextlib.suppress(Exception):
            await self.set_modes((Mode.IDLE,) * 7)
        await self.close()

    # --- configuration channel -------------------------------------------------------------

    async def request(self, request: TcpRequest) -> TcpReply:
        if self._writer is None or self._reader is None:
            raise ConnectionLost("not connected")
        async with self._tcp_lock:
            try:
                self._writer.write(frame(encode_tcp_request(request)))
                await self._writer.drain()
                while True:
                    chunk = await asyncio.wait_for(self._reader.read(4096), self.timeout_s)
                    if not chunk:
                        raise ConnectionLost(
                            f"controller {self.host} closed the configuration channel"
                        )
                    payloads = list(self._frames.feed(chunk))
                    if payloads:
                        return decode_tcp_reply(request, payloads[0])
            except OSError as exc:  # reset, refused, broken pipe: all one thing to the caller
                raise ConnectionLost(f"controller {self.host}: {exc}") from exc

    async def get(self, address: ConfigurationAddress) -> Any:
        reply = await self.request(GetConfigurationRequest(address))
        if isinstance(reply, StatusReply):
            raise ControllerError(reply.error_state, await self.get_log())
        assert isinstance(reply, ConfigurationReply)
        return reply.value

    async def set(self, address: ConfigurationAddress, value: Any) -> None:
        reply = await self.request(SetConfigurationRequest(address, value))
        assert isinstance(reply, StatusReply)
        if reply.error_state not in (ErrorState.NONE,) and address != A.ERROR_STATE:
            raise ControllerError(reply.error_state, await self.get_log())

    async def get_log(self) -> str:
        reply = await self.request(GetLogRequest())
        return reply.text if isinstance(reply, LogReply) else ""

    async def set_modes(self, modes: tuple[Mode, ...]) -> None:
        await self.set(A.MODES, tuple(modes))

    async def set_effort_max(self, joint: int, effort_max: float) -> None:
        """One joint's effort limit, through the joint-limits configuration.

        The controller clips every effort command at effort_max (for the double integrator,
        rad/s²), so a loop whose command exceeds it runs clipped at the actuator, as on
        hardware. The limits are not kept across a reboot: set them after every reset.
        """
        limits = list(await self.get(A.JOINT_LIMITS))
        limits[joint] = replace(limits[joint], effort_max=effort_max)
        await self.set(A.JOINT_LIMITS, tuple(limits))

    async def clear_error(self) -> None:
        await self.set(A.ERROR_STATE, ErrorState.NONE)
        self.error_state = ErrorState.NONE

    async def read_configuration(self) -> dict[str, Any]:
        """Everything a controller describes about itself (what a model is built from)."""
        return {a.name.lower(): await self.get(a) for a in A if a not in (A.ERROR_STATE,)}

    # --- real-time channel -----------------------------------------------------------------

    def _read_ready(self) -> None:
        while self._udp is not None:
            try:
                data = self._udp.recv(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # e.g. ICMP port unreachable while the controller restarts
            self._on_datagram(data)

    def _on_datagram(self, data: bytes) -> None:
        now = time.monotonic()
        try:
            output = decode_robot_output(data)
        except Exception:
            return
        rtt = now - self._inflight.popleft() if self._inflight else None
        self.stats.received += 1
        if rtt is not None:
            self.stats.rtt_s.append(rtt)
        reception = Reception(output, now, rtt)
        self.latest = reception
        self._queue.append(reception)
        self.error_state = output.error_state
        self._arrived.set()

    def _send(self, data: bytes) -> None:
        if self._udp is None:
            raise ConnectionLost("not connected")
        now = time.monotonic()
        while self._inflight and now - self._inflight[0] > self.timeout_s:
            self._inflight.popleft()  # lost: it will never be answered
        try:
            self._udp.send(data)
        except (ConnectionRefusedError, BlockingIOError):
            self.stats.send_failed += 1  # never left: no reply to wait for, no RTT to skew
            return
        self._inflight.append(now)
        self.stats.sent += 1

    def send(self, robot_input: RobotInput) -> None:
        """One command datagram; its reply (the output) arrives asynchronously."""
        self._send(encode_udp_request(robot_input))

    def poll(self) -> None:
        """Ask for the output without commanding anything (`0x01`)."""
        self._send(encode_udp_request(OutputRequest()))

    def forget_in_flight(self) -> None:
        """Datagrams the far side will never answer (a reset dropped them): stop pairing
        replies with their send times, or every later RTT would be off by one or more."""
        self._inflight.clear()

    def drain(self) -> list[Reception]:
        """Every output received since the last drain (reading the socket now), oldest first."""
        self._read_ready()
        out = list(self._queue)
        self._queue.clear()
        self._arrived.clear()
        return out

    async def wait_output(self, timeout_s: float | None = None) -> Reception:
        """The next output to arrive (raises `ConnectionLost` after the timeout)."""
        self._arrived.clear()
        try:
            await asyncio.wait_for(self._arrived.wait(), timeout_s or self.timeout_s)
        except asyncio.TimeoutError:
            raise ConnectionLost(
                f"no output from {self.host} for {timeout_s or self.timeout_s} s"
            ) from None
        assert self.latest is not None
        return self.latest

    async def raise_if_error(self) -> None:
        if self.error_state != ErrorState.NONE:
            raise ControllerError(self.error_state, await self.get_log())
