"""Golden vectors: the codec against bytes the unmodified vendor driver put on the wire.

`tests/vectors/driver-1.11.0.json` was recorded by `python -m tests.vectors.capture`, which
ran trossen_arm 1.11.0 against a fake controller. Each record carries what the script
commanded (or, for reads, what the vendor driver itself decoded from the reply), so these
tests check the codec's *meaning* as well as its byte-exact round trip, without needing the
vendor driver installed.
"""

from __future__ import annotations

import dataclasses
import enum
import itertools
import json
import struct
from collections.abc import Iterator
from ipaddress import IPv4Address
from pathlib import Path
from typing import Any

import pytest

from protocol.wire import (
    ERROR_INFORMATION,
    ConfigurationAddress,
    ConfigurationReply,
    ErrorState,
    GetConfigurationRequest,
    GetLogRequest,
    HandshakeReply,
    HandshakeRequest,
    LogReply,
    Mode,
    Model,
    RebootRequest,
    RobotInput,
    RobotOutput,
    SetConfigurationRequest,
    StatusReply,
    TcpCommand,
    TcpRequest,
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

VECTORS = Path(__file__).parent / "vectors" / "driver-1.11.0.json"
DESCRIPTION = Path(__file__).parents[1] / "protocol" / "data" / "wxai_v0.json"
DOC: dict[str, Any] = json.loads(VECTORS.read_text())
RECORDS: list[dict[str, Any]] = DOC["records"]
STEPS: dict[str, dict[str, Any]] = DOC["steps"]
TRAJECTORIES = [label for label, c in STEPS.items() if "goals" in c]


def _id(r: dict[str, Any]) -> str:
    seq = f"#{r['seq']}" if "seq" in r else ""
    return f"{r['label']}:{r['message']}{seq}"


def select(
    channel: str | None = None, direction: str | None = None, label: str | None = None
) -> list[dict[str, Any]]:
    return [
        r
        for r in RECORDS
        if (channel is None or r["channel"] == channel)
        and (direction is None or r["direction"] == direction)
        and (label is None or r["label"] == label)
    ]


def tcp_exchanges() -> Iterator[tuple[dict[str, Any], dict[str, Any]]]:
    """(request, reply) records. TCP is strictly request/reply, one connection at a time."""
    request: dict[str, Any] | None = None
    for r in select("tcp"):
        if r["direction"] == "to_controller":
            request = r
        else:
            assert request is not None, f"reply without request: {_id(r)}"
            yield request, r
            request = None


EXCHANGES = list(tcp_exchanges())


def exchanges(label: str) -> list[tuple[TcpRequest, bytes]]:
    return [(decode_tcp_request(_hex(q)), _hex(a)) for q, a in EXCHANGES if q["label"] == label]


def udp_pairs(label: str) -> list[tuple[dict[str, Any], RobotInput, RobotOutput]]:
    """(record, decoded input, decoded output) per kept datagram, in seq order."""
    inputs = {r["seq"]: r for r in select("udp", "to_controller", label)}
    outputs = {r["seq"]: r for r in select("udp", "to_driver", label)}
    assert inputs.keys() == outputs.keys()
    out = []
    for seq in sorted(inputs):
        request = decode_udp_request(_hex(inputs[seq]))
        assert isinstance(request, RobotInput)
        out.append((inputs[seq], request, decode_robot_output(_hex(outputs[seq]))))
    return out


def _hex(r: dict[str, Any]) -> bytes:
    return bytes.fromhex(r["hex"])


def f32(x: float) -> float:
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


def plain(value: Any) -> Any:
    """Codec values as the capture's plain data: dicts, lists, ints, strings."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, enum.Enum):
        return int(value.value)
    if isinstance(value, IPv4Address):
        return str(value)
    if isinstance(value, tuple | list):
        return [plain(v) for v in value]
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    return value


def assert_f32_equal(got: Any, expected: Any, path: str = "value") -> None:
    """`got` (decoded from float32) equals `expected` (commanded doubles) rounded to float32."""
    if isinstance(expected, dict):
        assert isinstance(got, dict), f"{path}: expected a record, got {got!r}"
        assert got.keys() == expected.keys(), f"{path}: fields {sorted(got)} != {sorted(expected)}"
        for k in expected:
            assert_f32_equal(got[k], expected[k], f"{path}.{k}")
    elif isinstance(expected, list):
        assert isinstance(got, list) and len(got) == len(expected), f"{path}: {got!r}"
        for i, (g, e) in enumerate(zip(got, expected, strict=True)):
            assert_f32_equal(g, e, f"{path}[{i}]")
    elif isinstance(expected, bool) or not isinstance(expected, float):
        assert got == expected, f"{path}: expected {expected!r}, got {got!r}"
    else:
        assert got == f32(expected), f"{path}: expected f32({expected!r}), got {got!r}"


def wire_view(address: int, value: Any) -> Any:
    """The commanded or driver-side value as far as it travels on the wire."""
    if address == ConfigurationAddress.END_EFFECTOR:
        return {k: v for k, v in value.items() if k != "t_flange_tool"}  # driver-side only
    return value


# --- byte-exact round trips -------------------------------------------------------------


@pytest.mark.parametrize("r", select("tcp", "to_controller"), ids=_id)
def test_tcp_request_round_trip(r: dict[str, Any]) -> None:
    payload = _hex(r)
    assert encode_tcp_request(decode_tcp_request(payload)) == payload


@pytest.mark.parametrize("pair", EXCHANGES, ids=lambda p: _id(p[1]))
def test_tcp_reply_round_trip(pair: tuple[dict[str, Any], dict[str, Any]]) -> None:
    request, payload = decode_tcp_request(_hex(pair[0])), _hex(pair[1])
    assert encode_tcp_reply(decode_tcp_reply(request, payload)) == payload


@pytest.mark.parametrize("r", select("udp", "to_controller"), ids=_id)
def test_udp_request_round_trip(r: dict[str, Any]) -> None:
    """Includes the driver's uninitialised padding and unused union floats."""
    datagram = _hex(r)
    assert encode_udp_request(decode_udp_request(datagram)) == datagram


@pytest.mark.parametrize("r", select("udp", "to_driver"), ids=_id)
def test_robot_output_round_trip(r: dict[str, Any]) -> None:
    datagram = _hex(r)
    assert encode_robot_output(decode_robot_output(datagram)) == datagram


# --- meaning ------------------------------------------------------------------------------


@pytest.mark.parametrize("label", ["configure", "clear_error"])
def test_handshake(label: str) -> None:
    ((request, reply),) = [(q, a) for q, a in exchanges(label) if isinstance(q, HandshakeRequest)]
    assert request.client_ip == IPv4Address("127.0.0.1")
    ports = {r["peer_port"] for r in select("udp", "to_controller", label)}
    assert ports == {request.udp_port}, "the handshake names the driver's UDP source port"
    decoded = decode_tcp_reply(request, reply)
    assert isinstance(decoded, HandshakeReply)
    assert decoded.model == Model.WXAI_V0
    assert [decoded.firmware.major, decoded.firmware.minor, decoded.firmware.patch] == STEPS[
        "configure"
    ]["firmware"]
    expected = ErrorState.JOINT_LIMIT_EXCEEDED if label == "clear_error" else ErrorState.NONE
    assert decoded.error_state == expected


def test_configure_sequence() -> None:
    """configure(): handshake, read joint limits, all idle, first UDP input, end effector."""
    requests = [q for q, _ in exchanges("configure")]
    assert [type(q) for q in requests] == [
        HandshakeRequest,
        GetConfigurationRequest,
        SetConfigurationRequest,
        SetConfigurationRequest,
    ]
    assert [getattr(q, "address", None) for q in requests[1:]] == [
        ConfigurationAddress.JOINT_LIMITS,
        ConfigurationAddress.MODES,
        ConfigurationAddress.END_EFFECTOR,
    ]
    _, modes, end_effector = requests[1:]
    assert isinstance(modes, SetConfigurationRequest)
    assert isinstance(end_effector, SetConfigurationRequest)
    assert plain(modes.value) == STEPS["configure"]["modes"]
    commanded = STEPS["configure"]["end_effector"]
    assert_f32_equal(plain(end_effector.value), wire_view(9, commanded))
    ((_, robot_input, _),) = udp_pairs("configure")
    assert plain(robot_input.modes) == STEPS["configure"]["modes"]


SET_LABELS = [label for label, c in STEPS.items() if label.startswith("set_") and "value" in c]


@pytest.mark.parametrize("label", SET_LABELS)
def test_set_configuration_value(label: str) -> None:
    commanded = STEPS[label]
    ((request, reply),) = exchanges(label)
    assert isinstance(request, SetConfigurationRequest)
    assert request.address == commanded["address"]
    assert_f32_equal(plain(request.value), wire_view(request.address, commanded["value"]))
    assert decode_tcp_reply(request, reply) == StatusReply(ErrorState.NONE)


GET_LABELS = [label for label, c in STEPS.items() if label.startswith("get_") and "address" in c]


@pytest.mark.parametrize("label", GET_LABELS)
def test_get_configuration_reply_as_the_driver_decoded_it(label: str) -> None:
    commanded = STEPS[label]
    ((request, reply),) = exchanges(label)
    assert request == GetConfigurationRequest(ConfigurationAddress(commanded["address"]))
    decoded = decode_tcp_reply(request, reply)
    assert isinstance(decoded, ConfigurationReply)
    assert decoded.error_state == ErrorState.NONE
    driver_value = commanded["driver_value"]
    if request.address == ConfigurationAddress.ERROR_STATE:
        assert ERROR_INFORMATION[decoded.value] == driver_value
    else:
        assert_f32_equal(plain(decoded.value), wire_view(request.address, driver_value))


def test_reads_after_set_echo_what_was_set() -> None:
    """The capture server echoes writes; the driver read back exactly the written values."""
    for label in SET_LABELS:
        name = label.removeprefix("set_")
        expected = wire_view(STEPS[label]["address"], STEPS[label]["value"])
        got = wire_view(STEPS[label]["address"], STEPS[f"get_{name}_after_set"]["driver_value"])
        assert_f32_equal(got, expected, label)


MODE_LABELS = [label for label in STEPS if label.startswith("set_all_modes_")]


@pytest.mark.parametrize("label", MODE_LABELS)
def test_set_all_modes(label: str) -> None:
    modes = STEPS[label]["modes"]
    ((request, _),) = exchanges(label)
    assert request == SetConfigurationRequest(
        ConfigurationAddress.MODES, tuple(Mode(m) for m in modes)
    )
    for _, robot_input, _ in udp_pairs(label):
        assert plain(robot_input.modes) == modes


@pytest.mark.parametrize("label", TRAJECTORIES)
def test_trajectory_ends_at_goal(label: str) -> None:
    commanded = STEPS[label]
    pairs = udp_pairs(label)
    record, final, _ = pairs[-1]
    assert record["seq"] == record["count"] - 1, "the last distinct datagram was kept"
    for _, robot_input, _ in pairs:
        assert plain(robot_input.modes) == commanded["modes"]
    for i, (joint, goal) in enumerate(zip(final.joints, commanded["goals"], strict=True)):
        assert joint.values[0] == pytest.approx(f32(goal), abs=1e-6), f"joint {i}"
        assert joint.feedforward_velocity == pytest.approx(0.0, abs=1e-6), f"joint {i}"
        assert joint.feedforward_acceleration == pytest.approx(0.0, abs=1e-6), f"joint {i}"


@pytest.mark.parametrize("label", TRAJECTORIES)
def test_trajectory_midway(label: str) -> None:
    """Mid-trajectory datagrams move towards the goal; interpolated feed-forward is non-zero."""
    commanded = STEPS[label]
    pairs = udp_pairs(label)
    middle = pairs[1:-1]
    assert len(middle) >= 3, "a few mid-trajectory datagrams were kept"
    goals = commanded["goals"]
    for i, goal in enumerate(goals):
        distance = [abs(p[1].joints[i].values[0] - goal) for p in pairs]
        assert all(b <= a + 1e-6 for a, b in itertools.pairwise(distance)), (
            f"joint {i} moves away from its goal: {distance}"
        )
    quantity = commanded["quantity"]
    for record, robot_input, _ in middle:
        at = f"{label}#{record['seq']}"
        for i, joint in enumerate(robot_input.joints):
            if quantity == "position" and goals[i] != commanded["start_positions"][i]:
                assert joint.position == joint.values[0]
                assert joint.feedforward_velocity != 0.0, f"{at} joint {i}"
                assert joint.feedforward_acceleration != 0.0, f"{at} joint {i}"
            elif quantity == "velocity":
                assert joint.velocity == joint.values[0]
                assert joint.feedforward_acceleration != 0.0, f"{at} joint {i}"
            elif quantity in ("effort", "external_effort"):
                assert joint.effort == joint.values[0]
                lo, hi = sorted((0.0, goals[i]))
                assert lo < joint.effort < hi, f"{at} joint {i}: {joint.effort}"


@pytest.mark.parametrize("label", TRAJECTORIES)
def test_robot_output_follows_input(label: str) -> None:
    """The capture server echoed each command into its output: decoding both must agree."""
    field = {
        "position": "position",
        "velocity": "velocity",
        "external_effort": "external_effort",
        "effort": "effort",
    }[STEPS[label]["quantity"]]
    for _, robot_input, output in udp_pairs(label):
        assert output.error_state == ErrorState.NONE
        for j_in, j_out in zip(robot_input.joints, output.joints, strict=True):
            assert getattr(j_out, field) == j_in.values[0]


def test_error_state_in_robot_output_makes_the_driver_fetch_the_log() -> None:
    ((_, _, output),) = udp_pairs("get_log")
    assert output.error_state == STEPS["get_log"]["error_state"]
    ((request, reply),) = exchanges("get_log")
    assert request == GetLogRequest()
    decoded = decode_tcp_reply(request, reply)
    assert isinstance(decoded, LogReply)
    assert decoded.text == STEPS["get_log"]["log"]
    assert STEPS["get_log"]["log"].strip() in STEPS["command_while_error"]["raised"]


def test_clear_error_writes_error_state_none() -> None:
    writes = [
        q
        for q, _ in exchanges("clear_error")
        if isinstance(q, SetConfigurationRequest) and q.address == ConfigurationAddress.ERROR_STATE
    ]
    assert writes == [SetConfigurationRequest(ConfigurationAddress.ERROR_STATE, ErrorState.NONE)]


def test_cleanup_reboots() -> None:
    requests = [q for q, _ in exchanges("cleanup_reboot")]
    assert requests[-1] == RebootRequest()
    assert requests[0] == SetConfigurationRequest(
        ConfigurationAddress.MODES, (Mode.IDLE,) * len(STEPS["cleanup_reboot"]["modes"])
    )


def test_capture_covers_the_protocol() -> None:
    """Every address written and read, every mode sent; set_home and update_default_eeprom
    have no driver API in 1.11.0, so they cannot appear."""
    requests = [decode_tcp_request(_hex(r)) for r in select("tcp", "to_controller")]
    commands = {TcpCommand(_hex(r)[0]) for r in select("tcp", "to_controller")}
    assert commands == set(TcpCommand) - {TcpCommand.SET_HOME, TcpCommand.UPDATE_DEFAULT_EEPROM}
    written = {q.address for q in requests if isinstance(q, SetConfigurationRequest)}
    read = {q.address for q in requests if isinstance(q, GetConfigurationRequest)}
    assert written == set(ConfigurationAddress)
    assert read == set(ConfigurationAddress)
    modes = set()
    for r in select("udp", "to_controller"):
        request = decode_udp_request(_hex(r))
        assert isinstance(request, RobotInput)
        modes |= set(request.modes)
    assert modes == set(Mode)


# --- the description file against the wire -------------------------------------------------

# Reads before any write: the capture server answered them with the vendor's standard values.
STANDARD_READS = {
    "get_links": lambda d: d["links"],
    "get_joints": lambda d: d["joints"],
    "get_motor_parameters": lambda d: d["motor_parameters"]["wxai_v0_default"],
    "get_end_effector": lambda d: d["end_effectors"]["wxai_v0_follower"],
    "get_joint_limits": lambda d: d["joint_limits"],
}


@pytest.mark.parametrize("label", list(STANDARD_READS))
def test_description_encodes_to_the_standard_values(label: str) -> None:
    """protocol/data/wxai_v0.json, decoded and re-encoded, is what was served from the vendor
    module's own tables."""
    ((request, reply),) = exchanges(label)
    assert isinstance(request, GetConfigurationRequest)
    value = decode_configuration(request.address, reply[1:])
    data = STANDARD_READS[label](json.loads(DESCRIPTION.read_text()))
    if isinstance(data, list):
        data = [{k: v for k, v in d.items() if k != "name"} for d in data]
    assert_f32_equal(plain(value), wire_view(request.address, data))
    assert encode_configuration(request.address, value) == reply[1:]
