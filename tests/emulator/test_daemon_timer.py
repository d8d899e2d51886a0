"""The shell's one timer: periodic on the tick grid, a one-shot only for what falls between.

A `timerfd_settime` costs microseconds each, so the daemon must not re-arm on every tick and
datagram; and it must never lose a deadline by leaving the timer alone. Driven with a
recording timer in place of the timerfd and the station's clock moved by hand: no sockets,
no sleeping.
"""

from __future__ import annotations

import pytest

from emulator.config import load
from emulator.io import Daemon


class RecordingTimer:
    """A TimerFd that records what it was asked: ("arm", first, interval) or ("disarm",)."""

    def __init__(self) -> None:
        self.calls: list[tuple[float, ...] | tuple[str, ...]] = []

    def arm(self, first_s: float, interval_s: float = 0.0) -> None:
        self.calls.append(("arm", first_s, interval_s))

    def disarm(self) -> None:
        self.calls.append(("disarm",))


def _daemon(rate_hz: str = "500") -> tuple[Daemon, RecordingTimer]:
    argv = ["--plant", "double-integrator", "--arm-ip", "127.0.0.1", "--rate-hz", rate_hz]
    d = Daemon(load(argv))
    timer = RecordingTimer()
    d._timer = timer  # type: ignore[assignment]
    d.station.start(100.0)
    return d, timer


def test_the_next_tick_arms_a_periodic_timer_once_and_the_kernel_keeps_it() -> None:
    d, timer = _daemon()
    station = d.station
    d._rearm(station.get_timer())
    assert timer.calls == [("arm", 100.0, 0.002)]
    for _ in range(50):  # the ticks run; each next deadline is on the grid already armed
        station.tick_index += 1
        d._rearm(station.get_timer())
    assert len(timer.calls) == 1


def test_a_deadline_between_ticks_takes_a_one_shot_then_the_grid_comes_back() -> None:
    d, timer = _daemon()
    station = d.station
    d._rearm(station.get_timer())
    release = station.next_tick_s - 0.0005  # a delayed datagram due before the next tick
    d._rearm(release)
    d._rearm(release)  # the same deadline again (another datagram): no second call
    assert timer.calls[1:] == [("arm", release, 0.0)]
    d._armed = None  # it fired
    d._rearm(station.get_timer())
    assert timer.calls[2:] == [("arm", station.next_tick_s, 0.002)]


def test_a_new_grid_is_armed_anew() -> None:
    d, timer = _daemon()
    d._rearm(d.station.get_timer())
    d.station.start(200.0)  # the controllers power on again: ticks from 200 s
    d._rearm(d.station.get_timer())
    assert timer.calls == [("arm", 100.0, 0.002), ("arm", 200.0, 0.002)]


def test_nothing_due_disarms_once() -> None:
    d, timer = _daemon()
    d._rearm(d.station.get_timer())
    d._rearm(None)
    d._rearm(None)
    assert timer.calls[1:] == [("disarm",)]


@pytest.mark.parametrize("rate_hz", ["300", "700"])
def test_a_period_of_fractional_nanoseconds_is_armed_tick_by_tick(rate_hz: str) -> None:
    """1/300 s is not a whole number of nanoseconds: a periodic timer would drift off the
    station's grid, so each tick is armed as a one-shot at its own time."""
    d, timer = _daemon(rate_hz)
    station = d.station
    for _ in range(3):
        d._rearm(station.get_timer())
        d._armed = None  # it fired
        station.tick_index += 1
    period = 1.0 / float(rate_hz)
    assert timer.calls == [("arm", 100.0 + k * period, 0.0) for k in range(3)]
