"""Configure/cleanup churn: the vendor driver connects and leaves, over and over, while the
daemon's resident memory and open file descriptors are watched for growth.

A session is what a lab's scripts do all day: `TrossenArmDriver.configure` (TCP connect, the
handshake that names a UDP endpoint, every configuration read) and `cleanup()`. Anything the
daemon keeps per session and never frees shows up as a slope in VmRSS or in /proc/PID/fd.
The first `warmup` cycles are left out of the fit: allocator arenas, import-time caches and
the first log lines grow once and then stay. Linux only (it reads /proc).
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np


def rss_kib(pid: int) -> int:
    """VmRSS of `pid` in KiB (from /proc/PID/status)."""
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError(f"/proc/{pid}/status has no VmRSS line")


def fd_count(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


def settled_fd_count(pid: int, reads: int = 10, interval_s: float = 0.005) -> int:
    """The fewest open fds over a few reads 5 ms apart: the daemon closes a session's socket
    when it next runs after the driver's cleanup, so a single read may still count it."""
    counts = []
    for _ in range(reads):
        counts.append(fd_count(pid))
        time.sleep(interval_s)
    return min(counts)


@dataclass
class ChurnResult:
    """Samples after the warm-up: (cycle, VmRSS KiB, open fds), and their fitted slopes."""

    cycles: int
    warmup: int
    seconds: float
    samples: list[tuple[int, int, int]] = field(default_factory=list)
    rss_slope_kib_per_1000: float = 0.0
    fd_slope_per_1000: float = 0.0
    failed: int = 0
    failures: list[str] = field(default_factory=list)
    """The first ten failed cycles' messages."""

    @property
    def rss_range_kib(self) -> tuple[int, int]:
        values = [s[1] for s in self.samples]
        return min(values), max(values)

    @property
    def fd_range(self) -> tuple[int, int]:
        values = [s[2] for s in self.samples]
        return min(values), max(values)

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["rss_range_kib"], d["fd_range"] = self.rss_range_kib, self.fd_range
        return d

    def summary(self) -> str:
        lo, hi = self.rss_range_kib
        flo, fhi = self.fd_range
        return (
            f"{self.cycles} cycles ({self.warmup} warm-up) in {self.seconds:.1f} s: "
            f"VmRSS {lo / 1024:.1f}–{hi / 1024:.1f} MiB, slope "
            f"{self.rss_slope_kib_per_1000:+.1f} KiB/1000 cycles; fds {flo}–{fhi}, slope "
            f"{self.fd_slope_per_1000:+.2f}/1000 cycles; failed {self.failed}"
        )


def _slope_per_1000(xs: list[int], ys: list[int]) -> float:
    if len(xs) < 2:
        return 0.0
    return float(np.polyfit(np.asarray(xs, float), np.asarray(ys, float), 1)[0] * 1000.0)


def churn(
    ip: str,
    pid: int,
    cycles: int,
    warmup: int,
    samples: int = 50,
    max_seconds: float | None = None,
    configure_timeout_s: float = 5.0,
) -> ChurnResult:
    """`cycles` configure/cleanup sessions of one vendor driver object against the daemon
    at `ip` (process `pid`), sampling it about `samples` times after the warm-up. Stops early
    after `max_seconds` (the result says how many cycles ran). A cycle that raises is
    counted as a failure (its message kept, up to 10) and the churn goes on."""
    import trossen_arm as ta

    driver = ta.TrossenArmDriver()
    every = max(1, (cycles - warmup) // max(1, samples))
    result = ChurnResult(cycles=0, warmup=warmup, seconds=0.0)
    t0 = time.monotonic()
    for n in range(1, cycles + 1):
        try:
            driver.configure(
                ta.Model.wxai_v0,
                ta.StandardEndEffector.wxai_v0_follower,
                ip,
                False,
                configure_timeout_s,
            )
        except RuntimeError as exc:
            result.failed += 1
            if len(result.failures) < 10:
                result.failures.append(f"cycle {n}: {exc}"[:300])
        finally:
            driver.cleanup()
        result.cycles = n
        if n >= warmup and (n - warmup) % every == 0:
            result.samples.append((n, rss_kib(pid), settled_fd_count(pid)))
        if max_seconds is not None and time.monotonic() - t0 > max_seconds:
            break
    result.seconds = time.monotonic() - t0
    xs = [s[0] for s in result.samples]
    result.rss_slope_kib_per_1000 = _slope_per_1000(xs, [s[1] for s in result.samples])
    result.fd_slope_per_1000 = _slope_per_1000(xs, [s[2] for s in result.samples])
    return result
