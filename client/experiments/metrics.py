"""Figures of a recorded step response (from the trace, never from a model)."""

from __future__ import annotations

import numpy as np

from protocol.wire import ErrorState

from ..loop import Trace

DIVERGED_FACTOR = 4.0
"""An error this many times the step is a loop that has gone unstable."""


def settling_time(t: np.ndarray, error: np.ndarray, step: float, frac: float = 0.01) -> float:
    """First time after which |error| stays below frac·step (inf if never)."""
    inside = np.abs(error) < frac * abs(step)
    bad = np.flatnonzero(~inside)
    if bad.size == 0:
        return float(t[0])
    if bad[-1] == len(t) - 1:
        return float("inf")
    return float(t[bad[-1] + 1])


def step_figures(trace: Trace, step: float, joint: int = 0) -> dict[str, float | bool]:
    a = trace.arrays()
    error = a["q"][:, joint] - step
    return {
        "settle_s": settling_time(a["t"], error, step),
        "peak_u": float(np.abs(a["command"][:, joint]).max()),
        "diverged": diverged(trace, step, joint),
    }


def diverged(trace: Trace, step: float, joint: int = 0) -> bool:
    """Unstable: an error state (limits), an error beyond 4× the step, or a growing envelope."""
    if trace.error_state != ErrorState.NONE:
        return True
    error = np.abs(trace.arrays()["q"][:, joint] - step)
    if error.max() > DIVERGED_FACTOR * abs(step):
        return True
    n = len(error)
    second, last = error[n // 4 : n // 2].max(), error[3 * n // 4 :].max()
    return bool(last > second and last > 0.01 * abs(step))
