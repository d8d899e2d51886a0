"""The lab control plane: msgpack maps over TCP, beside the controller's own ports.

A person or a test uses it to see and bend the emulated world: status, network impairment,
faults, payload, reset, the virtual clock's `advance`, and a ground-truth subscription.
Every request is a map with an `op` (and optionally an `id`, echoed back, and a `token`);
every reply is `{"ok": True, ...}` or `{"ok": False, "error": "..."}`. Parsing validates into
typed requests and raises `LabError` (a `ProtocolError`) so a server can always answer.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from typing import Any

import msgpack

from .errors import InvalidField, ProtocolError
from .settings import DISTRIBUTIONS as DISTRIBUTIONS  # re-exported: the lab's vocabulary
from .settings import IMPAIRMENT, PAYLOAD_KG, WATCHDOG_MS, ConfigError, Setting
from .settings import LOSS_MODELS as LOSS_MODELS
from .settings import WATCHDOG_ACTIONS as WATCHDOG_ACTIONS

LAB_PORT = 50010
MAX_LAB_MESSAGE = 1 << 20
"""Bytes a single lab message may take; a larger one is refused and the connection closed."""

DIRECTIONS = ("uplink", "downlink", "both")
FAULT_KINDS = ("free_spin", "overheat", "encoder_noise", "encoder_bias", "stuck")
TOPICS = ("joints", "datagrams", "ticks")
"""Subscription topics: `joints` (ground truth per arm: true state before encoder faults and
impairment, applied efforts, tick lateness), `datagrams` (one record per uplink datagram: its
sequence number, sent and release times; a lost datagram leaves a gap in `seq`), `ticks` (the
loop's timing over each interval: ticks, missed, lateness percentiles)."""


class LabError(ProtocolError):
    """A lab request that cannot be carried out as written."""


def _setting(obj: dict[str, Any], setting: Setting, key: str | None = None) -> Any:
    """`obj[key]` (by default the setting's name, or an older alias of it) checked by the
    setting's declaration, as the emulator's command line and TOML check it; absent: its
    default."""
    present = [key] if key else [k for k in setting.names if k in obj]
    if any(obj[k] != obj[present[0]] for k in present[1:]):
        raise InvalidField(f"{' and '.join(present)} name one setting: give it once")
    if not present or present[0] not in obj:
        return setting.default
    try:
        return setting.check(obj[present[0]], present[0])
    except ConfigError as exc:
        raise InvalidField(str(exc)) from None


def _choice(obj: dict[str, Any], key: str, default: str, allowed: tuple[str, ...]) -> str:
    value = obj.get(key, default)
    if value not in allowed:
        raise InvalidField(f"{key}: {value!r} is not one of {', '.join(allowed)}")
    return str(value)


def _integer(obj: dict[str, Any], key: str, default: int | None, lo: int, hi: int) -> int | None:
    value = obj.get(key, default)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int):
        raise InvalidField(f"{key}: expected an integer, got {type(value).__name__} {value!r}")
    if not lo <= value <= hi:
        raise InvalidField(f"{key}: {value} is outside [{lo}, {hi}]")
    return value


@dataclass(frozen=True)
class ImpairmentSpec:
    """One direction of one arm's network path, in tc-netem's vocabulary.

    `correlation_pct` ties each jitter draw to the previous one (netem's delay correlation).
    Gilbert–Elliott loss uses netem's four parameters (`loss gemodel p r 1-h 1-k`): p (good→bad),
    r (bad→good), and the loss probabilities in the bad state (netem's 1−h, default 100 %) and
    in the good state (netem's 1−k, default 0 %).

    Each field is checked by its declaration in `protocol.settings.IMPAIRMENT`, as on the
    emulator's command line and in its TOML. A request may name the delay `latency_ms` (its
    name everywhere a person types it) or `delay_ms` (this field's name, still accepted and
    still what replies carry, since the daemon's code reads the field by that name).
    """

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    distribution: str = "uniform"
    correlation_pct: float = 0.0
    loss_pct: float = 0.0
    loss_model: str = "random"
    ge_p_pct: float = 0.0
    ge_r_pct: float = 100.0
    ge_loss_bad_pct: float = 100.0
    ge_loss_good_pct: float = 0.0
    duplicate_pct: float = 0.0
    reorder: bool = False

    @classmethod
    def from_dict(cls, obj: Any) -> ImpairmentSpec:
        if not isinstance(obj, dict):
            raise InvalidField(f"impairment: expected a map, got {type(obj).__name__}")
        known = {name for setting in IMPAIRMENT.values() for name in setting.names}
        unknown = set(obj) - known
        if unknown:
            raise InvalidField(f"impairment: unknown keys {sorted(map(str, unknown))}")
        return cls(**{field: _setting(obj, setting) for field, setting in IMPAIRMENT.items()})

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def is_clean(self) -> bool:
        return self == ImpairmentSpec()


# --- requests --------------------------------------------------------------------------------


@dataclass(frozen=True)
class StatusRequest:
    """`reset_timing` starts a new timing window after reading the old one, so a benchmark
    measures one phase: the reply's timing covers exactly the time since the last reset."""

    arm: int | str | None = None
    reset_timing: bool = False


@dataclass(frozen=True)
class GetImpairmentRequest:
    arm: int | str | None = None


@dataclass(frozen=True)
class SetImpairmentRequest:
    spec: ImpairmentSpec
    direction: str = "both"
    arm: int | str | None = None


@dataclass(frozen=True)
class FaultRequest:
    """Inject or clear a fault; `params` carries the kind's figures (e.g. noise std)."""

    action: str
    kind: str
    joint: int | None = None
    params: dict[str, float] = field(default_factory=dict)
    arm: int | str | None = None


@dataclass(frozen=True)
class WatchdogRequest:
    """What the firmware does after `timeout_ms` without real-time inputs."""

    action: str
    timeout_ms: float
    arm: int | str | None = None


@dataclass(frozen=True)
class PayloadRequest:
    kg: float
    arm: int | str | None = None


@dataclass(frozen=True)
class DisturbanceRequest:
    """An external effort on the joints (N·m; N for the gripper), held until changed.

    It acts on the physics only: the firmware never sees it, as with a hand pushing the arm.
    """

    efforts: tuple[float, ...]
    arm: int | str | None = None


@dataclass(frozen=True)
class ResetRequest:
    arm: int | str | None = None


@dataclass(frozen=True)
class AdvanceRequest:
    """Virtual clock: run every tick and due datagram up to now + dt_s, then reply.

    `expect_inputs` is a barrier: the total number of real-time datagrams the client has sent
    to `arm` so far; the daemon waits until it has received that many before advancing.
    """

    dt_s: float
    expect_inputs: int | None = None
    arm: int | str | None = None


@dataclass(frozen=True)
class SubscribeRequest:
    rate_hz: float
    topics: tuple[str, ...] = TOPICS
    arm: int | str | None = None


LabRequest = (
    StatusRequest
    | GetImpairmentRequest
    | SetImpairmentRequest
    | FaultRequest
    | WatchdogRequest
    | PayloadRequest
    | DisturbanceRequest
    | ResetRequest
    | AdvanceRequest
    | SubscribeRequest
)

OPS = (
    "status",
    "get_impairment",
    "set_impairment",
    "fault",
    "watchdog",
    "payload",
    "disturbance",
    "reset",
    "advance",
    "subscribe",
)


MAX_DISTURBANCE = 100.0
DISTURBANCE_EFFORT = Setting(
    "effort",
    float,
    0.0,
    "external effort on a joint",
    "N·m (N for the gripper)",
    -MAX_DISTURBANCE,
    MAX_DISTURBANCE,
)
ADVANCE_DT_S = Setting("dt_s", float, 0.0, "virtual time to run", "s", 0.0, 3600.0)
SUBSCRIBE_RATE_HZ = Setting("rate_hz", float, 50.0, "subscription samples", "Hz", 0.1, 1000.0)


def _disturbance(obj: dict[str, Any]) -> tuple[float, ...]:
    """`efforts` (7 numbers), or `joint` + `effort` (the others zero)."""
    if "efforts" in obj:
        efforts = obj["efforts"]
        if not isinstance(efforts, list | tuple) or len(efforts) != 7:
            raise InvalidField(f"efforts: expected 7 numbers, got {efforts!r}")
        values = {f"efforts[{j}]": v for j, v in enumerate(efforts)}
        return tuple(_setting(values, DISTURBANCE_EFFORT, k) for k in values)
    joint = _integer(obj, "joint", None, 0, 6)
    if joint is None:
        raise InvalidField("disturbance: give efforts (7 numbers) or joint and effort")
    out = [0.0] * 7
    out[joint] = _setting(obj, DISTURBANCE_EFFORT)
    return tuple(out)


def _arm(obj: dict[str, Any]) -> int | str | None:
    arm = obj.get("arm")
    if arm is None or isinstance(arm, str):
        return arm
    if isinstance(arm, bool) or not isinstance(arm, int) or arm < 0:
        raise InvalidField(f"arm: expected an index or an IP address, got {arm!r}")
    return arm


def parse_request(obj: Any) -> LabRequest:
    """Validate one decoded msgpack object into a typed request, or raise `LabError`."""
    if not isinstance(obj, dict):
        raise LabError(f"request: expected a map, got {type(obj).__name__}")
    op = obj.get("op")
    if op not in OPS:
        raise LabError(f"op: unknown operation {op!r}; known: {', '.join(OPS)}")
    try:
        arm = _arm(obj)
        if op == "status":
            reset_timing = obj.get("reset_timing", False)
            if not isinstance(reset_timing, bool):
                raise InvalidField(f"reset_timing: expected true or false, got {reset_timing!r}")
            return StatusRequest(arm, reset_timing)
        if op == "get_impairment":
            return GetImpairmentRequest(arm)
        if op == "set_impairment":
            spec = ImpairmentSpec.from_dict(obj.get("impairment", {}))
            return SetImpairmentRequest(spec, _choice(obj, "direction", "both", DIRECTIONS), arm)
        if op == "fault":
            params = obj.get("params", {})
            if not isinstance(params, dict) or not all(
                isinstance(k, str)
                and isinstance(v, int | float)
                and not isinstance(v, bool)
                and math.isfinite(v)
                for k, v in params.items()
            ):
                raise InvalidField(f"params: expected a map of names to numbers, got {params!r}")
            return FaultRequest(
                _choice(obj, "action", "inject", ("inject", "clear")),
                _choice(
                    obj,
                    "kind",
                    "",
                    (*FAULT_KINDS, "all") if obj.get("action") == "clear" else FAULT_KINDS,
                ),
                _integer(obj, "joint", None, 0, 63),
                {k: float(v) for k, v in params.items()},
                arm,
            )
        if op == "watchdog":
            return WatchdogRequest(
                _choice(obj, "action", "idle", WATCHDOG_ACTIONS),
                _setting(obj, WATCHDOG_MS, "timeout_ms"),
                arm,
            )
        if op == "payload":
            return PayloadRequest(_setting(obj, PAYLOAD_KG, "kg"), arm)
        if op == "disturbance":
            return DisturbanceRequest(_disturbance(obj), arm)
        if op == "reset":
            return ResetRequest(arm)
        if op == "advance":
            return AdvanceRequest(
                _setting(obj, ADVANCE_DT_S),
                _integer(obj, "expect_inputs", None, 0, 2**62),
                arm,
            )
        topics = obj.get("topics", list(TOPICS))
        if not isinstance(topics, list | tuple) or not all(t in TOPICS for t in topics):
            raise InvalidField(f"topics: expected a list drawn from {', '.join(TOPICS)}")
        return SubscribeRequest(_setting(obj, SUBSCRIBE_RATE_HZ), tuple(topics), arm)
    except InvalidField as exc:
        raise LabError(f"{op}: {exc}") from None


def request_to_dict(request: LabRequest) -> dict[str, Any]:
    """The msgpack map of a typed request (what `LabClient` sends)."""
    op = {
        StatusRequest: "status",
        GetImpairmentRequest: "get_impairment",
        SetImpairmentRequest: "set_impairment",
        FaultRequest: "fault",
        WatchdogRequest: "watchdog",
        PayloadRequest: "payload",
        DisturbanceRequest: "disturbance",
        ResetRequest: "reset",
        AdvanceRequest: "advance",
        SubscribeRequest: "subscribe",
    }[type(request)]
    body = {k: v for k, v in asdict(request).items() if v is not None}
    if isinstance(request, SetImpairmentRequest):
        body["impairment"] = body.pop("spec")
    if isinstance(request, SubscribeRequest):
        body["topics"] = list(request.topics)
    return {"op": op, **body}


def ok_reply(request_id: Any = None, **fields_: Any) -> dict[str, Any]:
    reply: dict[str, Any] = {"ok": True, **fields_}
    if request_id is not None:
        reply["id"] = request_id
    return reply


def error_reply(message: str, request_id: Any = None) -> dict[str, Any]:
    reply: dict[str, Any] = {"ok": False, "error": message}
    if request_id is not None:
        reply["id"] = request_id
    return reply


def pack(message: dict[str, Any]) -> bytes:
    """One msgpack object; msgpack is self-delimiting, so a stream is just concatenation."""
    return msgpack.packb(message, use_bin_type=True)


class LabStream:
    """Incremental msgpack decoding of a TCP stream, with a bound on buffered bytes.

    Raises `LabError` for bytes that are not msgpack or a message larger than the bound;
    after that the stream cannot be resynchronised and the connection should be closed.
    """

    def __init__(self, max_message: int = MAX_LAB_MESSAGE) -> None:
        self.max_message = max_message
        self._unpacker = msgpack.Unpacker(
            raw=False, max_buffer_size=max_message, strict_map_key=False
        )

    def feed(self, data: bytes) -> Iterator[Any]:
        try:
            self._unpacker.feed(data)
        except msgpack.BufferFull:
            raise LabError(f"message larger than {self.max_message} bytes") from None
        while True:
            try:
                yield next(self._unpacker)
            except StopIteration:
                return
            except msgpack.OutOfData:  # pragma: no cover - next() reports it as StopIteration
                return
            except (
                msgpack.ExtraData,
                msgpack.FormatError,
                msgpack.StackError,
                ValueError,
                TypeError,  # a map keyed by an array or a map: unhashable
            ) as exc:
                raise LabError(f"malformed msgpack: {exc}") from None
