"""Measurements of the emulator: each benchmark is a module here that registers itself.

A benchmark is a function of the run's options returning rows (plain dicts, so they go to
JSON unchanged) and a renderer turning those rows into its section of the printed table.
Modules are listed in `MODULES` and imported on demand, so `--only` never pays for the rest.
"""

from __future__ import annotations

import importlib
import os
import resource
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

Row = dict[str, Any]
Renderer = Callable[[list[Row], "Options", dict[str, Any]], str]
"""(rows, options, machine) -> this benchmark's section of the printed table."""


@dataclass(frozen=True)
class Options:
    """What every benchmark is told: how long to measure, and whether this is a quick run."""

    seconds: float
    quick: bool


@dataclass(frozen=True)
class Benchmark:
    name: str
    run: Callable[[Options], list[Row]]
    render: Renderer


REGISTRY: dict[str, Benchmark] = {}
MODULES = ("tick_timing", "rtt", "impairment", "scale", "vendor_drivers", "memory", "client_cost")
"""Benchmark modules in print order; a new benchmark adds its module name here."""


def register(
    name: str, render: Renderer
) -> Callable[[Callable[[Options], list[Row]]], Callable[[Options], list[Row]]]:
    """Decorator: `@register("rtt", render=...)` on `def run(opts) -> list[Row]`."""

    def wrap(run: Callable[[Options], list[Row]]) -> Callable[[Options], list[Row]]:
        REGISTRY[name] = Benchmark(name, run, render)
        return run

    return wrap


def load(names: list[str] | None = None) -> list[Benchmark]:
    """Import the benchmark modules (all, or those named) and return their benchmarks."""
    for module in MODULES if names is None else names:
        if module not in MODULES:
            raise SystemExit(f"bench: no benchmark {module!r}; known: {', '.join(MODULES)}")
        importlib.import_module(f"{__name__}.{module}")
    wanted = MODULES if names is None else tuple(names)
    return [REGISTRY[name] for name in wanted]


class HostLoad:
    """CPU the rest of the host used meanwhile, in cores: the contention behind a timing figure.

    All busy CPU time (/proc/stat) less this process's and its reaped children's (rusage);
    take the reading after any child started meanwhile has been waited for.
    """

    def __init__(self) -> None:
        self._t0, self._busy0, self._ours0 = time.monotonic(), _busy_s(), _ours_s()

    def others_cores(self) -> float | None:
        busy = _busy_s()
        if busy is None or self._busy0 is None:
            return None
        wall = time.monotonic() - self._t0
        others = (busy - self._busy0) - (_ours_s() - self._ours0)
        return max(0.0, others / wall) if wall > 0 else None


def _busy_s() -> float | None:
    """Busy CPU seconds of all cores since boot (everything but idle and iowait)."""
    try:
        with open("/proc/stat") as f:
            fields = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    user, nice, system, _idle, _iowait, irq, softirq, steal = (fields + [0] * 8)[:8]
    return (user + nice + system + irq + softirq + steal) / os.sysconf("SC_CLK_TCK")


def _ours_s() -> float:
    total = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
        usage = resource.getrusage(who)
        total += usage.ru_utime + usage.ru_stime
    return total
