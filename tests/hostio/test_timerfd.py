"""The timerfd's deadlines: written to the nanosecond, whatever fraction a float carries."""

from __future__ import annotations

import select

from hypothesis import given
from hypothesis import strategies as st

from hostio.timerfd import TimerFd, _set, _Timespec, monotonic


@given(st.floats(0.0, 1e7, allow_nan=False))
def test_a_deadline_is_a_valid_timespec_within_a_nanosecond(seconds: float) -> None:
    spec = _Timespec()
    _set(spec, seconds)
    assert 0 <= spec.tv_nsec < 1_000_000_000  # the kernel refuses 10⁹ (EINVAL)
    assert abs(spec.tv_sec + spec.tv_nsec * 1e-9 - seconds) <= 1e-9 + seconds * 1e-15


def test_a_fraction_that_rounds_to_a_whole_second_carries() -> None:
    spec = _Timespec()
    _set(spec, 41.9999999999)
    assert (spec.tv_sec, spec.tv_nsec) == (42, 0)


def test_an_armed_timer_fires_and_a_disarmed_one_does_not() -> None:
    timer = TimerFd()
    try:
        timer.arm(monotonic())  # already due: it fires at once
        assert select.select([timer.fd], [], [], 5.0)[0] == [timer.fd]
        assert timer.expirations() == 1
        timer.arm(monotonic() + 3600.0)
        timer.disarm()
        assert select.select([timer.fd], [], [], 0.0)[0] == []
        assert timer.expirations() == 0
    finally:
        timer.close()
