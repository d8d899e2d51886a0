"""The loop timing's window: the last N values in a fixed array, oldest first."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from hostio.timerfd import Ring, TickTiming


@given(size=st.integers(1, 50), values=st.lists(st.floats(-1e3, 1e3), max_size=200))
def test_a_ring_keeps_the_last_values_in_order(size: int, values: list[float]) -> None:
    ring = Ring(size)
    for v in values:
        ring.append(v)
    kept = values[-size:]
    assert len(ring) == len(kept)
    assert ring.values().tolist() == kept
    assert ring.latest(3).tolist() == kept[-3:]
    assert ring.last(default=-7.0) == (kept[-1] if kept else -7.0)
    ring.clear()
    assert len(ring) == 0 and ring.values().size == 0


def test_the_tick_timing_window_has_a_fixed_size_from_the_start() -> None:
    """Minutes of ticks cost the same memory at the first tick as after the window filled."""
    timing = TickTiming(window=1000)
    for k in range(2500):
        timing.record(k * 1e-6, k % 2)
    summary = timing.summary()
    assert summary["samples"] == 1000 and summary["ticks"] == 2500 + 1250
    assert summary["lateness_ms_max"] == np.float64(2499e-3)
