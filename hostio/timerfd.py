"""A Linux timerfd: the precise periodic wake-up both the emulator and the host loop use.

asyncio's own timers are too coarse for a 2 ms loop: on an idle machine `asyncio.sleep` pacing
is late by p50 0.63 ms, p99 1.18 ms, a timerfd armed on absolute CLOCK_MONOTONIC deadlines and
watched with `loop.add_reader` by p50 0.07 ms, p99 0.18 ms; on a loaded VM both tails grow
(see `bench/`). Either way the timerfd reports every overrun, so a missed tick is counted, not
hidden. The caller passes absolute deadlines; nothing here decides what time it is for a model.
"""

from __future__ import annotations

import ctypes
import os
import struct
import time

import numpy as np

CLOCK_MONOTONIC = 1
TFD_NONBLOCK = os.O_NONBLOCK
TFD_CLOEXEC = os.O_CLOEXEC
TFD_TIMER_ABSTIME = 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


_libc = ctypes.CDLL(None, use_errno=True)


def _set(spec: _Timespec, seconds: float) -> None:
    """`seconds` into `spec`, to the nanosecond (a fraction that rounds up to a whole second
    carries: the kernel refuses tv_nsec = 10⁹ with EINVAL)."""
    whole = int(seconds)
    nsec = round((seconds - whole) * 1e9)
    if nsec >= 1_000_000_000:
        whole, nsec = whole + 1, 0
    spec.tv_sec, spec.tv_nsec = whole, nsec


class TimerFd:
    """A non-blocking timerfd on CLOCK_MONOTONIC (ctypes; `os.timerfd_*` needs Python 3.13)."""

    def __init__(self) -> None:
        fd = _libc.timerfd_create(CLOCK_MONOTONIC, TFD_NONBLOCK | TFD_CLOEXEC)
        if fd < 0:
            raise OSError(ctypes.get_errno(), "timerfd_create failed")
        self.fd: int = fd
        # One structure, rewritten per call: the daemon re-arms every tick, and building two
        # ctypes structures each time cost a quarter of the call (6.4 → 5.0 µs, best of three).
        self._spec = _Itimerspec()
        self._spec_ref = ctypes.byref(self._spec)

    def arm(self, first_s: float, interval_s: float = 0.0) -> None:
        """Fire at absolute monotonic time `first_s`, then every `interval_s` (0: once)."""
        _set(self._spec.it_interval, interval_s)
        _set(self._spec.it_value, max(first_s, 1e-9))
        if _libc.timerfd_settime(self.fd, TFD_TIMER_ABSTIME, self._spec_ref, None) != 0:
            raise OSError(ctypes.get_errno(), "timerfd_settime failed")

    def disarm(self) -> None:
        spec = _Itimerspec()  # all zero: disarmed
        _libc.timerfd_settime(self.fd, 0, ctypes.byref(spec), None)

    def expirations(self) -> int:
        """Expirations since the last read (0 if a wake-up was spurious)."""
        try:
            return int(struct.unpack("<Q", os.read(self.fd, 8))[0])
        except BlockingIOError:
            return 0

    def close(self) -> None:
        os.close(self.fd)


def monotonic() -> float:
    return time.monotonic()


class Ring:
    """The last `size` values of a stream, in one preallocated array.

    A window of a loop's timing holds minutes of ticks (60 000 at 500 Hz): as a deque of Python
    floats it would grow the process by megabytes over its first minutes and cost a conversion
    of every element at each summary; here its memory is fixed from the start and a summary
    reads the array.
    """

    def __init__(self, size: int, dtype: type = float) -> None:
        self._data: np.ndarray = np.zeros(size, dtype=dtype)
        self._next = 0
        self._count = 0

    def __len__(self) -> int:
        return self._count

    def append(self, value: float) -> None:
        self._data[self._next] = value
        self._next = (self._next + 1) % self._data.size
        self._count = min(self._count + 1, self._data.size)

    def last(self, default: float = 0.0) -> float:
        return float(self._data[self._next - 1]) if self._count else default

    def latest(self, n: int) -> np.ndarray:
        """The last `n` values (as many as are kept), oldest first, as a copy."""
        n = min(n, self._count)
        index = (self._next - n + np.arange(n)) % self._data.size
        return self._data[index]

    def values(self) -> np.ndarray:
        return self.latest(self._count)

    def clear(self) -> None:
        self._next = self._count = 0


class TickTiming:
    """Lateness of each tick's wake-up behind its deadline, and the ticks that were missed."""

    def __init__(self, window: int = 60_000) -> None:
        self.window = window
        self.lateness_s = Ring(window)
        self.ticks = 0
        self.missed = 0

    def record(self, lateness: float, missed: int) -> None:
        self.ticks += 1 + missed
        self.missed += missed
        self.lateness_s.append(lateness)

    def summary(self) -> dict[str, float | int]:
        if not len(self.lateness_s):
            return {"ticks": self.ticks, "missed": self.missed}
        ms = self.lateness_s.values() * 1e3
        return {
            "ticks": self.ticks,
            "missed": self.missed,
            "lateness_ms_p50": float(np.percentile(ms, 50)),
            "lateness_ms_p99": float(np.percentile(ms, 99)),
            "lateness_ms_max": float(ms.max()),
            "samples": int(ms.size),
        }

    def reset(self) -> None:
        self.lateness_s.clear()
        self.ticks = self.missed = 0
