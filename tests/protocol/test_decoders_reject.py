"""Decoders on hostile bytes: a value or a `ProtocolError`, never another exception, never a hang.

Besides uniformly random bytes, each decoder gets "near misses": a valid leading byte followed
by garbage, and garbage of exactly the size the protocol fixes, so the checks past the length
test are reached too.
"""

from __future__ import annotations

import contextlib
import struct
from datetime import timedelta
from ipaddress import IPv4Address
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.errors import ProtocolError, UnknownValue, WrongLength
from protocol.wire import (
    MAX_FRAME,
    NUM_JOINTS,
    ConfigurationAddress,
    FrameDecoder,
    FrameTooLarge,
    GetConfigurationRequest,
    GetLogRequest,
    HandshakeRequest,
    Mode,
    RebootRequest,
    SetConfigurationRequest,
    SetHomeRequest,
    TcpCommand,
    TcpRequest,
    UdpCommand,
    UnknownConfigurationAddress,
    UnknownMode,
    UnknownUdpCommand,
    UpdateDefaultEepromRequest,
    decode_configuration,
    decode_robot_output,
    decode_tcp_reply,
    decode_tcp_request,
    decode_udp_request,
    encode_udp_request,
    frame,
    robot_input_size,
    robot_output_size,
)
from protocol.wire.realtime import JointInput, RobotInput

A = ConfigurationAddress
FUZZ = settings(max_examples=40, deadline=timedelta(milliseconds=500))
"""Random inputs per decoder; the deadline turns a hang or a quadratic blow-up into a failure."""

CONFIG_SIZES = {
    A.FACTORY_RESET_FLAG: 1,
    A.IP_METHOD: 1,
    A.MANUAL_IP: 4,
    A.DNS: 4,
    A.GATEWAY: 4,
    A.SUBNET: 4,
    A.JOINT_CHARACTERISTICS: 6 * 4 * NUM_JOINTS,
    A.ERROR_STATE: 1,
    A.MODES: NUM_JOINTS,
    A.END_EFFECTOR: 3 * 64 + 12,
    A.JOINT_LIMITS: 7 * 4 * NUM_JOINTS,
    A.MOTOR_PARAMETERS: 40 * 4 * NUM_JOINTS,
    A.LINKS: 64 * (NUM_JOINTS + 2),
    A.JOINTS: 48 * (NUM_JOINTS + 1),
}
"""The value size of each address, written out independently of `protocol.wire.config`."""

REQUEST_KINDS: list[TcpRequest] = [
    HandshakeRequest(IPv4Address("192.168.1.10"), 50000),
    SetHomeRequest(),
    SetConfigurationRequest(A.MODES, (Mode.IDLE,) * NUM_JOINTS),
    *(GetConfigurationRequest(a) for a in ConfigurationAddress),
    GetLogRequest(),
    UpdateDefaultEepromRequest(),
    RebootRequest(),
]


def _request_id(r: TcpRequest) -> str:
    name = type(r).__name__
    return f"{name}[{r.address.name}]" if isinstance(r, GetConfigurationRequest) else name


def garbage(*sizes: int, prefixes: tuple[bytes, ...] = ()) -> st.SearchStrategy[bytes]:
    """Random bytes, random bytes of exactly `sizes`, and `prefixes` followed by random bytes."""
    options: list[st.SearchStrategy[bytes]] = [st.binary(max_size=2000)]
    if sizes:
        options.append(st.sampled_from(sizes).flatmap(lambda n: st.binary(min_size=n, max_size=n)))
    if prefixes:
        options.append(
            st.builds(
                lambda p, tail: p + tail,
                st.sampled_from(prefixes),
                st.one_of(
                    st.binary(max_size=2000),
                    st.sampled_from(sizes or (0,)).flatmap(
                        lambda n: st.binary(min_size=n, max_size=n)
                    ),
                ),
            )
        )
    return st.one_of(options)


def value_or_protocol_error(decode: Any, *args: Any) -> None:
    with contextlib.suppress(ProtocolError):
        decode(*args)


TCP_REQUEST_PREFIXES = tuple(
    [bytes([c]) for c in TcpCommand]
    + [
        bytes([c, a])
        for c in (TcpCommand.SET_CONFIGURATION, TcpCommand.GET_CONFIGURATION)
        for a in A
    ]
)


@FUZZ
@given(garbage(0, 1, 2, 6, 7, 8, prefixes=TCP_REQUEST_PREFIXES))
def test_decode_tcp_request_only_raises_protocol_error(data: bytes) -> None:
    value_or_protocol_error(decode_tcp_request, data)


@pytest.mark.parametrize("request_", REQUEST_KINDS, ids=_request_id)
@FUZZ
@given(data=st.data())
def test_decode_tcp_reply_only_raises_protocol_error(
    request_: TcpRequest, data: st.DataObject
) -> None:
    sizes = (0, 1, 5)
    if isinstance(request_, GetConfigurationRequest):
        sizes += (1 + CONFIG_SIZES[request_.address],)
    payload = data.draw(garbage(*sizes, prefixes=(b"\x00",)))
    value_or_protocol_error(decode_tcp_reply, request_, payload)


joint_records = st.lists(
    st.builds(
        lambda m, rest: bytes([m]) + rest, st.integers(0, 6), st.binary(min_size=15, max_size=15)
    ),
    min_size=NUM_JOINTS,
    max_size=NUM_JOINTS,
).map(lambda js: b"\x00" + b"".join(js))


@FUZZ
@given(st.one_of(garbage(0, 1, 2, robot_input_size(), prefixes=(b"\x00", b"\x01")), joint_records))
def test_decode_udp_request_only_raises_protocol_error(data: bytes) -> None:
    value_or_protocol_error(decode_udp_request, data)


@FUZZ
@given(garbage(robot_output_size(), prefixes=(b"\x00",)))
def test_decode_robot_output_only_raises_protocol_error(data: bytes) -> None:
    value_or_protocol_error(decode_robot_output, data)


@pytest.mark.parametrize("address", list(ConfigurationAddress), ids=lambda a: a.name)
@FUZZ
@given(data=st.data())
def test_decode_configuration_only_raises_protocol_error(
    address: ConfigurationAddress, data: st.DataObject
) -> None:
    size = CONFIG_SIZES[address]
    value_or_protocol_error(decode_configuration, address, data.draw(garbage(0, size - 1, size)))


@pytest.mark.parametrize("address", list(ConfigurationAddress), ids=lambda a: a.name)
def test_configuration_sizes_are_the_documented_ones(address: ConfigurationAddress) -> None:
    """The size table above is what the decoder accepts (so the fuzz reaches past the length)."""
    size = CONFIG_SIZES[address]
    value = b"\x00" * size  # zero bytes decode for every address (flag 0, mode idle, 0.0, ...)
    decode_configuration(address, value)
    for wrong in (size - 1, size + 1):
        with pytest.raises(WrongLength):
            decode_configuration(address, b"\x00" * wrong)


@FUZZ
@given(st.lists(st.binary(max_size=300), max_size=20))
def test_frame_decoder_only_raises_protocol_error(chunks: list[bytes]) -> None:
    decoder = FrameDecoder()
    for chunk in chunks:
        try:
            list(decoder.feed(chunk))
        except FrameTooLarge:
            assert decoder.pending == 0


# --- specific rejections -----------------------------------------------------------------------


WRONG_LENGTHS: list[tuple[Any, ...]] = [
    (decode_tcp_request, (b"",), "tcp command"),
    (decode_tcp_request, (b"\x00\x0a\x00\x00",), "handshake request"),
    (decode_tcp_request, (b"\x01\x00",), "set_home request"),
    (decode_tcp_request, (b"\x04\xff",), "get_log request"),
    (decode_tcp_request, (b"\x05\x01\x02",), "update_default_eeprom request"),
    (decode_tcp_request, (b"\x06\x06",), "reboot request"),
    (decode_tcp_request, (b"\x03",), "configuration address"),
    (decode_tcp_request, (b"\x03\x08\x00",), "get_configuration request"),
    (decode_tcp_request, (b"\x02\x08\x01\x01",), "modes", b"\x01\x01"),
    (decode_tcp_request, (b"\x02\x02\x0a\x00\x00",), "manual_ip", b"\x0a\x00\x00"),
    (decode_udp_request, (b"",), "udp datagram"),
    (decode_udp_request, (b"\x01\x00",), "get_robot_output request"),
    (decode_udp_request, (b"\x00" * 17,), "robot input"),
    (decode_robot_output, (b"\x00" * 17,), "robot output"),
    (decode_configuration, (A.LINKS, b"\x00" * 64), "links"),
    (decode_configuration, (A.FACTORY_RESET_FLAG, b""), "factory_reset_flag"),
    (decode_tcp_reply, (HandshakeRequest(IPv4Address("10.0.0.1"), 1), b"\x00\x00"), "handshake"),
    (decode_tcp_reply, (SetHomeRequest(), b"\x00\x00"), "status reply"),
    (decode_tcp_reply, (SetHomeRequest(), b""), "reply error state"),
    (decode_tcp_reply, (GetLogRequest(), b"no terminator"), "log reply"),
    (decode_tcp_reply, (GetConfigurationRequest(A.JOINTS), b"\x00\x01\x02"), "joints", b"\x01\x02"),
]


@pytest.mark.parametrize("case", WRONG_LENGTHS, ids=[c[2] for c in WRONG_LENGTHS])
def test_wrong_length_names_the_field_and_shows_hex(case: tuple[Any, ...]) -> None:
    """A configuration value's error shows the value's bytes (after command and address)."""
    decode, args, field = case[:3]
    data: bytes = case[3] if len(case) > 3 else args[-1]
    with pytest.raises(WrongLength) as caught:
        decode(*args)
    exc = caught.value
    assert isinstance(exc, ProtocolError)
    assert field in str(exc)
    assert field in exc.field
    assert exc.length == len(data)
    assert f"[{data[:32].hex(' ')}" in str(exc)
    assert f"got {len(data)}" in str(exc)


def test_wrong_length_truncates_a_long_payload() -> None:
    data = bytes(range(256)) * 4
    with pytest.raises(WrongLength) as caught:
        decode_robot_output(data)
    message = str(caught.value)
    assert data[:32].hex(" ") in message
    assert "(+992 bytes)" in message
    assert len(message) < 200


def test_unknown_tcp_command() -> None:
    for command in range(len(TcpCommand), 256):
        payload = bytes([command, 1, 2])
        with pytest.raises(UnknownValue) as caught:
            decode_tcp_request(payload)
        assert caught.value.value == command
        assert "tcp command" in str(caught.value)
        assert payload.hex(" ") in str(caught.value)


@pytest.mark.parametrize("size", [1, 2, robot_input_size()])
def test_unknown_udp_command(size: int) -> None:
    for command in range(len(UdpCommand), 256):
        datagram = bytes([command]) + bytes(size - 1)
        with pytest.raises(UnknownUdpCommand) as caught:
            decode_udp_request(datagram)
        assert isinstance(caught.value, UnknownValue)
        assert isinstance(caught.value, ProtocolError)
        assert caught.value.value == command, command


@settings(max_examples=60)
@given(st.integers(max(Mode) + 1, 255), st.integers(0, NUM_JOINTS - 1))
def test_unknown_mode_names_the_joint(mode: int, joint: int) -> None:
    datagram = bytearray(encode_udp_request(RobotInput((JointInput.idle(),) * NUM_JOINTS)))
    datagram[1 + 16 * joint] = mode
    with pytest.raises(UnknownMode) as caught:
        decode_udp_request(bytes(datagram))
    assert caught.value.joint == joint
    assert caught.value.value == mode
    assert f"joint {joint} mode" in str(caught.value)
    assert isinstance(caught.value, ProtocolError)


def test_unknown_mode_reports_the_first_bad_joint() -> None:
    datagram = bytearray(encode_udp_request(RobotInput((JointInput.idle(),) * NUM_JOINTS)))
    datagram[1 + 16 * 2] = 9
    datagram[1 + 16 * 5] = 7
    with pytest.raises(UnknownMode) as caught:
        decode_udp_request(bytes(datagram))
    assert (caught.value.joint, caught.value.value) == (2, 9)


@pytest.mark.parametrize("command", [TcpCommand.GET_CONFIGURATION, TcpCommand.SET_CONFIGURATION])
def test_unknown_configuration_address(command: TcpCommand) -> None:
    for address in range(len(ConfigurationAddress), 256):
        with pytest.raises(UnknownConfigurationAddress) as caught:
            decode_tcp_request(bytes([command, address]) + b"\x00" * 4)
        assert caught.value.value == address
        assert isinstance(caught.value, UnknownValue)


def test_unknown_configuration_address_without_a_value() -> None:
    with pytest.raises(UnknownConfigurationAddress) as caught:
        decode_tcp_request(bytes([TcpCommand.GET_CONFIGURATION, 14]))
    assert caught.value.value == 14
    assert "configuration address" in str(caught.value)


@pytest.mark.parametrize(
    ("address", "value", "bad"),
    [
        (A.FACTORY_RESET_FLAG, b"\x02", 2),
        (A.IP_METHOD, b"\x02", 2),
        (A.ERROR_STATE, b"\x11", 17),
        (A.MODES, b"\x00\x01\x02\x03\x04\x05\x00", 5),
    ],
    ids=lambda x: x.name if isinstance(x, A) else None,
)
def test_unknown_enumerated_configuration_value(
    address: ConfigurationAddress, value: bytes, bad: int
) -> None:
    with pytest.raises(UnknownValue) as caught:
        decode_configuration(address, value)
    assert caught.value.value == bad
    assert address.name.lower() in str(caught.value)


def test_unknown_error_state_and_model_in_replies() -> None:
    with pytest.raises(UnknownValue) as caught:
        decode_tcp_reply(SetHomeRequest(), b"\x11")
    assert caught.value.value == 17
    with pytest.raises(UnknownValue) as caught:
        decode_tcp_reply(HandshakeRequest(IPv4Address("10.0.0.1"), 1), b"\x00\x03\x01\x0b\x00")
    assert (caught.value.field, caught.value.value) == ("model", 3)
    output = bytearray(robot_output_size())
    output[0] = 200
    with pytest.raises(UnknownValue) as caught:
        decode_robot_output(bytes(output))
    assert caught.value.value == 200


@pytest.mark.parametrize("length", [MAX_FRAME + 1, 0x8000, 0xFFFF])
def test_frame_too_large(length: int) -> None:
    decoder = FrameDecoder()
    with pytest.raises(FrameTooLarge) as caught:
        list(decoder.feed(struct.pack("<H", length) + b"\x00" * 10))
    assert isinstance(caught.value, ProtocolError)
    assert str(length) in str(caught.value)
    assert decoder.pending == 0


def test_frame_too_large_after_good_frames_and_split_prefix() -> None:
    decoder = FrameDecoder(max_frame=16)
    assert list(decoder.feed(frame(b"ok") + b"\x11")) == [b"ok"]
    with pytest.raises(FrameTooLarge):
        list(decoder.feed(b"\x00"))  # 0x0011 = 17 > 16, known once both bytes are in


def test_frame_of_exactly_max_frame_is_accepted() -> None:
    payload = bytes(MAX_FRAME)
    assert list(FrameDecoder().feed(frame(payload))) == [payload]


def test_frame_refuses_a_payload_beyond_u16() -> None:
    with pytest.raises(ValueError, match="u16"):
        frame(bytes(0x10000))
