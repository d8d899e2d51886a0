"""The lab control plane's server: msgpack requests in, replies and stream samples out.

It decodes, checks the token and dispatches to the station; the only logic of its own is
what needs the event loop: the lockstep barrier of `advance` (wait until the driver's
datagrams have arrived) and the subscribers' sockets (a slow one loses samples, never stalls
the loop).
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import logging
import socket
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from protocol.errors import ProtocolError
from protocol.lab import (
    AdvanceRequest,
    LabStream,
    StatusRequest,
    SubscribeRequest,
    error_reply,
    ok_reply,
    pack,
    parse_request,
)

from ..core.streams import Subscription

if TYPE_CHECKING:
    from .daemon import Daemon

log = logging.getLogger("emulator")
BARRIER_TIMEOUT_S = 5.0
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


@dataclass
class Subscriber:
    sub: Subscription
    writer: asyncio.StreamWriter
    dropped: int = 0

    def flush(self) -> None:
        records, self.sub.outbox = self.sub.outbox, []
        transport = self.writer.transport
        if transport.is_closing():
            return
        for record in records:
            if transport.get_write_buffer_size() > SUBSCRIBER_BUFFER:
                self.dropped += 1  # a slow subscriber loses samples, never stalls the loop
                continue
            record["dropped"] = self.dropped
            self.writer.write(pack(record))


class LabServer:
    def __init__(self, daemon: Daemon) -> None:
        self.daemon = daemon
        self.subscribers: list[Subscriber] = []
        self.arrivals = asyncio.Event()
        self._advance_lock = asyncio.Lock()

    def flush(self) -> None:
        for subscriber in self.subscribers:
            if subscriber.sub.outbox:
                subscriber.flush()

    async def serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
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
                        writer.write(pack(await self.request(message, writer)))
                except ProtocolError as exc:
                    writer.write(pack(error_reply(str(exc))))
                    await writer.drain()
                    await _linger(reader, writer)
                    break
                await writer.drain()
        except (ConnectionError, OSError):
            pass
        finally:
            for subscriber in [s for s in self.subscribers if s.writer is writer]:
                self.subscribers.remove(subscriber)
                self.daemon.station.unsubscribe(subscriber.sub)
            writer.close()

    def _token_ok(self, message: Any) -> bool:
        expected = self.daemon.config.lab_token
        if expected is None:
            return True
        token = message.get("token") if isinstance(message, dict) else None
        return isinstance(token, str) and hmac.compare_digest(token.encode(), expected.encode())

    async def request(
        self, message: Any, writer: asyncio.StreamWriter | None = None
    ) -> dict[str, Any]:
        """Answer one lab message; no exception escapes (the reply says what went wrong)."""
        request_id = message.get("id") if isinstance(message, dict) else None
        if not self._token_ok(message):
            return error_reply("token: missing or wrong lab token", request_id)
        try:
            request = parse_request(message)
            reply = await self._dispatch(request, writer)
            return ok_reply(request_id, **reply)
        except ProtocolError as exc:
            return error_reply(str(exc), request_id)
        except Exception as exc:  # a bug must not take the daemon down; say what it was
            log.exception("lab request failed", extra={"event": "lab_bug"})
            return error_reply(f"internal error: {type(exc).__name__}: {exc}", request_id)
        finally:
            self.daemon.transmit()

    async def _dispatch(self, request: Any, writer: asyncio.StreamWriter | None) -> dict[str, Any]:
        daemon, station = self.daemon, self.daemon.station
        if isinstance(request, StatusRequest):
            status = station.status(request, daemon.now())
            for arm in status["arms"]:
                arm["datagrams"]["send_failed"] = daemon.send_failed(arm["index"])
            status["rt_priority"] = daemon.rt_priority
            status["subscriptions"] = [
                {
                    "topics": list(s.sub.topics),
                    "rate_hz": s.sub.rate_hz,
                    "arm": s.sub.arm,
                    "dropped": s.dropped,
                }
                for s in self.subscribers
            ]
            return status
        if isinstance(request, AdvanceRequest):
            return await self._advance(request)
        if isinstance(request, SubscribeRequest):
            if writer is None:
                raise ProtocolError("subscribe: needs a connection to stream on")
            index = None if request.arm is None else station.arm_index(request.arm)
            sock = writer.get_extra_info("socket")
            if sock is not None:
                with contextlib.suppress(OSError):
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SUBSCRIBER_SNDBUF)
            sub = station.subscribe(request.rate_hz, request.topics, index, daemon.now())
            self.subscribers.append(Subscriber(sub, writer))
            return {"subscribed": list(request.topics), "rate_hz": request.rate_hz}
        return station.lab_operation(request, daemon.now())

    async def _advance(self, request: AdvanceRequest) -> dict[str, Any]:
        station = self.daemon.station
        if not station.virtual:
            raise ProtocolError("advance: the daemon runs the realtime clock (--clock virtual)")
        arm = station.arms[station.arm_index(request.arm)]
        async with self._advance_lock:
            if request.expect_inputs is not None:
                loop = asyncio.get_running_loop()
                deadline = loop.time() + BARRIER_TIMEOUT_S
                while arm.counters.udp_from_endpoint < request.expect_inputs:
                    self.arrivals.clear()
                    remaining = deadline - loop.time()
                    if remaining <= 0:
                        raise ProtocolError(
                            f"advance: expected {request.expect_inputs} real-time datagrams, "
                            f"received {arm.counters.udp_from_endpoint} from the driver's "
                            f"endpoint within {BARRIER_TIMEOUT_S:.0f} s"
                        )
                    with contextlib.suppress(asyncio.TimeoutError):
                        await asyncio.wait_for(self.arrivals.wait(), remaining)
            station.run_until(station.now_s + request.dt_s)
        return {"now_s": station.now_s, "ticks": station.tick_index}


async def _linger(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    """Half-close, then read and discard (bounded in time and bytes) until the peer closes."""
    with contextlib.suppress(OSError, RuntimeError):
        if writer.can_write_eof():
            writer.write_eof()
    discarded = 0
    loop = asyncio.get_running_loop()
    deadline = loop.time() + LAB_LINGER_S
    with contextlib.suppress(asyncio.TimeoutError, ConnectionError, OSError):
        while discarded < LAB_DISCARD_LIMIT:
            chunk = await asyncio.wait_for(reader.read(65536), max(0.0, deadline - loop.time()))
            if not chunk:
                break
            discarded += len(chunk)
