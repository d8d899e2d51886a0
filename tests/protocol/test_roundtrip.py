"""Round trips of every wire message: encode∘decode is the identity, decode∘encode keeps bytes.

Values are generated with the right Python type and count for each `ConfigurationAddress`;
floats are float32-representable so a value survives the wire unchanged. Where NaN is allowed
(a NaN never equals itself) the comparison is on re-encoded bytes instead.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import struct
from ipaddress import IPv4Address
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.wire import (
    MAX_FRAME,
    NUM_JOINTS,
    PID,
    ConfigurationAddress,
    ConfigurationReply,
    EndEffector,
    ErrorState,
    FirmwareVersion,
    FrameDecoder,
    GetConfigurationRequest,
    GetLogRequest,
    HandshakeReply,
    HandshakeRequest,
    IPMethod,
    Joint,
    JointCharacteristic,
    JointInput,
    JointLimit,
    JointMotorParameters,
    JointOutput,
    Link,
    LogReply,
    Mode,
    Model,
    MotorParameter,
    OutputRequest,
    RebootRequest,
    RobotInput,
    RobotOutput,
    SetConfigurationRequest,
    SetHomeRequest,
    StatusReply,
    TcpReply,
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
    frame,
    joint_frame_count,
    link_count,
    robot_input_size,
    robot_output_size,
)

A = ConfigurationAddress
ADDRESSES = list(ConfigurationAddress)
FLOAT_ADDRESSES = [
    A.JOINT_CHARACTERISTICS,
    A.END_EFFECTOR,
    A.JOINT_LIMITS,
    A.MOTOR_PARAMETERS,
    A.LINKS,
    A.JOINTS,
]
"""Addresses whose value is nothing but little-endian float32."""
FLOAT_COUNT = {
    A.JOINT_CHARACTERISTICS: 6 * NUM_JOINTS,
    A.END_EFFECTOR: 3 * 16 + 3,
    A.JOINT_LIMITS: 7 * NUM_JOINTS,
    A.MOTOR_PARAMETERS: 40 * NUM_JOINTS,
    A.LINKS: 16 * link_count(NUM_JOINTS),
    A.JOINTS: 12 * joint_frame_count(NUM_JOINTS),
}

# --- strategies ------------------------------------------------------------------------------


def _f32(allow_nan: bool = False) -> st.SearchStrategy[float]:
    return st.floats(width=32, allow_nan=allow_nan)


def _floats(n: int, allow_nan: bool = False) -> st.SearchStrategy[tuple[float, ...]]:
    """n float32-representable floats; long vectors come from raw bytes, which is far cheaper
    to generate than hundreds of `st.floats` draws and still covers every exponent."""
    if n <= 24:
        return st.tuples(*[_f32(allow_nan)] * n)

    def unpack(raw: bytes) -> tuple[float, ...]:
        values = struct.unpack(f"<{n}f", raw)
        return values if allow_nan else tuple(0.0 if math.isnan(v) else v for v in values)

    return st.binary(min_size=4 * n, max_size=4 * n).map(unpack)


def _chunked(values: tuple[float, ...], size: int) -> list[tuple[float, ...]]:
    return [values[i : i + size] for i in range(0, len(values), size)]


def _as_link(v: tuple[float, ...]) -> Link:
    return Link(v[0], v[1:10], v[10:13], v[13:16])  # type: ignore[arg-type]


def _as_joint(v: tuple[float, ...]) -> Joint:
    return Joint(v[0:6], v[6:9], v[9:12])  # type: ignore[arg-type]


def _as_motor(v: tuple[float, ...]) -> JointMotorParameters:
    """Modes in wire order; per mode the position PID then the velocity PID (kp, ki, kd, imax)."""
    return JointMotorParameters(
        *(MotorParameter(PID(*v[i : i + 4]), PID(*v[i + 4 : i + 8])) for i in range(0, 40, 8))
    )


def _as_end_effector(v: tuple[float, ...]) -> EndEffector:
    return EndEffector(_as_link(v[0:16]), _as_link(v[16:32]), _as_link(v[32:48]), *v[48:51])


def _records(size: int, count: int, build: Any, allow_nan: bool) -> st.SearchStrategy[tuple]:
    return _floats(size * count, allow_nan).map(
        lambda v: tuple(build(r) for r in _chunked(v, size))
    )


def config_values(address: ConfigurationAddress, allow_nan: bool = False) -> st.SearchStrategy:
    """A value of the Python type `decode_configuration(address, ...)` returns."""
    ip = st.ip_addresses(v=4)
    n = NUM_JOINTS
    strategies: dict[ConfigurationAddress, st.SearchStrategy[Any]] = {
        A.FACTORY_RESET_FLAG: st.booleans(),
        A.IP_METHOD: st.sampled_from(IPMethod),
        A.MANUAL_IP: ip,
        A.DNS: ip,
        A.GATEWAY: ip,
        A.SUBNET: ip,
        A.JOINT_CHARACTERISTICS: _records(6, n, lambda r: JointCharacteristic(*r), allow_nan),
        A.ERROR_STATE: st.sampled_from(ErrorState),
        A.MODES: st.tuples(*[st.sampled_from(Mode)] * n),
        A.END_EFFECTOR: _floats(51, allow_nan).map(_as_end_effector),
        A.JOINT_LIMITS: _records(7, n, lambda r: JointLimit(*r), allow_nan),
        A.MOTOR_PARAMETERS: _records(40, n, _as_motor, allow_nan),
        A.LINKS: _records(16, link_count(n), _as_link, allow_nan),
        A.JOINTS: _records(12, joint_frame_count(n), _as_joint, allow_nan),
    }
    assert set(strategies) == set(ConfigurationAddress), "a configuration address has no strategy"
    return strategies[address]


def joint_inputs(allow_nan: bool = True) -> st.SearchStrategy[JointInput]:
    return st.builds(
        JointInput,
        st.sampled_from(Mode),
        _floats(3, allow_nan),
        st.binary(min_size=3, max_size=3),
    )


def robot_inputs(allow_nan: bool = True) -> st.SearchStrategy[RobotInput]:
    return st.builds(RobotInput, st.tuples(*[joint_inputs(allow_nan)] * NUM_JOINTS))


def robot_outputs(allow_nan: bool = False) -> st.SearchStrategy[RobotOutput]:
    f = _f32(allow_nan)
    return st.builds(
        RobotOutput,
        st.sampled_from(ErrorState),
        st.integers(0, 2**32 - 1),
        st.integers(0, 2**64 - 1),
        st.tuples(*[st.builds(JointOutput, *[f] * 6)] * NUM_JOINTS),
    )


firmware_versions = st.builds(
    FirmwareVersion, st.integers(0, 255), st.integers(0, 255), st.integers(0, 255)
)
log_text = st.text(st.characters(codec="utf-8", exclude_characters="\0"), max_size=200)

BARE_REQUESTS = [SetHomeRequest(), GetLogRequest(), UpdateDefaultEepromRequest(), RebootRequest()]
STATUS_REQUESTS: list[TcpRequest] = [
    SetHomeRequest(),
    SetConfigurationRequest(A.MODES, (Mode.IDLE,) * NUM_JOINTS),
    UpdateDefaultEepromRequest(),
    RebootRequest(),
]
"""The requests a bare `StatusReply` answers."""


def tcp_requests(allow_nan: bool = False) -> st.SearchStrategy[TcpRequest]:
    return st.one_of(
        st.builds(HandshakeRequest, st.ip_addresses(v=4), st.integers(0, 0xFFFF)),
        st.sampled_from(BARE_REQUESTS),
        st.sampled_from(ADDRESSES).map(GetConfigurationRequest),
        st.sampled_from(ADDRESSES).flatmap(
            lambda a: config_values(a, allow_nan).map(lambda v: SetConfigurationRequest(a, v))
        ),
    )


def tcp_exchanges(allow_nan: bool = False) -> st.SearchStrategy[tuple[TcpRequest, TcpReply]]:
    """A request and a reply of the shape that answers it."""
    errors = st.sampled_from(ErrorState)
    return st.one_of(
        st.builds(
            lambda ip, port, e, m, fw: (HandshakeRequest(ip, port), HandshakeReply(e, m, fw)),
            st.ip_addresses(v=4),
            st.integers(0, 0xFFFF),
            errors,
            st.sampled_from(Model),
            firmware_versions,
        ),
        st.tuples(st.sampled_from(STATUS_REQUESTS), errors.map(StatusReply)),
        st.tuples(st.sampled_from(ADDRESSES).map(GetConfigurationRequest), errors.map(StatusReply)),
        st.sampled_from(ADDRESSES).flatmap(
            lambda a: st.builds(
                lambda e, v: (GetConfigurationRequest(a), ConfigurationReply(e, a, v)),
                errors,
                config_values(a, allow_nan),
            )
        ),
        st.tuples(st.just(GetLogRequest()), log_text.map(LogReply)),
    )


def _has_nan(obj: Any) -> bool:
    if isinstance(obj, float):
        return math.isnan(obj)
    if isinstance(obj, tuple | list):
        return any(_has_nan(o) for o in obj)
    if hasattr(obj, "__dataclass_fields__"):
        return any(_has_nan(getattr(obj, f)) for f in obj.__dataclass_fields__)
    return False


# --- TCP requests ----------------------------------------------------------------------------


@settings(max_examples=100)
@given(tcp_requests())
def test_tcp_request_roundtrip(request: TcpRequest) -> None:
    payload = encode_tcp_request(request)
    assert decode_tcp_request(payload) == request
    assert type(decode_tcp_request(payload)) is type(request)


@pytest.mark.parametrize("address", ADDRESSES, ids=lambda a: a.name)
@settings(max_examples=25)
@given(data=st.data())
def test_set_configuration_roundtrip_every_address(
    address: ConfigurationAddress, data: st.DataObject
) -> None:
    value = data.draw(config_values(address))
    request = SetConfigurationRequest(address, value)
    payload = encode_tcp_request(request)
    assert payload[:2] == bytes([2, address])
    decoded = decode_tcp_request(payload)
    assert decoded == request
    assert decode_configuration(address, encode_configuration(address, value)) == value


@pytest.mark.parametrize("address", ADDRESSES, ids=lambda a: a.name)
def test_get_configuration_roundtrip_every_address(address: ConfigurationAddress) -> None:
    request = GetConfigurationRequest(address)
    assert encode_tcp_request(request) == bytes([3, address])
    assert decode_tcp_request(bytes([3, address])) == request


@settings(max_examples=50)
@given(st.ip_addresses(v=4), st.integers(0, 0xFFFF))
def test_handshake_request_layout(ip: IPv4Address, port: int) -> None:
    payload = encode_tcp_request(HandshakeRequest(ip, port))
    assert payload == b"\x00" + ip.packed + struct.pack("<H", port)
    assert decode_tcp_request(payload) == HandshakeRequest(ip, port)


@pytest.mark.parametrize("request_", BARE_REQUESTS, ids=lambda r: type(r).__name__)
def test_bare_request_is_one_command_byte(request_: TcpRequest) -> None:
    payload = encode_tcp_request(request_)
    assert len(payload) == 1
    assert decode_tcp_request(payload) == request_


# --- TCP replies -----------------------------------------------------------------------------


@settings(max_examples=100)
@given(tcp_exchanges())
def test_tcp_reply_roundtrip(exchange: tuple[TcpRequest, TcpReply]) -> None:
    request, reply = exchange
    decoded = decode_tcp_reply(request, encode_tcp_reply(reply))
    assert decoded == reply
    assert type(decoded) is type(reply)


@pytest.mark.parametrize("address", ADDRESSES, ids=lambda a: a.name)
@settings(max_examples=25)
@given(data=st.data())
def test_configuration_reply_roundtrip_every_address(
    address: ConfigurationAddress, data: st.DataObject
) -> None:
    reply = ConfigurationReply(
        data.draw(st.sampled_from(ErrorState)), address, data.draw(config_values(address))
    )
    payload = encode_tcp_reply(reply)
    assert payload[0] == reply.error_state
    assert decode_tcp_reply(GetConfigurationRequest(address), payload) == reply


@settings(max_examples=100)
@given(log_text)
def test_log_reply_roundtrip(text: str) -> None:
    payload = encode_tcp_reply(LogReply(text))
    assert payload.endswith(b"\0")
    assert payload.count(b"\0") == 1
    assert decode_tcp_reply(GetLogRequest(), payload) == LogReply(text)


# --- UDP -------------------------------------------------------------------------------------


@settings(max_examples=100)
@given(robot_inputs(allow_nan=True))
def test_robot_input_roundtrip(request: RobotInput) -> None:
    datagram = encode_udp_request(request)
    assert len(datagram) == robot_input_size()
    decoded = decode_udp_request(datagram)
    assert isinstance(decoded, RobotInput)
    assert decoded.modes == request.modes
    assert [j.padding for j in decoded.joints] == [j.padding for j in request.joints]
    assert encode_udp_request(decoded) == datagram
    if not _has_nan(request):
        assert decoded == request


def test_output_request_roundtrip() -> None:
    assert encode_udp_request(OutputRequest()) == b"\x01"
    assert decode_udp_request(b"\x01") == OutputRequest()


@settings(max_examples=100)
@given(robot_outputs(allow_nan=True))
def test_robot_output_roundtrip(output: RobotOutput) -> None:
    datagram = encode_robot_output(output)
    assert len(datagram) == robot_output_size()
    decoded = decode_robot_output(datagram)
    assert encode_robot_output(decoded) == datagram
    if not _has_nan(output):
        assert decoded == output


# --- bytes level: decode then encode is the identity on valid encodings -----------------------


@settings(max_examples=100)
@given(tcp_requests(allow_nan=True))
def test_tcp_request_bytes_roundtrip(request: TcpRequest) -> None:
    payload = encode_tcp_request(request)
    assert encode_tcp_request(decode_tcp_request(payload)) == payload


@settings(max_examples=100)
@given(tcp_exchanges(allow_nan=True))
def test_tcp_reply_bytes_roundtrip(exchange: tuple[TcpRequest, TcpReply]) -> None:
    request, reply = exchange
    payload = encode_tcp_reply(reply)
    assert encode_tcp_reply(decode_tcp_reply(request, payload)) == payload


def _is_signalling_nan(bits: int) -> bool:
    return (bits >> 23) & 0xFF == 0xFF and bits & 0x7FFFFF != 0 and not bits & 0x400000


_SNAN = b"\x01\x00\x80\x7f"
"""A float32 signalling NaN (exponent all ones, quiet bit 22 clear, payload 1)."""


def _quieten(raw: bytes) -> bytes:
    """Set the quiet bit of every signalling NaN."""
    words = struct.unpack(f"<{len(raw) // 4}I", raw)
    words = tuple(w | 0x400000 if _is_signalling_nan(w) else w for w in words)
    return struct.pack(f"<{len(words)}I", *words)


def _raw_floats(n: int) -> st.SearchStrategy[bytes]:
    """Any n float32 bit patterns except signalling NaNs, which only a robot input keeps (its
    union is uninitialised memory in the vendor driver); outputs and configuration values are
    encoded from Python floats, so they never carry one."""
    return st.binary(min_size=4 * n, max_size=4 * n).map(_quieten)


raw_joint_input = st.builds(
    lambda mode, pad, values: bytes([mode]) + pad + values,
    st.integers(0, max(Mode)),
    st.binary(min_size=3, max_size=3),
    st.one_of(st.binary(min_size=12, max_size=12), st.sampled_from([_SNAN * 3, b"\xff" * 12])),
)


@settings(max_examples=100)
@given(st.lists(raw_joint_input, min_size=NUM_JOINTS, max_size=NUM_JOINTS).map(b"".join))
def test_captured_robot_input_reencodes_byte_for_byte(records: bytes) -> None:
    """Any datagram the firmware accepts, whatever its padding and unused union floats."""
    datagram = b"\x00" + records
    assert encode_udp_request(decode_udp_request(datagram)) == datagram


@settings(max_examples=100)
@given(
    st.sampled_from(ErrorState),
    st.binary(min_size=4, max_size=4),
    st.binary(min_size=8, max_size=8),
    _raw_floats(6 * NUM_JOINTS),
)
def test_any_valid_robot_output_bytes_roundtrip(
    state: ErrorState, output_id: bytes, timestamp: bytes, floats: bytes
) -> None:
    """Any output with zero header padding (the encoder writes zeros; decoding drops it)."""
    datagram = bytes([state]) + output_id + b"\0\0\0\0" + timestamp + floats
    assert encode_robot_output(decode_robot_output(datagram)) == datagram


@pytest.mark.parametrize("address", FLOAT_ADDRESSES, ids=lambda a: a.name)
@settings(max_examples=30)
@given(data=st.data())
def test_any_float_configuration_bytes_roundtrip(
    address: ConfigurationAddress, data: st.DataObject
) -> None:
    raw = data.draw(_raw_floats(FLOAT_COUNT[address]))
    assert encode_configuration(address, decode_configuration(address, raw)) == raw


def test_signalling_nan_in_unused_union_reencodes_byte_for_byte() -> None:
    """Python's float32 unpack/pack quiets an sNaN; the decoder keeps the union's raw bytes."""
    record = b"\x00" + b"\xaa\xbb\xcc" + _SNAN * 3  # idle: every float is don't-care
    datagram = b"\x00" + record * NUM_JOINTS
    assert encode_udp_request(decode_udp_request(datagram)) == datagram


def test_changed_values_are_encoded_not_the_captured_bytes() -> None:
    """The raw union is reused only while it still holds the values: an edit is sent."""
    record = b"\x01" + b"\x00\x00\x00" + _SNAN * 3
    decoded = decode_udp_request(b"\x00" + record * NUM_JOINTS)
    assert isinstance(decoded, RobotInput)
    edited = dataclasses.replace(decoded.joints[0], values=(1.0, 2.0, 3.0))
    datagram = encode_udp_request(RobotInput((edited, *decoded.joints[1:])))
    assert datagram[1:17] == b"\x01\x00\x00\x00" + struct.pack("<3f", 1.0, 2.0, 3.0)
    assert datagram[17:] == record * (NUM_JOINTS - 1)


# --- framing ---------------------------------------------------------------------------------


def _chunks(stream: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({0, len(stream), *(c % (len(stream) + 1) for c in cuts)})
    return [stream[a:b] for a, b in itertools.pairwise(points)]


payloads = st.lists(
    st.one_of(st.binary(max_size=64), st.binary(min_size=1000, max_size=MAX_FRAME)),
    max_size=12,
)


@settings(max_examples=100)
@given(payloads, st.lists(st.integers(0, 2**20), max_size=40))
def test_frame_decoder_reassembles_any_chunking(messages: list[bytes], cuts: list[int]) -> None:
    stream = b"".join(frame(m) for m in messages)
    decoder = FrameDecoder()
    out: list[bytes] = []
    for chunk in _chunks(stream, cuts):
        out += list(decoder.feed(chunk))
    assert out == messages
    assert decoder.pending == 0


@settings(max_examples=100)
@given(payloads.filter(bool), st.data())
def test_frame_decoder_holds_an_incomplete_frame(
    messages: list[bytes], data: st.DataObject
) -> None:
    stream = b"".join(frame(m) for m in messages)
    last = len(frame(messages[-1]))
    cut = data.draw(st.integers(len(stream) - last, len(stream) - 1))
    decoder = FrameDecoder()
    assert list(decoder.feed(stream[:cut])) == messages[:-1]
    assert decoder.pending == cut - (len(stream) - last)
    assert list(decoder.feed(stream[cut:])) == messages[-1:]
    assert decoder.pending == 0


@settings(max_examples=100)
@given(tcp_requests())
def test_framed_request_stream_decodes(request: TcpRequest) -> None:
    stream = frame(encode_tcp_request(request)) * 3
    decoder = FrameDecoder()
    got = [decode_tcp_request(p) for b in stream for p in decoder.feed(bytes([b]))]
    assert got == [request] * 3
