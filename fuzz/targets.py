"""One fuzz target per decoder: bytes in, `None` out, and an exception only for a bug.

A decoder refusing input with a `ProtocolError` is what it is for (the daemon counts the input
and keeps serving). Anything else escaping is a crash; an `AssertionError` is a broken
invariant: whatever decodes must re-encode (byte for byte where the codec promises it, else to
the same value), the frame reassembler must give the same frames for any chunking, and every
lab request that parses must survive `request_to_dict` → `parse_request`.

Selector bytes: targets with a family of decoders (`tcp_reply` per request kind,
`configuration` per address) use the input's first byte to choose one, so the coverage-guided
fuzzer steers that choice too; `SELECTORS` names the choices for the per-kind counts.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from ipaddress import IPv4Address
from typing import Any

from protocol.errors import ProtocolError
from protocol.lab import LabStream, error_reply, ok_reply, pack, parse_request, request_to_dict
from protocol.wire import (
    MAX_FRAME,
    ConfigurationAddress,
    FrameDecoder,
    FrameTooLarge,
    GetConfigurationRequest,
    GetLogRequest,
    HandshakeRequest,
    LogReply,
    Mode,
    RebootRequest,
    SetConfigurationRequest,
    SetHomeRequest,
    TcpRequest,
    UpdateDefaultEepromRequest,
    decode_configuration,
    decode_robot_output,
    decode_tcp_reply,
    decode_tcp_request,
    decode_udp_request,
    encode_configuration,
    encode_robot_output,
    encode_tcp_reply,
    encode_tcp_request,
    encode_udp_request,
)

Target = Callable[[bytes], None]

ADDRESSES = tuple(ConfigurationAddress)
REPLY_REQUESTS: tuple[TcpRequest, ...] = (
    HandshakeRequest(IPv4Address("127.0.0.1"), 40000),
    SetHomeRequest(),
    SetConfigurationRequest(ConfigurationAddress.MODES, (Mode.IDLE,) * 7),
    GetLogRequest(),
    UpdateDefaultEepromRequest(),
    RebootRequest(),
    *(GetConfigurationRequest(a) for a in ADDRESSES),
)
"""The requests whose replies `tcp_reply` decodes, by selector byte (modulo the count)."""
BYTE_EXACT_ADDRESSES = frozenset(
    a
    for a in ADDRESSES
    if a
    in (
        ConfigurationAddress.FACTORY_RESET_FLAG,
        ConfigurationAddress.IP_METHOD,
        ConfigurationAddress.MANUAL_IP,
        ConfigurationAddress.DNS,
        ConfigurationAddress.GATEWAY,
        ConfigurationAddress.SUBNET,
        ConfigurationAddress.ERROR_STATE,
        ConfigurationAddress.MODES,
    )
)
"""Addresses without float32 values: these re-encode byte for byte (a float32 signalling NaN
does not survive a Python float, so float-valued ones are compared as values)."""


def same(a: Any, b: Any) -> bool:
    """Equal as decoded values; `repr` so that NaN equals NaN."""
    return repr(a) == repr(b)


def _reply_kind(request: TcpRequest) -> str:
    if isinstance(request, GetConfigurationRequest):
        return f"get_configuration:{request.address.name.lower()}"
    return type(request).__name__.removesuffix("Request").lower()


SELECTORS: dict[str, list[str]] = {
    "tcp_reply": [_reply_kind(r) for r in REPLY_REQUESTS],
    "configuration": [a.name.lower() for a in ADDRESSES],
}


def selector(target: str, data: bytes) -> str | None:
    """Which decoder of a family this input exercises (None for single-decoder targets)."""
    names = SELECTORS.get(target)
    if names is None or not data:
        return None
    return names[data[0] % len(names)]


# --- the configuration channel ----------------------------------------------------------------


def tcp_request(data: bytes) -> None:
    """`decode_tcp_request`; what decodes re-encodes to the same request."""
    try:
        request = decode_tcp_request(data)
    except ProtocolError:
        return
    again = decode_tcp_request(encode_tcp_request(request))
    assert same(again, request), f"round trip changed {request!r} into {again!r}"


def tcp_reply(data: bytes) -> None:
    """`decode_tcp_reply` for the request kind chosen by byte 0; the reply is bytes 1…."""
    if not data:
        return
    request = REPLY_REQUESTS[data[0] % len(REPLY_REQUESTS)]
    try:
        reply = decode_tcp_reply(request, data[1:])
    except ProtocolError:
        return
    if isinstance(reply, LogReply):
        # The encoder turns NULs inside the text into spaces (the driver stops at the first).
        reply = LogReply(reply.text.replace("\0", " "))
    again = decode_tcp_reply(request, encode_tcp_reply(reply))
    assert same(again, reply), f"round trip changed {reply!r} into {again!r}"


def configuration(data: bytes) -> None:
    """`decode_configuration` at the address chosen by byte 0; the value is bytes 1…."""
    if not data:
        return
    address = ADDRESSES[data[0] % len(ADDRESSES)]
    value_bytes = data[1:]
    try:
        value = decode_configuration(address, value_bytes)
    except ProtocolError:
        return
    encoded = encode_configuration(address, value)
    if address in BYTE_EXACT_ADDRESSES:
        assert encoded == value_bytes, f"{address.name}: {value_bytes.hex()} → {encoded.hex()}"
    again = decode_configuration(address, encoded)
    assert same(again, value), f"{address.name}: round trip changed {value!r} into {again!r}"


def _chunks(data: bytes, key: int) -> Iterator[bytes]:
    """`data` cut into pieces of 1 … 64 bytes (key & 0x3f + 1), or whole when key ≥ 0xc0."""
    if key >= 0xC0:
        yield data
        return
    size = (key & 0x3F) + 1
    for i in range(0, len(data), size):
        yield data[i : i + size]


def _reference_frames(stream: bytes, max_frame: int) -> tuple[list[bytes], bool, int]:
    """One-shot parse: (frames, whether an oversized prefix ends the stream, bytes pending)."""
    frames: list[bytes] = []
    i = 0
    while len(stream) - i >= 2:
        length = int.from_bytes(stream[i : i + 2], "little")
        if length > max_frame:
            return frames, True, 0
        if len(stream) - i - 2 < length:
            break
        frames.append(stream[i + 2 : i + 2 + length])
        i += 2 + length
    return frames, False, len(stream) - i


def frame_decoder(data: bytes) -> None:
    """`FrameDecoder.feed` over any chunking (byte 0) equals a one-shot reference parse.

    Byte 1 chooses the bound: `MAX_FRAME`, or a small one (bit 0x80) so oversized prefixes are
    common; the stream is bytes 2….
    """
    if len(data) < 2:
        return
    max_frame = MAX_FRAME if data[1] < 0x80 else data[1] & 0x3F
    stream = data[2:]
    decoder = FrameDecoder(max_frame)
    frames: list[bytes] = []
    too_large = False
    for chunk in _chunks(stream, data[0]):
        try:
            frames.extend(decoder.feed(chunk))
        except FrameTooLarge:
            too_large = True
            break
    expected, expect_too_large, pending = _reference_frames(stream, max_frame)
    assert frames == expected, f"frames {frames!r} != reference {expected!r}"
    assert too_large == expect_too_large, f"FrameTooLarge {too_large}, expected {expect_too_large}"
    if not too_large:
        assert decoder.pending == pending, f"pending {decoder.pending} != {pending}"


# --- the real-time channel --------------------------------------------------------------------


def udp_request(data: bytes) -> None:
    """`decode_udp_request`; what decodes re-encodes byte for byte (the codec's promise)."""
    try:
        request = decode_udp_request(data)
    except ProtocolError:
        return
    encoded = encode_udp_request(request)
    assert encoded == data, f"re-encoded {data.hex()} as {encoded.hex()}"


def robot_output(data: bytes) -> None:
    """`decode_robot_output`; what decodes re-encodes to the same output."""
    try:
        output = decode_robot_output(data)
    except ProtocolError:
        return
    again = decode_robot_output(encode_robot_output(output))
    assert same(again, output), f"round trip changed {output!r} into {again!r}"


# --- the lab control plane --------------------------------------------------------------------


LAB_MESSAGES_PER_INPUT = 16
"""Almost every byte is a msgpack object: past this many messages an input adds nothing."""


def lab(data: bytes) -> None:
    """`LabStream.feed` (chunked by byte 0; bit 0x40 of byte 1: a 256-byte bound) and
    `parse_request` on every message, as the daemon does; every reply the daemon would send
    packs, and every parsed request round-trips through `request_to_dict`."""
    if len(data) < 2:
        return
    stream = LabStream(256 if data[1] & 0x40 else 1 << 20)
    seen = 0
    try:
        for chunk in _chunks(data[2:], data[0]):
            for message in stream.feed(chunk):
                _lab_message(message)
                seen += 1
                if seen >= LAB_MESSAGES_PER_INPUT:
                    return
    except ProtocolError:
        pack(error_reply("malformed"))
        return


def _lab_message(message: Any) -> None:
    request_id = message.get("id") if isinstance(message, dict) else None
    try:
        request = parse_request(message)
    except ProtocolError as exc:
        pack(error_reply(str(exc), request_id))
        return
    pack(ok_reply(request_id))
    body = request_to_dict(request)
    pack(body)
    again = parse_request(body)
    assert again == request, f"request_to_dict round trip changed {request!r} into {again!r}"


TARGETS: dict[str, Target] = {
    "tcp_request": tcp_request,
    "tcp_reply": tcp_reply,
    "configuration": configuration,
    "frame_decoder": frame_decoder,
    "udp_request": udp_request,
    "robot_output": robot_output,
    "lab": lab,
}
MAX_LEN: dict[str, int] = {
    "tcp_request": 1400,
    "tcp_reply": 1400,
    "configuration": 1400,
    "frame_decoder": 5000,
    "udp_request": 512,
    "robot_output": 512,
    "lab": 384,
}
"""libFuzzer's `-max_len` per target: beyond the largest legitimate message (1122 bytes)."""
