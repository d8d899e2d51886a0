"""A seeded mutational fuzzer over `fuzz.targets`, in process and without dependencies.

It is not coverage-guided (atheris is, see `fuzz.runner`); it is deterministic from its seed,
runs where atheris has no wheel, and keeps going after a finding so one run reports them all.
A hang is an input that runs longer than `hang_s` (SIGALRM interrupts it).
"""

from __future__ import annotations

import contextlib
import signal
import time
import traceback
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from .mutate import Mutator
from .targets import TARGETS, selector


class Hang(Exception):
    """Raised by SIGALRM inside a target that ran too long."""


@dataclass
class Finding:
    kind: str
    """"crash" (an exception other than the decoder's `ProtocolError`) or "hang"."""
    target: str
    data: bytes
    mutation: str
    error: str

    def as_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "target": self.target,
            "input_hex": self.data.hex(),
            "mutation": self.mutation,
            "error": self.error,
        }


@dataclass
class EngineResult:
    target: str
    inputs: int = 0
    seconds: float = 0.0
    findings: list[Finding] = field(default_factory=list)
    selectors: Counter[str] = field(default_factory=Counter)
    slowest_s: float = 0.0

    @property
    def crashes(self) -> int:
        return sum(f.kind == "crash" for f in self.findings)

    @property
    def hangs(self) -> int:
        return sum(f.kind == "hang" for f in self.findings)

    def as_dict(self) -> dict[str, Any]:
        return {
            "target": self.target,
            "engine": "mutation",
            "inputs": self.inputs,
            "seconds": self.seconds,
            "crashes": self.crashes,
            "hangs": self.hangs,
            "slowest_input_ms": self.slowest_s * 1e3,
            "selectors": dict(self.selectors),
            "findings": [f.as_dict() for f in self.findings[:20]],
        }


@contextlib.contextmanager
def _alarm(seconds: float) -> Iterator[None]:
    def ring(_sig: int, _frame: object) -> None:
        raise Hang(f"no return within {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, ring)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)


def run(
    target: str,
    seeds: Sequence[bytes],
    inputs: int,
    seed: int = 0,
    max_seconds: float = 600.0,
    hang_s: float = 2.0,
    max_findings: int = 50,
) -> EngineResult:
    """Feed `inputs` mutants of `seeds` (and the seeds themselves) to `target`."""
    function = TARGETS[target]
    mutator = Mutator(seeds, seed)
    result = EngineResult(target)
    start = time.perf_counter()
    deadline = start + max_seconds
    pool = list(seeds)
    with _alarm(hang_s):
        for n in range(inputs):
            if n < len(seeds):
                how, data = "seed", seeds[n]
            else:
                # Mostly mutate seeds; sometimes a mutant of a recent mutant (deeper stacks).
                base = pool[-1 - mutator.rng.randrange(min(len(pool), 64))]
                how, data = mutator.mutate(base if mutator.rng.random() < 0.3 else None)
                if n % 16 == 0:
                    pool.append(data)
                    del pool[: max(0, len(pool) - 4096)]
            chosen = selector(target, data)
            if chosen is not None:
                result.selectors[chosen] += 1
            t0 = time.perf_counter()
            signal.setitimer(signal.ITIMER_REAL, hang_s)
            try:
                function(data)
            except Hang as exc:
                result.findings.append(Finding("hang", target, data, how, str(exc)))
            except Exception as exc:
                error = "".join(traceback.format_exception_only(exc)).strip()
                result.findings.append(Finding("crash", target, data, how, error))
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0.0)
            elapsed = time.perf_counter() - t0
            result.slowest_s = max(result.slowest_s, elapsed)
            result.inputs = n + 1
            if len(result.findings) >= max_findings or (n % 1024 == 0 and t0 > deadline):
                break
    result.seconds = time.perf_counter() - start
    return result
