"""Seed inputs for every fuzz target, cut from the vendor driver's golden captures.

`python -m fuzz.seeds` (re)writes `fuzz/corpus/TARGET/` (one file per seed, named by its
SHA-1, so rewriting is idempotent). The black-box fuzzer reads the same captures through
`captures()`.
"""

from __future__ import annotations

import hashlib
import json
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocol.lab import ImpairmentSpec, pack
from protocol.wire import ConfigurationAddress, TcpCommand, decode_tcp_request

from .targets import ADDRESSES, REPLY_REQUESTS, TARGETS, _reply_kind

REPO = Path(__file__).resolve().parents[1]
VECTORS = REPO / "tests" / "vectors" / "driver-1.11.0.json"
CORPUS = Path(__file__).resolve().parent / "corpus"


@dataclass(frozen=True)
class Captures:
    """The capture's messages, by channel and direction."""

    tcp_requests: list[bytes]
    tcp_exchanges: list[tuple[bytes, bytes]]
    udp_inputs: list[bytes]
    udp_outputs: list[bytes]


def captures(path: Path = VECTORS) -> Captures:
    records: list[dict[str, Any]] = json.loads(path.read_text())["records"]
    tcp_requests, udp_inputs, udp_outputs = [], [], []
    exchanges: list[tuple[bytes, bytes]] = []
    pending: bytes | None = None
    for r in records:
        data = bytes.fromhex(r["hex"])
        if r["channel"] == "tcp" and r["direction"] == "to_controller":
            tcp_requests.append(data)
            pending = data
        elif r["channel"] == "tcp" and pending is not None:
            exchanges.append((pending, data))
            pending = None
        elif r["direction"] == "to_controller":
            udp_inputs.append(data)
        else:
            udp_outputs.append(data)
    return Captures(tcp_requests, exchanges, udp_inputs, udp_outputs)


LAB_SEEDS: list[dict[str, Any]] = [
    {"op": "status", "id": 1},
    {"op": "status", "id": 2, "reset_timing": True, "arm": 0},
    {"op": "get_impairment", "arm": "127.0.0.1"},
    {
        "op": "set_impairment",
        "direction": "uplink",
        "impairment": ImpairmentSpec(
            delay_ms=40, jitter_ms=5, distribution="pareto", loss_pct=2
        ).to_dict(),
    },
    {
        "op": "set_impairment",
        "impairment": {"loss_model": "gilbert_elliott", "ge_p_pct": 1, "ge_r_pct": 20},
    },
    {"op": "fault", "action": "inject", "kind": "encoder_noise", "joint": 2, "params": {"std": 1}},
    {"op": "fault", "action": "clear", "kind": "all"},
    {"op": "watchdog", "action": "idle", "timeout_ms": 100},
    {"op": "payload", "kg": 0.2},
    {"op": "reset", "token": "secret"},
    {"op": "advance", "dt_s": 0.01, "expect_inputs": 12},
    {"op": "subscribe", "rate_hz": 50, "topics": ["joints", "ticks"]},
    {"op": "no_such_op", "id": [1, {"x": b"\x00"}]},
]


def lab_messages() -> list[bytes]:
    """Packed lab requests, one per seed map."""
    return [pack(m) for m in LAB_SEEDS]


def seed_inputs() -> dict[str, list[bytes]]:
    """Per target, the seeds (with the selector/chunking head bytes each target reads)."""
    c = captures()
    kinds = {_reply_kind(r): i for i, r in enumerate(REPLY_REQUESTS)}
    replies = []
    configuration = []
    for request_bytes, reply in c.tcp_exchanges:
        request = decode_tcp_request(request_bytes)
        kind = _reply_kind(request)
        if kind in kinds:
            replies.append(bytes([kinds[kind]]) + reply)
        if request_bytes[0] == TcpCommand.SET_CONFIGURATION:
            address = ConfigurationAddress(request_bytes[1])
            configuration.append(bytes([ADDRESSES.index(address)]) + request_bytes[2:])
        if request_bytes[0] == TcpCommand.GET_CONFIGURATION and len(reply) > 1:
            address = ConfigurationAddress(request_bytes[1])
            configuration.append(bytes([ADDRESSES.index(address)]) + reply[1:])
    framed = b"".join(struct.pack("<H", len(p)) + p for p in c.tcp_requests[:8])
    lab = lab_messages()
    return {
        "tcp_request": _unique(c.tcp_requests),
        "tcp_reply": _unique(replies),
        "configuration": _unique(configuration),
        "frame_decoder": [
            b"\xc0\x00" + framed,
            b"\x00\x00" + framed,
            b"\x06\x00" + framed,
            b"\x02\x85" + framed[:200],
        ],
        "udp_request": _unique([*c.udp_inputs, b"\x01"]),
        "robot_output": _unique(c.udp_outputs),
        "lab": [b"\xc0\x00" + m for m in lab] + [b"\x03\x00" + b"".join(lab), b"\xc0\x40" + lab[3]],
    }


def _unique(items: list[bytes]) -> list[bytes]:
    return list(dict.fromkeys(items))


def write_corpus(root: Path = CORPUS) -> dict[str, int]:
    """Write every target's seeds under `root`; returns how many per target."""
    counts = {}
    for target, seeds in seed_inputs().items():
        assert target in TARGETS
        folder = root / target
        folder.mkdir(parents=True, exist_ok=True)
        for seed in seeds:
            (folder / hashlib.sha1(seed).hexdigest()[:16]).write_bytes(seed)
        counts[target] = len(seeds)
    return counts


def read_corpus(target: str, root: Path = CORPUS) -> list[bytes]:
    """The committed seeds of `target` (falls back to recomputing them)."""
    folder = root / target
    files = sorted(folder.iterdir()) if folder.is_dir() else []
    return [f.read_bytes() for f in files] or seed_inputs()[target]


if __name__ == "__main__":
    for name, n in write_corpus().items():
        print(f"{name:>14}: {n} seeds")
