"""The controller's tick grid, dated from its outputs' timestamps (`client.tick_phase`)."""

from __future__ import annotations

import asyncio
import math
from types import SimpleNamespace
from typing import Any, cast

import pytest
from hypothesis import given
from hypothesis import strategies as st

from client.driver import ConnectionLost
from client.loop import PHASE_LOSSES, PHASE_PROBES, PHASE_ROUNDS, HostLoop
from client.tick_phase import TickGrid, tick_grid

PERIOD_S = 2e-3


def controller_answers(
    origin_s: float, uplink_s: float, sends: list[float], publish_late_s: float = 0.0
) -> list[tuple[float, int]]:
    """(sent_s, timestamp_us) as a 500 Hz controller answers polls: with the sample of its
    last tick before the poll arrived, published `publish_late_s` after that tick, and stamped
    on its own clock (zero at host time `origin_s`), in whole µs."""
    probes = []
    for sent in sends:
        arrival = sent + uplink_s - origin_s
        n = math.floor((arrival - publish_late_s) / PERIOD_S)
        probes.append((sent, round(n * PERIOD_S * 1e6)))
    return probes


def arrival_phase(grid: TickGrid, sent_s: float, origin_s: float, uplink_s: float) -> float:
    return (sent_s + uplink_s - origin_s) % PERIOD_S


@given(
    origin_s=st.floats(0.0, 100.0),
    uplink_s=st.floats(20e-6, 0.2),
    start_s=st.floats(100.0, 200.0),
    spacing_s=st.floats(50e-6, 150e-6),
    publish_late_s=st.floats(0.0, 0.5e-3),
)
def test_a_datagram_sent_on_the_grid_arrives_just_after_a_tick(
    origin_s: float, uplink_s: float, start_s: float, spacing_s: float, publish_late_s: float
) -> None:
    sends = [start_s + i * spacing_s for i in range(math.ceil(3 * PERIOD_S / spacing_s) + 1)]
    grid = tick_grid(controller_answers(origin_s, uplink_s, sends, publish_late_s))
    assert grid is not None
    assert grid.period_s == pytest.approx(PERIOD_S, abs=1e-7)
    sent = grid.next_at(start_s + 1.0, lead_s=0.7e-3)
    assert sent >= start_s + 1.0
    # Late by the smallest age a probe saw (the spacing) and the publication, never early.
    phase = arrival_phase(grid, sent, origin_s, uplink_s)
    assert 0.7e-3 - 2e-6 <= phase <= 0.7e-3 + publish_late_s + spacing_s + 2e-6


def test_next_at_is_the_first_such_time_at_or_after() -> None:
    grid = TickGrid(tick_s=10.0, period_s=PERIOD_S)
    assert grid.next_at(10.0, 0.5e-3) == pytest.approx(10.0005)
    assert grid.next_at(10.0006, 0.5e-3) == pytest.approx(10.0025)
    assert grid.next_at(9.0, 0.5e-3) == pytest.approx(10.0005)  # never before the estimate


def test_timestamps_off_a_grid_give_no_estimate() -> None:
    """A controller that stamps its replies when it sends them (no tick grid to see)."""
    sends = [5.0 + i * 137e-6 for i in range(64)]
    assert tick_grid([(s, round((s + 1e-4) * 1e6)) for s in sends]) is None


def test_too_few_timestamps_give_no_estimate() -> None:
    assert tick_grid([]) is None
    assert tick_grid([(1.0, 2000), (1.001, 4000)]) is None  # one step: no check of the grid


def test_timestamps_that_skip_other_than_whole_periods_give_no_estimate() -> None:
    probes = [(1.0 + i * 1e-4, stamp) for i, stamp in enumerate([0] * 8 + [2000] * 8 + [4000] * 8)]
    assert tick_grid(probes) is not None
    probes[-1] = (probes[-1][0], 7000)  # 1.5 periods after the one before
    assert tick_grid(probes) is None


class ScriptedDriver:
    """The driver as `HostLoop`'s probe sees it, replaying (sent_s, timestamp_us) answers;
    None in the script is a poll that is never answered."""

    def __init__(self, script: list[tuple[float, int] | None]) -> None:
        self.script = iter(script)
        self.polls = 0

    def poll(self) -> None:
        self.polls += 1

    async def wait_output(self, timeout_s: float) -> SimpleNamespace:
        answer = next(self.script)
        if answer is None:
            raise ConnectionLost(f"no output for {timeout_s} s")
        sent, stamp = answer
        rtt = 80e-6
        return SimpleNamespace(
            received_s=sent + rtt, rtt_s=rtt, output=SimpleNamespace(timestamp_us=stamp)
        )

    def drain(self) -> None:
        pass


def on_grid(n: int, start_s: float = 50.0) -> list[tuple[float, int] | None]:
    sends = [start_s + 3e-4 * k for k in range(n)]  # 32 of them span five ticks
    return list(controller_answers(0.0, 60e-6, sends))


def probe(script: list[tuple[float, int] | None]) -> tuple[TickGrid | None, int]:
    driver = ScriptedDriver(script)
    loop = HostLoop(driver=cast(Any, driver), controller=cast(Any, None))
    return asyncio.run(loop._probe_grid()), driver.polls


def test_a_few_unanswered_probes_do_not_lose_the_phase() -> None:
    grid, polls = probe([None] * PHASE_LOSSES + on_grid(PHASE_PROBES))
    assert grid is not None and grid.period_s == pytest.approx(PERIOD_S)
    assert polls == PHASE_LOSSES + PHASE_PROBES


def test_a_spoiled_round_is_probed_again() -> None:
    """A host stall spaced the first round's polls a tick apart: a stamp per reply, no grid."""
    spoiled = [(50.0 + 2e-3 * k, 2000 * k) for k in range(PHASE_PROBES)]
    grid, polls = probe([*spoiled, *on_grid(PHASE_PROBES, start_s=60.0)])
    assert grid is not None and grid.period_s == pytest.approx(PERIOD_S)
    assert polls == 2 * PHASE_PROBES


def test_a_lossy_link_gives_up_on_the_phase_after_a_few_losses_a_round() -> None:
    grid, polls = probe([None] * (PHASE_ROUNDS * (PHASE_LOSSES + 1)))
    assert grid is None
    assert polls == PHASE_ROUNDS * (PHASE_LOSSES + 1)
