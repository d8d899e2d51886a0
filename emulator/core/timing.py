"""The firmware loop's own timing: how late each tick ran and which ticks were missed.

Computed from the `now` the core is given, so the same figures come out of a realtime run
(where lateness is the vCPU's wake-up) and a virtual one (where it is always zero).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hostio.timerfd import Ring, TickTiming


class LoopTiming(TickTiming):
    """`TickTiming` whose counts and percentiles cover the same, resettable window.

    `ticks`/`missed`/`wakeups` count since the last `reset(now)` (or the start); the percentiles
    come from the last `window` wake-ups, whose own ticks and missed ticks are reported beside
    them (`window_ticks`, `window_missed`): until the window fills, both views are the same.

    Lateness is that of the last tick a wake-up ran (always under one period: the ones before
    it count as missed). `stall_ms_*` is how long the oldest tick a wake-up ran had waited,
    missed ticks included: a loop starved for 100 ms shows 100 ms there, not in `lateness`.
    """

    def __init__(self, window: int = 60_000, period_s: float = 0.002) -> None:
        super().__init__(window=window)
        self.period_s = period_s
        self.wakeups = 0
        self.since_s = 0.0
        self.skipped = 0
        self.missed_per_wake = Ring(window, np.int64)

    def record(self, lateness: float, missed: int) -> None:
        super().record(lateness, missed)
        self.wakeups += 1
        self.missed_per_wake.append(missed)

    def reset(self, now: float = 0.0) -> None:
        super().reset()
        self.missed_per_wake.clear()
        self.wakeups = 0
        self.skipped = 0
        self.since_s = now

    def recent(self, wakeups: int) -> tuple[np.ndarray, np.ndarray]:
        """Lateness and missed ticks of the last `wakeups` wake-ups (as many as are kept)."""
        return self.lateness_s.latest(wakeups), self.missed_per_wake.latest(wakeups)

    def summary(self, now: float | None = None) -> dict[str, Any]:
        out: dict[str, Any] = {
            "ticks": self.ticks,
            "missed": self.missed,
            "wakeups": self.wakeups,
            "skipped": self.skipped,
            "since_s": self.since_s,
            **lateness_stats(
                self.lateness_s.values(), self.missed_per_wake.values(), self.period_s
            ),
        }
        out["window_complete"] = out["samples"] == self.wakeups
        if now is not None:
            out["elapsed_s"] = now - self.since_s
        return out


def lateness_stats(
    lateness_s: np.ndarray | list[float], missed: np.ndarray | list[int], period_s: float
) -> dict[str, Any]:
    total_missed = int(np.sum(missed))
    out: dict[str, Any] = {
        "samples": len(lateness_s),
        "window_ticks": len(missed) + total_missed,
        "window_missed": total_missed,
    }
    if len(lateness_s):
        ms = np.asarray(lateness_s) * 1e3
        out.update(
            lateness_ms_mean=float(ms.mean()),
            lateness_ms_p50=float(np.percentile(ms, 50)),
            lateness_ms_p99=float(np.percentile(ms, 99)),
            lateness_ms_max=float(ms.max()),
        )
        stall = ms + np.asarray(missed) * period_s * 1e3
        out.update(stall_ms_p99=float(np.percentile(stall, 99)), stall_ms_max=float(stall.max()))
    return out
