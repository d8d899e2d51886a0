"""Where the controller's ticks fall on the host's clock, from the timestamps of its outputs.

Why the host loop cares: the controller samples the arm at each of its ticks (2 ms) and applies
a command at the first tick after it arrives. A host tick that polls just before a controller
tick reads a sample almost 2 ms old, and its command, arriving just after that tick, waits
another 2 ms: 4 ms from the state the controller saw to the command acting on it, where a tick
polled just after a controller tick gets 2 ms. With a 10 ms host period (five controller ticks)
the phase between the two loops is fixed for a whole run, so a run is either all 2 ms or all
4 ms, and the lesson's settling times and critical delays move with it. Putting the host's
ticks at a known phase makes every run the same loop.

The estimate needs only what every output carries: the controller's timestamp of its sample
(µs on its own clock). A poll sent at host time p reaches the controller after the uplink's
delay and is answered with the newest sample, so (p − timestamp) is the offset between the two
clocks, less the uplink delay, plus the sample's age when the poll arrived. Over polls spread
across a few controller periods the smallest of these has an age near zero: it dates, in the
host's send times, the instant a datagram reaches the controller at one of its ticks (late by
that small age, never early), with no guess at how the round trip splits into up and down. A
controller whose timestamps are not on a regular grid gives no estimate, and the host loop then
starts at any phase, as it would without this.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise

GRID_SLACK_US = 2
"""Timestamps are whole µs: a stamp may sit this far off the grid and still be on it."""


@dataclass(frozen=True)
class TickGrid:
    tick_s: float
    """A host send time (monotonic, s) whose datagram reaches the controller at a tick."""
    period_s: float
    """The controller's period, from the spacing of its timestamps."""

    def next_at(self, t_s: float, lead_s: float) -> float:
        """The first send time at or after `t_s` whose datagram arrives `lead_s` after a tick."""
        periods = -((self.tick_s + lead_s - t_s) // self.period_s)  # ceiling division
        return self.tick_s + lead_s + max(periods, 0.0) * self.period_s


def tick_grid(probes: Sequence[tuple[float, int]]) -> TickGrid | None:
    """The controller's tick grid from (sent_s, timestamp_us) of polls and their replies.

    None when there is no grid to see: fewer than three distinct timestamps, fewer than two
    polls per timestamp on average (a controller that stamps each reply as it sends it), or
    timestamps that are not whole multiples of one period apart."""
    stamps = sorted({stamp for _, stamp in probes})
    steps = [b - a for a, b in pairwise(stamps)]
    if len(steps) < 2 or 2 * len(stamps) > len(probes):
        return None  # too few ticks seen, or a stamp per reply rather than per tick
    shortest = min(steps)
    if shortest <= GRID_SLACK_US:
        return None
    periods = [round(step / shortest) for step in steps]
    if any(
        abs(step - n * shortest) > n * GRID_SLACK_US for step, n in zip(steps, periods, strict=True)
    ):
        return None
    period_us = (stamps[-1] - stamps[0]) / sum(periods)  # the whole span: no rounding left
    offset_s = min(sent - stamp * 1e-6 for sent, stamp in probes)
    return TickGrid(stamps[-1] * 1e-6 + offset_s, period_us * 1e-6)
