"""The lab control plane: typed parsing of msgpack maps, and the incremental stream decoder."""

from __future__ import annotations

import contextlib
import itertools
import math
from typing import Any

import msgpack
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from protocol.errors import ProtocolError
from protocol.lab import (
    DIRECTIONS,
    DISTRIBUTIONS,
    FAULT_KINDS,
    LOSS_MODELS,
    OPS,
    TOPICS,
    WATCHDOG_ACTIONS,
    AdvanceRequest,
    DisturbanceRequest,
    FaultRequest,
    GetImpairmentRequest,
    ImpairmentSpec,
    LabError,
    LabRequest,
    LabStream,
    PayloadRequest,
    ResetRequest,
    SetImpairmentRequest,
    StatusRequest,
    SubscribeRequest,
    WatchdogRequest,
    error_reply,
    ok_reply,
    pack,
    parse_request,
    request_to_dict,
)
from protocol.settings import JITTER_MS, LATENCY_MS, PAYLOAD_KG, WATCHDOG_MS

NAN, INF = math.nan, math.inf


def over_msgpack(obj: Any) -> Any:
    """What the daemon sees of `obj` after the wire (tuples become lists, bin stays bytes)."""
    return msgpack.unpackb(pack(obj), raw=False, strict_map_key=False)


# --- well-formed maps ------------------------------------------------------------------------

WELL_FORMED: list[tuple[dict[str, Any], LabRequest]] = [
    ({"op": "status"}, StatusRequest()),
    ({"op": "status", "arm": 1, "id": 7, "token": "s3cret"}, StatusRequest(1)),
    ({"op": "status", "arm": "192.168.1.2"}, StatusRequest("192.168.1.2")),
    ({"op": "get_impairment", "arm": 0}, GetImpairmentRequest(0)),
    ({"op": "set_impairment"}, SetImpairmentRequest(ImpairmentSpec(), "both")),
    (
        {
            "op": "set_impairment",
            "direction": "uplink",
            "impairment": {
                "delay_ms": 20,
                "jitter_ms": 5.5,
                "distribution": "normal",
                "correlation_pct": 25,
                "loss_pct": 1.5,
                "duplicate_pct": 0.1,
                "reorder": True,
            },
        },
        SetImpairmentRequest(
            ImpairmentSpec(
                delay_ms=20.0,
                jitter_ms=5.5,
                distribution="normal",
                correlation_pct=25.0,
                loss_pct=1.5,
                duplicate_pct=0.1,
                reorder=True,
            ),
            "uplink",
        ),
    ),
    (
        {
            "op": "set_impairment",
            "direction": "downlink",
            "arm": 1,
            "impairment": {
                "loss_model": "gilbert_elliott",
                "ge_p_pct": 1,
                "ge_r_pct": 30,
                "ge_loss_bad_pct": 90,
                "ge_loss_good_pct": 0.5,
            },
        },
        SetImpairmentRequest(
            ImpairmentSpec(
                loss_model="gilbert_elliott",
                ge_p_pct=1.0,
                ge_r_pct=30.0,
                ge_loss_bad_pct=90.0,
                ge_loss_good_pct=0.5,
            ),
            "downlink",
            1,
        ),
    ),
    (
        {
            "op": "fault",
            "action": "inject",
            "kind": "encoder_noise",
            "joint": 2,
            "params": {"std": 0.01},
        },
        FaultRequest("inject", "encoder_noise", 2, {"std": 0.01}),
    ),
    ({"op": "fault", "kind": "stuck", "joint": 0}, FaultRequest("inject", "stuck", 0)),
    (
        {"op": "fault", "kind": "encoder_bias", "params": {"bias": -2}},
        FaultRequest("inject", "encoder_bias", None, {"bias": -2.0}),
    ),
    ({"op": "fault", "action": "clear", "kind": "all"}, FaultRequest("clear", "all")),
    (
        {"op": "fault", "action": "clear", "kind": "overheat", "joint": 63},
        FaultRequest("clear", "overheat", 63),
    ),
    ({"op": "watchdog"}, WatchdogRequest("idle", 100.0)),
    ({"op": "watchdog", "action": "hold", "timeout_ms": 250}, WatchdogRequest("hold", 250.0)),
    (
        {"op": "watchdog", "action": "error", "timeout_ms": 1, "arm": 2},
        WatchdogRequest("error", 1.0, 2),
    ),
    ({"op": "payload", "kg": 0.5}, PayloadRequest(0.5)),
    ({"op": "payload", "kg": 1.5}, PayloadRequest(1.5)),  # the arm's rated payload
    ({"op": "payload"}, PayloadRequest(0.0)),
    ({"op": "disturbance", "joint": 1, "effort": 1.0}, DisturbanceRequest((0.0, 1.0) + (0.0,) * 5)),
    (
        {"op": "disturbance", "efforts": [0.5, 0, 0, 0, 0, 0, -2], "arm": 1},
        DisturbanceRequest((0.5, 0.0, 0.0, 0.0, 0.0, 0.0, -2.0), 1),
    ),
    ({"op": "reset"}, ResetRequest()),
    ({"op": "reset", "arm": "10.0.0.3"}, ResetRequest("10.0.0.3")),
    ({"op": "advance", "dt_s": 0.002}, AdvanceRequest(0.002)),
    ({"op": "advance", "dt_s": 1, "expect_inputs": 10}, AdvanceRequest(1.0, 10)),
    ({"op": "advance", "expect_inputs": None}, AdvanceRequest(0.0)),
    ({"op": "subscribe"}, SubscribeRequest(50.0, TOPICS)),
    (
        {"op": "subscribe", "rate_hz": 100, "topics": ["joints"]},
        SubscribeRequest(100.0, ("joints",)),
    ),
    ({"op": "subscribe", "rate_hz": 0.1, "topics": []}, SubscribeRequest(0.1, ())),
]


def test_every_op_has_a_well_formed_case() -> None:
    assert {m["op"] for m, _ in WELL_FORMED} == set(OPS)


@pytest.mark.parametrize(("message", "expected"), WELL_FORMED, ids=lambda x: str(x)[:60])
def test_well_formed_map_parses(message: dict[str, Any], expected: LabRequest) -> None:
    assert parse_request(message) == expected
    assert parse_request(over_msgpack(message)) == expected


@pytest.mark.parametrize("expected", [r for _, r in WELL_FORMED], ids=lambda r: str(r)[:60])
def test_request_to_dict_parses_back(expected: LabRequest) -> None:
    as_dict = request_to_dict(expected)
    assert as_dict["op"] in OPS
    assert parse_request(as_dict) == expected
    assert parse_request(over_msgpack(as_dict)) == expected


# --- typed requests round trip through dicts and msgpack -------------------------------------

arms = st.one_of(st.none(), st.integers(0, 2**32), st.ip_addresses(v=4).map(str))


def _num(lo: float | None, hi: float | None) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False)


pct = _num(0.0, 100.0)
specs = st.builds(
    ImpairmentSpec,
    delay_ms=_num(LATENCY_MS.lo, LATENCY_MS.hi),
    jitter_ms=_num(JITTER_MS.lo, JITTER_MS.hi),
    distribution=st.sampled_from(DISTRIBUTIONS),
    correlation_pct=pct,
    loss_pct=pct,
    loss_model=st.sampled_from(LOSS_MODELS),
    ge_p_pct=pct,
    ge_r_pct=pct,
    ge_loss_bad_pct=pct,
    ge_loss_good_pct=pct,
    duplicate_pct=pct,
    reorder=st.booleans(),
)
params = st.dictionaries(
    st.text(max_size=8), st.floats(allow_nan=False, allow_infinity=False), max_size=3
)
faults = st.one_of(
    st.builds(
        FaultRequest,
        st.just("inject"),
        st.sampled_from(FAULT_KINDS),
        st.none() | st.integers(0, 63),
        params,
        arms,
    ),
    st.builds(
        FaultRequest,
        st.just("clear"),
        st.sampled_from((*FAULT_KINDS, "all")),
        st.none() | st.integers(0, 63),
        params,
        arms,
    ),
)
typed_requests: st.SearchStrategy[LabRequest] = st.one_of(
    st.builds(StatusRequest, arms),
    st.builds(GetImpairmentRequest, arms),
    st.builds(SetImpairmentRequest, specs, st.sampled_from(DIRECTIONS), arms),
    faults,
    st.builds(
        WatchdogRequest,
        st.sampled_from(WATCHDOG_ACTIONS),
        _num(WATCHDOG_MS.lo, WATCHDOG_MS.hi),
        arms,
    ),
    st.builds(PayloadRequest, _num(PAYLOAD_KG.lo, PAYLOAD_KG.hi), arms),
    st.builds(ResetRequest, arms),
    st.builds(AdvanceRequest, _num(0.0, 3600.0), st.none() | st.integers(0, 2**62), arms),
    st.builds(
        SubscribeRequest,
        _num(0.1, 1000.0),
        st.lists(st.sampled_from(TOPICS), max_size=4).map(tuple),
        arms,
    ),
)


@settings(max_examples=300)
@given(typed_requests)
def test_typed_request_roundtrip(request: LabRequest) -> None:
    as_dict = request_to_dict(request)
    assert parse_request(as_dict) == request
    assert parse_request(over_msgpack(as_dict)) == request
    assert type(parse_request(as_dict)) is type(request)


# --- malformed requests ------------------------------------------------------------------------

MALFORMED: list[tuple[Any, str]] = [
    ("status", "request"),
    (["op", "status"], "request"),
    (None, "request"),
    ({}, "op"),
    ({"op": "nope"}, "op"),
    ({"op": 3}, "op"),
    ({"op": None}, "op"),
    ({"op": "STATUS"}, "op"),
    ({"op": "status", "arm": -1}, "arm"),
    ({"op": "status", "arm": True}, "arm"),
    ({"op": "status", "arm": 1.0}, "arm"),
    ({"op": "reset", "arm": [0]}, "arm"),
    ({"op": "payload", "kg": "1"}, "kg"),
    ({"op": "payload", "kg": b"1"}, "kg"),
    ({"op": "payload", "kg": True}, "kg"),
    ({"op": "payload", "kg": None}, "kg"),
    ({"op": "payload", "kg": -0.1}, "kg"),
    ({"op": "payload", "kg": 1.51}, "kg"),
    ({"op": "payload", "kg": 10}, "kg"),
    ({"op": "payload", "kg": NAN}, "kg"),
    ({"op": "payload", "kg": INF}, "kg"),
    ({"op": "payload", "kg": -INF}, "kg"),
    ({"op": "advance", "dt_s": -1e-9}, "dt_s"),
    ({"op": "advance", "dt_s": "0.002"}, "dt_s"),
    ({"op": "advance", "dt_s": False}, "dt_s"),
    ({"op": "advance", "dt_s": NAN}, "dt_s"),
    ({"op": "advance", "dt_s": INF}, "dt_s"),
    ({"op": "advance", "expect_inputs": -1}, "expect_inputs"),
    ({"op": "advance", "expect_inputs": 1.5}, "expect_inputs"),
    ({"op": "advance", "expect_inputs": True}, "expect_inputs"),
    ({"op": "advance", "expect_inputs": "3"}, "expect_inputs"),
    ({"op": "advance", "expect_inputs": 2**63}, "expect_inputs"),
    ({"op": "watchdog", "timeout_ms": 0}, "timeout_ms"),
    ({"op": "watchdog", "timeout_ms": -5}, "timeout_ms"),
    ({"op": "watchdog", "timeout_ms": INF}, "timeout_ms"),
    ({"op": "watchdog", "timeout_ms": NAN}, "timeout_ms"),
    ({"op": "watchdog", "timeout_ms": "100"}, "timeout_ms"),
    ({"op": "watchdog", "action": "explode"}, "action"),
    ({"op": "watchdog", "action": 1}, "action"),
    ({"op": "subscribe", "rate_hz": 0}, "rate_hz"),
    ({"op": "subscribe", "rate_hz": -10}, "rate_hz"),
    ({"op": "subscribe", "rate_hz": NAN}, "rate_hz"),
    ({"op": "subscribe", "rate_hz": True}, "rate_hz"),
    ({"op": "subscribe", "topics": ["nope"]}, "topics"),
    ({"op": "subscribe", "topics": "joints"}, "topics"),
    ({"op": "subscribe", "topics": {"joints": 1}}, "topics"),
    ({"op": "set_impairment", "impairment": {"bogus": 1}}, "bogus"),
    ({"op": "set_impairment", "impairment": {"delay_ms": 1, "lossy": 1}}, "impairment"),
    ({"op": "set_impairment", "impairment": {3: 1}}, "impairment"),
    ({"op": "set_impairment", "impairment": []}, "impairment"),
    ({"op": "set_impairment", "impairment": None}, "impairment"),
    ({"op": "set_impairment", "impairment": {"delay_ms": "5"}}, "delay_ms"),
    ({"op": "set_impairment", "impairment": {"delay_ms": -1}}, "delay_ms"),
    ({"op": "set_impairment", "impairment": {"delay_ms": True}}, "delay_ms"),
    ({"op": "set_impairment", "impairment": {"jitter_ms": NAN}}, "jitter_ms"),
    ({"op": "set_impairment", "impairment": {"jitter_ms": INF}}, "jitter_ms"),
    ({"op": "set_impairment", "impairment": {"loss_pct": 100.5}}, "loss_pct"),
    ({"op": "set_impairment", "impairment": {"loss_pct": -1}}, "loss_pct"),
    ({"op": "set_impairment", "impairment": {"ge_p_pct": NAN}}, "ge_p_pct"),
    ({"op": "set_impairment", "impairment": {"duplicate_pct": "1%"}}, "duplicate_pct"),
    ({"op": "set_impairment", "impairment": {"correlation_pct": 101}}, "correlation_pct"),
    ({"op": "set_impairment", "impairment": {"reorder": 1}}, "reorder"),
    ({"op": "set_impairment", "impairment": {"reorder": "yes"}}, "reorder"),
    ({"op": "set_impairment", "impairment": {"distribution": "cauchy"}}, "distribution"),
    ({"op": "set_impairment", "impairment": {"loss_model": "burst"}}, "loss_model"),
    ({"op": "set_impairment", "direction": "sideways"}, "direction"),
    ({"op": "set_impairment", "direction": None}, "direction"),
    ({"op": "set_impairment", "direction": "UPLINK"}, "direction"),
    ({"op": "fault"}, "kind"),
    ({"op": "fault", "kind": "melt"}, "kind"),
    ({"op": "fault", "kind": None}, "kind"),
    ({"op": "fault", "action": "inject", "kind": "all"}, "kind"),
    ({"op": "fault", "action": "break", "kind": "stuck"}, "action"),
    ({"op": "fault", "kind": "stuck", "joint": 64}, "joint"),
    ({"op": "fault", "kind": "stuck", "joint": -1}, "joint"),
    ({"op": "fault", "kind": "stuck", "joint": "1"}, "joint"),
    ({"op": "fault", "kind": "stuck", "joint": 1.0}, "joint"),
    ({"op": "fault", "kind": "stuck", "joint": True}, "joint"),
    ({"op": "fault", "kind": "overheat", "params": {"rate": "1"}}, "params"),
    ({"op": "fault", "kind": "overheat", "params": {"rate": True}}, "params"),
    ({"op": "fault", "kind": "overheat", "params": {1: 1.0}}, "params"),
    ({"op": "fault", "kind": "overheat", "params": [1.0]}, "params"),
]


@pytest.mark.parametrize(("message", "field"), MALFORMED, ids=lambda x: str(x)[:70])
def test_malformed_request_names_the_field(message: Any, field: str) -> None:
    with pytest.raises(LabError) as caught:
        parse_request(message)
    text = str(caught.value)
    assert f"{field}:" in text or f"'{field}'" in text, text
    if isinstance(message, dict) and message.get("op") in OPS:
        assert text.startswith(f"{message['op']}: "), text
    assert isinstance(caught.value, ProtocolError)


@pytest.mark.parametrize("bad", [NAN, INF, -INF], ids=["nan", "inf", "-inf"])
def test_non_finite_fault_params_are_rejected(bad: float) -> None:
    with pytest.raises(LabError, match="params"):
        parse_request({"op": "fault", "kind": "encoder_noise", "params": {"std": bad}})


# --- arbitrary objects: LabError or a request, nothing else ---------------------------------

msgpack_ints = st.integers(-(2**63), 2**64 - 1)
scalars = st.one_of(
    st.none(),
    st.booleans(),
    msgpack_ints,
    st.floats(),
    st.text(max_size=12),
    st.binary(max_size=12),
)
keys = st.one_of(
    st.none(),
    st.booleans(),
    msgpack_ints,
    st.floats(allow_nan=False),
    st.text(max_size=12),
    st.binary(max_size=12),
)
objects = st.recursive(
    scalars,
    lambda children: st.one_of(
        st.lists(children, max_size=4), st.dictionaries(keys, children, max_size=4)
    ),
    max_leaves=20,
)
KNOWN_KEYS = (
    "arm",
    "impairment",
    "direction",
    "action",
    "kind",
    "joint",
    "params",
    "timeout_ms",
    "kg",
    "dt_s",
    "expect_inputs",
    "rate_hz",
    "topics",
    "id",
    "token",
)
small_objects = st.recursive(
    scalars,
    lambda children: st.one_of(
        st.lists(children, max_size=2), st.dictionaries(keys, children, max_size=2)
    ),
    max_leaves=3,
)
spec_keys = st.sampled_from([*ImpairmentSpec.__dataclass_fields__, "bogus"])
near_requests = st.fixed_dictionaries(
    {"op": st.sampled_from(OPS)},
    optional={
        **{k: small_objects for k in KNOWN_KEYS},
        "impairment": st.dictionaries(spec_keys, scalars, max_size=4) | small_objects,
        "params": st.dictionaries(st.text(max_size=4), st.floats() | msgpack_ints, max_size=2)
        | st.dictionaries(keys, scalars, max_size=2),
        "topics": st.lists(st.sampled_from(TOPICS) | scalars, max_size=3),
        "arm": st.none() | st.integers(-1, 3) | st.text(max_size=4) | small_objects,
        "joint": st.none() | st.integers(-1, 64) | small_objects,
        "kind": st.sampled_from((*FAULT_KINDS, "all")) | scalars,
        "action": st.sampled_from(("inject", "clear", *WATCHDOG_ACTIONS)) | scalars,
        "direction": st.sampled_from(DIRECTIONS) | scalars,
    },
)
"""Maps with a known op and its keys, holding anything: they reach every field check."""


@settings(max_examples=300)
@given(st.one_of(objects, near_requests))
def test_parse_request_raises_only_lab_error(obj: Any) -> None:
    try:
        request = parse_request(obj)
    except LabError:
        return
    # Whatever parses re-serialises to a map that parses to the same request (compared as
    # msgpack bytes, so a NaN that slipped through does not make the comparison fail).
    again = parse_request(over_msgpack(request_to_dict(request)))
    assert pack(request_to_dict(again)) == pack(request_to_dict(request))


# --- LabStream ---------------------------------------------------------------------------------

json_like = st.recursive(
    st.one_of(
        st.none(),
        st.booleans(),
        msgpack_ints,
        st.floats(allow_nan=False),
        st.text(max_size=20),
        st.binary(max_size=20),
    ),
    lambda children: st.one_of(
        st.lists(children, max_size=4), st.dictionaries(st.text(max_size=8), children, max_size=4)
    ),
    max_leaves=15,
)
messages = st.lists(
    st.one_of(
        json_like,
        typed_requests.map(request_to_dict),
        st.just(ok_reply(3, state="ok")),
        st.just(error_reply("nope", "x")),
    ),
    max_size=10,
)


def _chunks(stream: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({0, len(stream), *(c % (len(stream) + 1) for c in cuts)})
    return [stream[a:b] for a, b in itertools.pairwise(points)]


@settings(max_examples=200)
@given(messages, st.lists(st.integers(0, 2**16), max_size=30))
def test_lab_stream_decodes_any_chunking(sent: list[Any], cuts: list[int]) -> None:
    stream = b"".join(msgpack.packb(m, use_bin_type=True) for m in sent)
    lab = LabStream()
    received: list[Any] = []
    for chunk in _chunks(stream, cuts):
        received += list(lab.feed(chunk))
    # Compare packed: 1 == 1.0 == True in Python, but not on the wire.
    assert [pack(m) for m in received] == [msgpack.packb(m, use_bin_type=True) for m in sent]


def test_lab_stream_byte_by_byte() -> None:
    sent = [request_to_dict(r) for _, r in WELL_FORMED]
    stream = b"".join(pack(m) for m in sent)
    lab = LabStream()
    received = [m for b in stream for m in lab.feed(bytes([b]))]
    assert [parse_request(m) for m in received] == [r for _, r in WELL_FORMED]


@pytest.mark.parametrize("garbage", [b"\xc1", b"\xc1\x80", b"\x91\xc1", b"\xa2\xff\xfe"])
def test_lab_stream_rejects_garbage(garbage: bytes) -> None:
    lab = LabStream()
    with pytest.raises(LabError, match="malformed msgpack"):
        list(lab.feed(garbage))


def test_lab_stream_yields_good_messages_before_garbage() -> None:
    lab = LabStream()
    feed = lab.feed(pack({"op": "status"}) + b"\xc1")
    assert next(feed) == {"op": "status"}
    with pytest.raises(LabError):
        next(feed)


def test_lab_stream_rejects_deep_nesting() -> None:
    with pytest.raises(LabError):
        list(LabStream().feed(b"\x91" * 2000))


def _oversized() -> bytes:
    message = pack({"op": "status", "blob": b"\x00" * 4096})
    assert len(message) > 4096
    return message


def test_lab_stream_rejects_message_beyond_its_bound_at_once() -> None:
    with pytest.raises(LabError):
        list(LabStream(max_message=1024).feed(_oversized()))


def test_lab_stream_rejects_message_beyond_its_bound_in_chunks() -> None:
    lab = LabStream(max_message=1024)
    message = _oversized()
    with pytest.raises(LabError):
        for i in range(0, len(message), 256):
            list(lab.feed(message[i : i + 256]))


def test_lab_stream_accepts_a_message_within_its_bound() -> None:
    message = pack({"op": "status", "blob": b"\x00" * 900})
    assert list(LabStream(max_message=1024).feed(message)) == [
        {"op": "status", "blob": b"\x00" * 900}
    ]


def test_lab_stream_bound_error_names_its_own_bound() -> None:
    with pytest.raises(LabError, match="1024"):
        list(LabStream(max_message=1024).feed(_oversized()))


@settings(max_examples=300)
@given(st.binary(max_size=2000))
@example(b"\x81\x90\x01")
@example(b"\x81\x80\x01")
def test_lab_stream_garbage_raises_only_lab_error(data: bytes) -> None:
    lab = LabStream(max_message=1024)
    with contextlib.suppress(LabError):
        list(lab.feed(data))
