"""Figures of a recorded step response (from the trace, never from a model)."""

from __future__ import annotations

import numpy as np

from protocol.wire import ErrorState

from ..control import settling_time as control_settling_time
from ..loop import Trace

DIVERGED_FACTOR = 4.0
"""An error this many times the step is a loop that has gone unstable."""
DECAY_FACTOR = 0.9
"""A stable loop's typical error shrinks by more than this over the second half of a run.

An unstable loop's oscillation grows until the effort limit clips it, and then it keeps a
constant envelope: "the last quarter is larger than the second" is a coin toss there (and
jitter tosses it in realtime). Requiring a decay flags the clipped oscillation too, and
still passes a stable loop near its ceiling (ρ = 0.999 per tick shrinks the error to 0.67
over 400 ticks). The typical error is the median |error| of each quarter, not its peak: a
burst of late ticks on a loaded host re-excites a stable loop briefly, which moves a peak
(measured: 1.66× in a realtime run whose median shrank to 0.36×) but not a median.
"""


def settling_time(t: np.ndarray, error: np.ndarray, step: float, frac: float = 0.01) -> float:
    """1 % settling of a step response: `client.control.settling_time` (inf if never)."""
    return control_settling_time(t, error, abs(step), frac)


FINAL_SPAN_S = 0.5
MOVING_RAD_S = 0.01
"""An arm joint still moving this fast (RMS over the last 0.5 s) has not come to rest."""


def step_figures(
    trace: Trace, step: float, joint: int = 0, start: float = 0.0, inertia: float | None = None
) -> dict[str, float | bool]:
    """Settling and peak command of a step from `start`.

    An arm joint (`inertia` given: its command was sent as τ = inertia·u, reported here as the
    lesson's u) settles about where it comes to rest, not about the reference: dry friction
    stops it anywhere inside its dead band, and the error left there is reported on its own.
    """
    a = trace.arrays()
    error = a["q"][:, joint] - (start + step)
    if inertia is None:
        return {
            "settle_s": settling_time(a["t"], error, step),
            "peak_u": float(np.abs(a["command"][:, joint]).max()),
            "diverged": diverged(trace, step, joint, start),
        }
    final = error[a["t"] >= a["t"][-1] - FINAL_SPAN_S].mean()
    return {
        "settle_s": settling_time(a["t"], error - final, step),
        "peak_u": float(np.abs(a["command"][:, joint]).max()) / inertia,
        "diverged": not_at_rest(trace, step, joint, start),
    }


def not_at_rest(trace: Trace, step: float, joint: int, start: float) -> bool:
    """An arm joint's loop diverged: an error state, a stop by the envelope, an error beyond 4×
    the step, or still moving at the end. Not "the error does not decay": friction holds a
    stable joint still at an error, and a stuck joint is not a diverging one."""
    if trace.error_state != ErrorState.NONE or trace.stopped is not None:
        return True
    a = trace.arrays()
    if np.abs(a["q"][:, joint] - (start + step)).max() > DIVERGED_FACTOR * abs(step):
        return True
    tail = a["t"] >= a["t"][-1] - FINAL_SPAN_S
    return bool(np.sqrt(np.mean(a["qd"][tail, joint] ** 2)) > MOVING_RAD_S)


def diverged(trace: Trace, step: float, joint: int = 0, start: float = 0.0) -> bool:
    """Unstable: an error state (limits), a stop by the safety envelope, an error beyond 4× the
    step, or an error that does not decay over the run's second half (growing, or held up by
    the effort limit)."""
    if trace.error_state != ErrorState.NONE or trace.stopped is not None:
        return True
    error = np.abs(trace.arrays()["q"][:, joint] - (start + step))
    if error.max() > DIVERGED_FACTOR * abs(step):
        return True
    n = len(error)
    second, last = np.median(error[n // 4 : n // 2]), np.median(error[3 * n // 4 :])
    return bool(last > DECAY_FACTOR * second and last > 0.01 * abs(step))


def host_timing(*traces: Trace) -> dict[str, float | int]:
    """How well the host kept its period over one or more runs (a sweep row's step and delay
    runs together): what to check before trusting a realtime figure."""
    late = np.concatenate([np.asarray(t.lateness_ms, dtype=float) for t in traces])
    if late.size == 0:
        late = np.zeros(1)
    return {
        "deadline_misses": sum(t.deadline_misses for t in traces),
        "stale_ticks": sum(t.stale_ticks for t in traces),
        "lateness_ms_p50": float(np.percentile(late, 50)),
        "lateness_ms_p99": float(np.percentile(late, 99)),
        "lateness_ms_max": float(late.max()),
        "phase_locked": all(t.phase_locked for t in traces),
    }
