"""The configuration channel (TCP 50001): framing, requests and replies.

Every message is a little-endian u16 length and then the payload; byte 0 of a request is the
`TcpCommand`, byte 0 of every reply is the controller's current `ErrorState`. A reply's shape
depends on the request it answers, so reply decoders take that request's command (and, for
`get_configuration`, the address).
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass
from ipaddress import IPv4Address
from typing import Any

from ..errors import ProtocolError, UnknownValue, WrongLength
from .config import NUM_JOINTS, decode_configuration, encode_configuration
from .enums import ConfigurationAddress, ErrorState, Model, TcpCommand

_LENGTH = struct.Struct("<H")
MAX_FRAME = 4096
"""Largest payload either side sends (motor parameters: 1122 bytes); longer frames are hostile."""


def frame(payload: bytes) -> bytes:
    """Prefix `payload` with its u16 length."""
    if len(payload) > 0xFFFF:
        raise ValueError(f"payload of {len(payload)} bytes does not fit a u16 length")
    return _LENGTH.pack(len(payload)) + payload


class FrameTooLarge(ProtocolError):
    """A length prefix beyond `MAX_FRAME`: the stream cannot be trusted after it."""


class FrameDecoder:
    """Reassembles length-prefixed payloads from a byte stream (any chunking)."""

    def __init__(self, max_frame: int = MAX_FRAME) -> None:
        self._buffer = bytearray()
        self._max_frame = max_frame

    def feed(self, data: bytes) -> Iterator[bytes]:
        """Add bytes; yield every payload now complete. Raises `FrameTooLarge`."""
        self._buffer += data
        while len(self._buffer) >= _LENGTH.size:
            (length,) = _LENGTH.unpack_from(self._buffer)
            if length > self._max_frame:
                head = bytes(self._buffer[:8])
                self._buffer.clear()
                raise FrameTooLarge(
                    f"frame length: {length} exceeds the {self._max_frame}-byte limit "
                    f"[{head.hex(' ')}]"
                )
            if len(self._buffer) < _LENGTH.size + length:
                return
            payload = bytes(self._buffer[_LENGTH.size : _LENGTH.size + length])
            del self._buffer[: _LENGTH.size + length]
            yield payload

    @property
    def pending(self) -> int:
        """Bytes held for an incomplete frame."""
        return len(self._buffer)


# --- requests (driver → controller) ---------------------------------------------------------


@dataclass(frozen=True)
class HandshakeRequest:
    """Names the driver's UDP endpoint: the only source the real-time channel accepts."""

    client_ip: IPv4Address
    udp_port: int


@dataclass(frozen=True)
class SetHomeRequest:
    pass


@dataclass(frozen=True)
class SetConfigurationRequest:
    address: ConfigurationAddress
    value: Any


@dataclass(frozen=True)
class GetConfigurationRequest:
    address: ConfigurationAddress


@dataclass(frozen=True)
class GetLogRequest:
    pass


@dataclass(frozen=True)
class UpdateDefaultEepromRequest:
    pass


@dataclass(frozen=True)
class RebootRequest:
    pass


TcpRequest = (
    HandshakeRequest
    | SetHomeRequest
    | SetConfigurationRequest
    | GetConfigurationRequest
    | GetLogRequest
    | UpdateDefaultEepromRequest
    | RebootRequest
)

_BARE: dict[
    TcpCommand, type[SetHomeRequest | GetLogRequest | UpdateDefaultEepromRequest | RebootRequest]
] = {
    TcpCommand.SET_HOME: SetHomeRequest,
    TcpCommand.GET_LOG: GetLogRequest,
    TcpCommand.UPDATE_DEFAULT_EEPROM: UpdateDefaultEepromRequest,
    TcpCommand.REBOOT: RebootRequest,
}


class UnknownConfigurationAddress(UnknownValue):
    """The firmware answers these with invalid_configuration_address and keeps serving."""


def _command(payload: bytes) -> TcpCommand:
    if not payload:
        raise WrongLength("tcp command", "at least 1", payload)
    try:
        return TcpCommand(payload[0])
    except ValueError:
        raise UnknownValue("tcp command", payload[0], payload) from None


def _address(payload: bytes) -> ConfigurationAddress:
    if len(payload) < 2:
        raise WrongLength("configuration address", "at least 2", payload)
    try:
        return ConfigurationAddress(payload[1])
    except ValueError:
        raise UnknownConfigurationAddress("configuration address", payload[1], payload) from None


def decode_tcp_request(payload: bytes, num_joints: int = NUM_JOINTS) -> TcpRequest:
    """Decode one request payload (the bytes after the length prefix)."""
    command = _command(payload)
    if command == TcpCommand.HANDSHAKE:
        if len(payload) != 7:
            raise WrongLength("handshake request", 7, payload)
        (port,) = struct.unpack_from("<H", payload, 5)
        return HandshakeRequest(IPv4Address(payload[1:5]), port)
    if command in _BARE:
        if len(payload) != 1:
            raise WrongLength(f"{command.name.lower()} request", 1, payload)
        return _BARE[command]()
    address = _address(payload)
    if command == TcpCommand.GET_CONFIGURATION:
        if len(payload) != 2:
            raise WrongLength("get_configuration request", 2, payload)
        return GetConfigurationRequest(address)
    return SetConfigurationRequest(address, decode_configuration(address, payload[2:], num_joints))


def encode_tcp_request(request: TcpRequest, num_joints: int = NUM_JOINTS) -> bytes:
    """Encode a request payload (without the length prefix; see `frame`)."""
    match request:
        case HandshakeRequest(client_ip, udp_port):
            return bytes([TcpCommand.HANDSHAKE]) + client_ip.packed + struct.pack("<H", udp_port)
        case SetConfigurationRequest(address, value):
            return bytes([TcpCommand.SET_CONFIGURATION, address]) + encode_configuration(
                address, value, num_joints
            )
        case GetConfigurationRequest(address):
            return bytes([TcpCommand.GET_CONFIGURATION, address])
    for command, kind in _BARE.items():
        if isinstance(request, kind):
            return bytes([command])
    raise TypeError(f"not a TCP request: {request!r}")


# --- replies (controller → driver) ----------------------------------------------------------


@dataclass(frozen=True)
class FirmwareVersion:
    major: int
    minor: int
    patch: int

    @classmethod
    def parse(cls, text: str) -> FirmwareVersion:
        """'1.11' or '1.11.1' (a missing patch is 0)."""
        parts = [int(p) for p in text.strip().lstrip("v").split(".")]
        if not 2 <= len(parts) <= 3 or any(not 0 <= p <= 255 for p in parts):
            raise ValueError(f"firmware version {text!r}: expected MAJOR.MINOR[.PATCH]")
        return cls(*(parts + [0] * (3 - len(parts))))

    def __str__(self) -> str:
        return f"{self.major}.{self.minor}.{self.patch}"


@dataclass(frozen=True)
class HandshakeReply:
    error_state: ErrorState
    model: Model
    firmware: FirmwareVersion


@dataclass(frozen=True)
class StatusReply:
    """The reply of set_home, set_configuration, update_default_eeprom and reboot."""

    error_state: ErrorState


@dataclass(frozen=True)
class ConfigurationReply:
    error_state: ErrorState
    address: ConfigurationAddress
    value: Any


@dataclass(frozen=True)
class LogReply:
    """The one reply without an error-state byte: the driver reads text up to the NUL."""

    text: str


TcpReply = HandshakeReply | StatusReply | ConfigurationReply | LogReply


def _error_state(payload: bytes) -> ErrorState:
    if not payload:
        raise WrongLength("reply error state", "at least 1", payload)
    try:
        return ErrorState(payload[0])
    except ValueError:
        raise UnknownValue("error state", payload[0], payload) from None


def encode_tcp_reply(reply: TcpReply, num_joints: int = NUM_JOINTS) -> bytes:
    """Encode a reply payload (without the length prefix)."""
    if isinstance(reply, LogReply):
        return reply.text.encode("utf-8", "replace").replace(b"\0", b" ") + b"\0"
    head = bytes([reply.error_state])
    match reply:
        case HandshakeReply(_, model, fw):
            return head + bytes([model, fw.major, fw.minor, fw.patch])
        case ConfigurationReply(_, address, value):
            return head + encode_configuration(address, value, num_joints)
        case StatusReply():
            return head
    raise TypeError(f"not a TCP reply: {reply!r}")


def decode_tcp_reply(request: TcpRequest, payload: bytes, num_joints: int = NUM_JOINTS) -> TcpReply:
    """Decode the reply to `request`.

    A get_configuration reply that carries only an error state (the controller refused the
    address) decodes to a `StatusReply`.
    """
    if isinstance(request, GetLogRequest):
        if not payload.endswith(b"\0"):
            raise WrongLength("log reply", "text terminated by NUL", payload)
        return LogReply(payload[:-1].decode("utf-8", "replace"))
    error_state = _error_state(payload)
    if isinstance(request, HandshakeRequest):
        if len(payload) != 5:
            raise WrongLength("handshake reply", 5, payload)
        try:
            model = Model(payload[1])
        except ValueError:
            raise UnknownValue("model", payload[1], payload) from None
        return HandshakeReply(error_state, model, FirmwareVersion(*payload[2:5]))
    if isinstance(request, GetConfigurationRequest):
        if len(payload) == 1:
            return StatusReply(error_state)
        value = decode_configuration(request.address, payload[1:], num_joints)
        return ConfigurationReply(error_state, request.address, value)
    if len(payload) != 1:
        raise WrongLength("status reply", 1, payload)
    return StatusReply(error_state)
