"""`augmented`: the naive Bryson gain against the delay-augmented LQR, at one uplink delay.

The lesson's studio exercise, over the socket: with the emulator's uplink delayed by d host
ticks, the Bryson gain (critical delay 60 ms) diverges at 80 ms, while LQR on the augmented
state z = (x, u_{k-d}, …, u_{k-1}) — the controller keeps the d commands still in flight —
settles. Augmentation does not detune anything: the cost only weights x, so the optimal
augmented loop *is* the undelayed Bryson loop, d ticks later. An undelayed Bryson run is
recorded too, and the augmented positions are compared with it shifted by d ticks.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..control import augment_cost, delay_augment, delayed_closed_loop, dlqr, spectral_radius
from ..loop import Trace
from .checks import Check, as_dicts
from .lesson import LESSON_TOLERANCES, bryson_design, finite, plant
from .metrics import host_timing, step_figures
from .session import Session


@dataclass(frozen=True)
class AugmentedSettings:
    delay_ms: float = 80.0
    q_tol: float = LESSON_TOLERANCES[0]
    v_tol: float = LESSON_TOLERANCES[1]
    u_tol: float = LESSON_TOLERANCES[2]
    step: float = 0.05
    rate_hz: float = 100.0
    step_seconds: float = 3.0

    @property
    def delay_ticks(self) -> int:
        return round(self.delay_ms * self.rate_hz / 1e3)


RUNS = ("undelayed", "naive", "augmented")
SHIFT_TOL_RAD = 1e-6
"""Virtual clock: augmented = undelayed shifted by d ticks, up to float32 on the wire (one ulp
at 0.05 rad is 3.7e-9 rad; the runs measured within 1e-7)."""


def _figures(trace: Trace, step: float, rho: float) -> dict[str, Any]:
    f = step_figures(trace, step)
    return {
        "settle_s": None if f["diverged"] else finite(float(f["settle_s"])),
        "peak_u": float(f["peak_u"]),
        "diverged": bool(f["diverged"]),
        "ticks": len(trace),
        "error_state": trace.error_state.name.lower(),
        "spectral_radius": rho,
        "host_timing": host_timing(trace),
    }


def shift_error(augmented: Trace, undelayed: Trace, d: int, joint: int = 0) -> dict[str, float]:
    """How far the augmented response is from the undelayed one delayed by d ticks.

    q_aug[k + d] = q_und[k] for every k (and q_aug holds q_und[0] for the first d ticks):
    the first augmented command reaches the plant d ticks late, and from then on it is the
    undelayed command sequence.
    """
    qa = augmented.arrays()["q"][:, joint]
    qu = undelayed.arrays()["q"][:, joint]
    n = min(len(qa), len(qu) + d)
    return {
        "ticks": d,
        "max_abs_err_rad": float(np.max(np.abs(qa[d:n] - qu[: n - d]))),
        "hold_max_abs_err_rad": float(np.max(np.abs(qa[: d + 1] - qu[0]))),
    }


async def run_augmented(
    session: Session,
    settings: AugmentedSettings,
    on_trace: Callable[[str, Trace], None] | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    d = settings.delay_ticks
    A, B = plant(settings.rate_hz)
    naive = bryson_design(settings.q_tol, settings.v_tol, settings.u_tol, settings.rate_hz)
    Aa, Ba = delay_augment(A, B, d)
    Qa, Ra = augment_cost(naive.Q, naive.R, d)
    K_aug, _, E_aug = dlqr(Aa, Ba, Qa, Ra)
    K = naive.K.ravel()
    plan = {
        "undelayed": (K, 0, 0.0, spectral_radius(delayed_closed_loop(A, B, K, 0))),
        "naive": (K, 0, settings.delay_ms, spectral_radius(delayed_closed_loop(A, B, K, d))),
        "augmented": (K_aug.ravel(), d, settings.delay_ms, float(np.max(np.abs(E_aug)))),
    }
    steps = round(settings.step_seconds * settings.rate_hz)
    traces: dict[str, Trace] = {}
    result: dict[str, Any] = {
        "experiment": "augmented",
        "target": session.target,
        "delay_at": session.delay_at,
        "clock": session.clock,
        "rate_hz": settings.rate_hz,
        "step_rad": settings.step,
        "delay_ms": settings.delay_ms,
        "delay_ticks": d,
        "Q": naive.Q.tolist(),
        "R": naive.R.tolist(),
    }
    for name in RUNS:
        gain, ticks, delay_ms, rho = plan[name]
        if progress:
            progress(f"{name}: uplink delay {delay_ms:.0f} ms")
        trace = await session.step_response(
            gain, settings.step, steps, delay_ticks=ticks, uplink_delay_ms=delay_ms
        )
        traces[name] = trace
        if on_trace:
            on_trace(f"{name}/delay={delay_ms:.0f}ms", trace)
        result[name] = {
            "K": [float(k) for k in gain],
            "uplink_delay_ms": delay_ms,
            **_figures(trace, settings.step, rho),
        }
    await session.fresh_start(0.0)
    result["shift"] = shift_error(traces["augmented"], traces["undelayed"], d)
    result["checks"] = as_dicts(checks(result, settings, session.clock == "virtual"))
    return result


def checks(result: dict[str, Any], settings: AugmentedSettings, lockstep: bool) -> list[Check]:
    """The undelayed and augmented loops settle; the naive one does what its spectral radius
    says (diverges when ρ >= 1); in lockstep the augmented run is the undelayed one, d ticks
    late (in realtime the delay is not a whole number of ticks, so only the settling is)."""
    within = settings.step_seconds
    naive = result["naive"]
    out = [
        Check.settles("undelayed Bryson loop settles", result["undelayed"]["settle_s"], within),
        Check.settles("augmented LQR settles", result["augmented"]["settle_s"], within),
        (
            Check.never_settles(
                f"naive gain at ρ = {naive['spectral_radius']:.3f}", naive["settle_s"]
            )
            if naive["spectral_radius"] >= 1
            else Check.settles(
                f"naive gain at ρ = {naive['spectral_radius']:.3f} settles",
                naive["settle_s"],
                within,
            )
        ),
    ]
    if lockstep:
        out.append(
            Check.at_most(
                "augmented = undelayed shifted by d ticks (max |Δq|)",
                result["shift"]["max_abs_err_rad"],
                SHIFT_TOL_RAD,
                "rad",
            )
        )
    return out


def format_table(result: dict[str, Any]) -> str:
    d, ms = result["delay_ticks"], result["delay_ms"]
    lines = [
        f"augmented vs naive on the {result.get('target', 'emulator')} ({result['clock']} clock, "
        f"delay at {result.get('delay_at', 'link')}, "
        f"{result['rate_hz']:g} Hz host loop, delay {ms:g} ms = {d} ticks)",
        f"{'controller':>10}  {'delay':>6}  {'gain':<28}  {'rho':>6}  {'settle':>8}  {'peak u':>8}",
    ]
    for name in RUNS:
        run = result[name]
        k = run["K"]
        gain = (
            f"({k[0]:.1f}, {k[1]:.1f})"
            if len(k) == 2
            else f"({k[0]:.1f}, {k[1]:.1f} | {len(k) - 2} in flight)"
        )
        if run["diverged"]:
            settle = "diverged"
        elif run["settle_s"] is None:
            settle = "unsettled"
        else:
            settle = f"{run['settle_s']:.2f}s"
        lines.append(
            f"{name:>10}  {run['uplink_delay_ms']:4.0f}ms  {gain:<28}  "
            f"{run['spectral_radius']:6.3f}  {settle:>8}  {run['peak_u']:8.1f}"
        )
    shift = result["shift"]
    lines.append(
        f"augmented = undelayed shifted by {shift['ticks']} ticks: "
        f"max |Δq| {shift['max_abs_err_rad']:.1e} rad (hold {shift['hold_max_abs_err_rad']:.1e})"
    )
    return "\n".join(lines)
