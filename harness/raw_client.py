"""A raw client of the controller's wire protocol: TCP frames and a handshake by hand, for
what the vendor's driver never sends (malformed frames, a second client, a half-close)."""

from __future__ import annotations

import contextlib
import socket
from typing import Any

from protocol.wire import TCP_PORT


class RawClient:
    """A hand-rolled configuration-channel client (protocol.wire codecs), for what the vendor
    driver would never send. Remember: the controller takes one TCP client at a time."""

    def __init__(self, ip: str, timeout: float = 2.0) -> None:
        from protocol.wire import FrameDecoder

        self.ip = ip
        self.sock = socket.create_connection((ip, TCP_PORT), timeout=timeout)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.decoder = FrameDecoder(max_frame=0xFFFF)
        self._pending: list[bytes] = []

    def send_payload(self, payload: bytes) -> None:
        from protocol.wire import frame

        self.sock.sendall(frame(payload))

    def recv_payload(self) -> bytes | None:
        """The next reply payload, or None once the controller has closed the connection."""
        while not self._pending:
            try:
                chunk = self.sock.recv(65536)
            except ConnectionResetError:
                return None
            if not chunk:
                return None
            self._pending += list(self.decoder.feed(chunk))
        return self._pending.pop(0)

    def request(self, request: Any) -> Any:
        from protocol.wire import decode_tcp_reply, encode_tcp_request

        self.send_payload(encode_tcp_request(request))
        payload = self.recv_payload()
        assert payload is not None, f"the controller closed the connection on {request}"
        return decode_tcp_reply(request, payload)

    def handshake(self, udp: socket.socket) -> Any:
        """Name `udp` (bound on 127.0.0.1) as the real-time endpoint."""
        from ipaddress import IPv4Address

        from protocol.wire import HandshakeRequest

        host, port = udp.getsockname()[:2]
        return self.request(HandshakeRequest(IPv4Address(host), port))

    def closed_by_peer(self, timeout: float = 2.0) -> bool:
        """Does the controller close this connection (EOF or reset) within `timeout`?"""
        self.sock.settimeout(timeout)
        try:
            return self.sock.recv(65536) == b""
        except ConnectionResetError:
            return True
        except TimeoutError:
            return False

    def close(self) -> None:
        """Half-close and wait for the controller's EOF: once it has closed its side it has
        also let this client go, so the next connection is not refused as a second client."""
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_WR)
            self.closed_by_peer()
        self.sock.close()

    def __enter__(self) -> RawClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
