"""Seeded mutations of captured messages: what a buggy driver or a broken network produces.

Every mutation is named, so a finding says how its input was made. `Mutator.mutate` stacks one
to three of them; `Mutator.frame` puts a payload in a configuration-channel frame whose u16
length prefix may itself be corrupted.
"""

from __future__ import annotations

import random
import struct
from collections.abc import Callable, Sequence

INTERESTING_BYTES = (0x00, 0x01, 0x02, 0x04, 0x05, 0x06, 0x07, 0x0D, 0x0E, 0x7F, 0x80, 0xFE, 0xFF)
INTERESTING_FLOATS = (
    *(
        struct.pack("<f", x)
        for x in (0.0, -0.0, 1.0, -1.0, 1e-45, 3.4e38, -3.4e38, 1e30, float("inf"), float("-inf"))
    ),
    b"\x00\x00\xc0\x7f",  # quiet NaN
    b"\x01\x00\x80\x7f",  # signalling NaN
    b"\xff\xff\xff\xff",  # negative NaN with a full payload
)
MAX_LEN = 4200


def _bit_flip(rng: random.Random, data: bytearray) -> str:
    if not data:
        return "bit_flip(empty)"
    for _ in range(rng.choice((1, 1, 2, 4, 8))):
        i = rng.randrange(len(data) * 8)
        data[i // 8] ^= 1 << (i % 8)
    return "bit_flip"


def _byte_set(rng: random.Random, data: bytearray) -> str:
    if not data:
        return "byte_set(empty)"
    i = rng.randrange(min(len(data), 4)) if rng.random() < 0.3 else rng.randrange(len(data))
    data[i] = rng.choice(INTERESTING_BYTES) if rng.random() < 0.7 else rng.randrange(256)
    return "byte_set"


def _float_set(rng: random.Random, data: bytearray) -> str:
    if len(data) < 5:
        return "float_set(short)"
    # Fields sit after a 1- or 2-byte head (command, or command + address), 4-byte aligned.
    head = rng.choice((1, 2, 4))
    slots = (len(data) - head) // 4
    if slots <= 0:
        return "float_set(short)"
    i = head + 4 * rng.randrange(slots)
    data[i : i + 4] = rng.choice(INTERESTING_FLOATS)
    return "float_set"


def _truncate(rng: random.Random, data: bytearray) -> str:
    if not data:
        return "truncate(empty)"
    cut = rng.choice((len(data) - 1, rng.randrange(len(data)), 0, 1))
    del data[max(0, cut) :]
    return "truncate"


def _extend(rng: random.Random, data: bytearray) -> str:
    n = rng.choice((1, 1, 2, 4, 16, 200, rng.randrange(1, 2000)))
    if data and rng.random() < 0.5:
        data += bytes(data[rng.randrange(len(data)) :])[:n]  # repeat a tail
    else:
        data += rng.randbytes(n)
    return "extend"


def _insert(rng: random.Random, data: bytearray) -> str:
    i = rng.randrange(len(data) + 1)
    data[i:i] = rng.randbytes(rng.choice((1, 1, 2, 3, 4, 8)))
    return "insert"


def _delete(rng: random.Random, data: bytearray) -> str:
    if not data:
        return "delete(empty)"
    i = rng.randrange(len(data))
    del data[i : i + rng.choice((1, 1, 2, 4, 16))]
    return "delete"


def _random(rng: random.Random, data: bytearray) -> str:
    data[:] = rng.randbytes(rng.choice((0, 1, 2, 7, 113, 185, rng.randrange(0, 400))))
    return "random"


MUTATIONS: dict[str, Callable[[random.Random, bytearray], str]] = {
    "bit_flip": _bit_flip,
    "byte_set": _byte_set,
    "float_set": _float_set,
    "truncate": _truncate,
    "extend": _extend,
    "insert": _insert,
    "delete": _delete,
    "random": _random,
}
WEIGHTS = {
    "bit_flip": 5,
    "byte_set": 4,
    "float_set": 3,
    "truncate": 2,
    "extend": 2,
    "insert": 2,
    "delete": 2,
    "random": 1,
}


class Mutator:
    """Mutants of `seeds`, reproducible from `seed`."""

    def __init__(self, seeds: Sequence[bytes], seed: int = 0) -> None:
        if not seeds:
            raise ValueError("a mutator needs at least one seed input")
        self.seeds = list(seeds)
        self.rng = random.Random(seed)
        self._names = list(WEIGHTS)
        self._weights = [WEIGHTS[n] for n in self._names]

    def mutate(self, data: bytes | None = None) -> tuple[str, bytes]:
        """(what was done, the mutant) of `data` or of a random seed; sometimes a splice."""
        rng = self.rng
        out = bytearray(data if data is not None else rng.choice(self.seeds))
        done: list[str] = []
        if rng.random() < 0.05 and len(self.seeds) > 1:
            other = rng.choice(self.seeds)
            cut = rng.randrange(len(out) + 1)
            out = out[:cut] + bytearray(other[rng.randrange(len(other) + 1) :])
            done.append("splice")
        for _ in range(rng.choice((1, 1, 1, 2, 3))):
            name = rng.choices(self._names, self._weights)[0]
            done.append(MUTATIONS[name](rng, out))
        return "+".join(done), bytes(out[:MAX_LEN])

    def frame(self, payload: bytes, corrupt_pct: float = 10.0) -> tuple[str, bytes]:
        """`payload` behind a u16 length prefix, corrupted in `corrupt_pct` % of frames."""
        rng = self.rng
        length = len(payload)
        if rng.random() * 100 >= corrupt_pct:
            return "frame", struct.pack("<H", min(length, 0xFFFF)) + payload[:0xFFFF]
        wrong = rng.choice(
            (length + 1, max(0, length - 1), 0, 0xFFFF, 4096, 4097, rng.randrange(0x10000))
        )
        return f"length_prefix({wrong})", struct.pack("<H", wrong) + payload[:0xFFFF]
