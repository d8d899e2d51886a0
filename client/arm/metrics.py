"""Figures of an arm run, from what came back over the socket (never from the model).

Errors are e = q − q_ref per arm joint (the reference the controller was given at that tick).
Settling is measured about the *final* value: dry friction stops a joint anywhere inside its
dead band f / k_p, so "within x of the reference" would time the friction, not the loop; the
steady error beside it says where the joint stopped.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from protocol.wire import ErrorState

from ..control import settling_time as control_settling_time
from ..control._validation import FloatArray
from ..loop import Trace

if TYPE_CHECKING:
    from .controllers import Record
from .model import N as NJ

SETTLE_BAND_RAD = 0.002
"""Settled: every arm joint within ±2 mrad of where it ends up (about 1 mm at the tool)."""
FINAL_SPAN_S = 0.2
"""The final value is the mean error over the last 0.2 s of the window."""
SATURATION = 0.999
"""|effort| ≥ 99.9 % of effort_max counts as saturated (the firmware clips at effort_max)."""


@dataclass
class ArmRun:
    """One controller's run, as arrays over host ticks (segments joined on one clock)."""

    name: str
    t: FloatArray
    q: FloatArray
    qd: FloatArray
    q_ref: FloatArray
    effort: FloatArray
    """Reported efforts, 7 joints (the drives' output)."""
    command: FloatArray
    disturbance: FloatArray
    error_state: ErrorState
    trace: Trace
    """The host loop's own trace (joined), for rerun."""

    @classmethod
    def of(cls, name: str, trace: Trace, record: Record) -> ArmRun:
        """The run from the loop's trace and the controller's record (the ticks both have)."""
        n = min(len(trace), len(record.t))
        if n == 0:
            raise RuntimeError(f"{name}: the run produced no samples ({trace.error_state.name})")
        a = trace.arrays()
        return cls(
            name=name,
            t=np.array(record.t[:n]),
            q=a["q"][:n, :NJ],
            qd=a["qd"][:n, :NJ],
            q_ref=np.array(record.q_ref[:n]),
            effort=np.array(record.effort[:n]),
            command=np.array(record.command[:n]),
            disturbance=np.array(record.disturbance[:n]),
            error_state=trace.error_state,
            trace=trace,
        )

    @property
    def error(self) -> FloatArray:
        return np.asarray(self.q - self.q_ref, dtype=float)

    def window(self, t0: float, t1: float | None = None) -> np.ndarray:
        end = np.inf if t1 is None else t1
        return (self.t >= t0 - 1e-9) & (self.t < end - 1e-9)

    def value_at(self, t: float) -> FloatArray:
        """The error just before time t (mean of the 0.2 s before it)."""
        w = self.window(t - FINAL_SPAN_S, t)
        return np.asarray(self.error[w].mean(axis=0) if w.any() else self.error[0])


def settling_time(
    t: FloatArray, e: FloatArray, t_event: float, t_end: float, band: float = SETTLE_BAND_RAD
) -> float | None:
    """Time after t_event until every joint stays within ±band of its final value.

    With e_f = mean of e over [t_end − 0.2 s, t_end), the settling time is t_s − t_event with
    t_s the first sample such that max_j |e_j(t) − e_f,j| < band for every t in [t_s, t_end)
    (`client.control.settling_time`, the client's one definition).
    None if the last sample of the window is still outside (it did not settle).
    """
    w = (t >= t_event - 1e-9) & (t < t_end - 1e-9)
    if not w.any():
        return None
    tw, ew = t[w], e[w]
    final = _tail_mean(tw, ew, t_end)
    # The client's one definition (python-control's step_info shape), on the worst joint's
    # deviation from its final value, with the band absolute (x0_mag · frac = band).
    settle = control_settling_time(tw, np.max(np.abs(ew - final), axis=1), band, 1.0)
    if not np.isfinite(settle):
        return None
    return float(settle + tw[0] - t_event)


def _tail_mean(t: FloatArray, e: FloatArray, t_end: float) -> FloatArray:
    """Mean of e over the last 0.2 s before t_end (the last sample if none fall there)."""
    tail = t >= t_end - FINAL_SPAN_S - 1e-9
    return np.asarray(e[tail].mean(axis=0) if tail.any() else e[-1], dtype=float)


def limits_hit(run: ArmRun, effort_max: FloatArray, limits: Any) -> dict[str, Any]:
    """Which limits the run touched: error state, saturated efforts, positions and speeds
    beyond the controller's soft limits (its own error bounds add a tolerance to these)."""
    pmin = np.array([lim.position_min for lim in limits[:NJ]])
    pmax = np.array([lim.position_max for lim in limits[:NJ]])
    vmax = np.array([lim.velocity_max for lim in limits[:NJ]])
    eff = np.abs(run.effort[:, :NJ])
    return {
        "error_state": run.error_state.name.lower(),
        "effort_saturated": [
            int(j) for j in np.flatnonzero((eff >= SATURATION * effort_max).any(0))
        ],
        "position_outside": [
            int(j) for j in np.flatnonzero(((run.q < pmin) | (run.q > pmax)).any(0))
        ],
        "velocity_over": [int(j) for j in np.flatnonzero((np.abs(run.qd) > vmax).any(0))],
    }


def any_limit(hit: dict[str, Any]) -> bool:
    return bool(
        hit["error_state"] != "none"
        or hit["effort_saturated"]
        or hit["position_outside"]
        or hit["velocity_over"]
    )


def figures(
    run: ArmRun,
    effort_max: FloatArray,
    limits: Any,
    t0: float,
    t1: float | None = None,
    settle_from: float | None = None,
    baseline: FloatArray | None = None,
) -> dict[str, Any]:
    """The table's figures over the window [t0, t1): RMS and peak error per joint, peak effort
    per joint and as a fraction of effort_max, settling time after `settle_from`, the final
    (steady) error, and the limits touched. With `baseline`, peaks are also given about it
    (the deviation an event caused, separate from where friction had left the joint)."""
    w = run.window(t0, t1)
    empty = not w.any()
    if empty:  # the run stopped early (an error state): report what there is
        w = np.ones(len(run.t), dtype=bool)
    e = run.error[w]
    end = float(run.t[-1] + 1.0 / run.trace.rate_hz if t1 is None else t1)
    eff = np.abs(run.effort[w, :NJ])
    peak_eff = eff.max(axis=0)
    out: dict[str, Any] = {
        "rms_rad": np.sqrt((e**2).mean(axis=0)).tolist(),
        "rms_all_rad": float(np.sqrt((e**2).mean())),
        "peak_rad": np.abs(e).max(axis=0).tolist(),
        "peak_effort": peak_eff.tolist(),
        "peak_effort_ratio": float((peak_eff / effort_max).max()),
        "peak_effort_joint": int(np.argmax(peak_eff / effort_max)),
        "final_error_rad": _tail_mean(run.t[w], e, end).tolist(),
        "settle_s": None
        if settle_from is None
        else settling_time(run.t, run.error, settle_from, end),
        "limits": limits_hit(run, effort_max, limits),
        "ticks": len(run.t),
        "window_empty": empty,
        "deadline_misses": run.trace.deadline_misses,
        "stale_ticks": run.trace.stale_ticks,
    }
    out["limit_hit"] = any_limit(out["limits"])
    if baseline is not None:
        out["peak_deviation_rad"] = np.abs(e - baseline).max(axis=0).tolist()
    return out
