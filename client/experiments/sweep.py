"""`sweep`: the lesson's Q/R table, measured over the socket, beside the analytic figures.

For each R: the LQR gain of the exact ZOH double integrator, a 0.05 rad step regulated by the
host loop through the emulator (1 % settling time, peak command), the closed-loop ωn and ζ
from the discrete poles, and the critical delay measured by raising the emulator's uplink
delay in 10 ms steps until the loop diverges, next to the analytic spectral-radius figure.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..control import (
    bryson,
    c2d_zoh,
    critical_delay_ticks,
    dlqr,
    double_integrator,
    natural_frequency_damping,
)
from ..loop import Trace
from .metrics import diverged, step_figures
from .session import Session

LESSON_R = (0.25, 0.015625, 0.0009765625)


@dataclass(frozen=True)
class SweepSettings:
    R: tuple[float, ...] = LESSON_R
    q_tol: float = 0.05
    v_tol: float = 1.0
    step: float = 0.05
    rate_hz: float = 100.0
    step_seconds: float = 3.0
    delay_seconds: float = 8.0
    delay_step_ms: float = 10.0
    max_delay_ms: float = 300.0


def design(settings: SweepSettings, r: float) -> dict[str, Any]:
    dt = 1.0 / settings.rate_hz
    A, B = c2d_zoh(*double_integrator(), dt)
    Q, _ = bryson([settings.q_tol, settings.v_tol], [1.0])
    K, _, E = dlqr(A, B, Q, np.array([[r]]))
    wn, zeta = natural_frequency_damping(E, dt)
    ticks = critical_delay_ticks(A, B, K)
    return {
        "K": K.ravel(),
        "wn_rad_s": float(wn),
        "zeta": float(zeta),
        "critical_delay_ms_analytic": None if ticks is None else ticks * dt * 1e3,
    }


async def run_sweep(
    session: Session,
    settings: SweepSettings,
    on_trace: Callable[[str, Trace], None] | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    rows = []
    for r in settings.R:
        d = design(settings, r)
        K = d["K"]
        steps = round(settings.step_seconds * settings.rate_hz)
        if progress:
            progress(f"R = {r:g}: step response")
        trace = await session.step_response(K, settings.step, steps)
        if on_trace:
            on_trace(f"R={r:g}/step", trace)
        figures = step_figures(trace, settings.step)
        timing = _timing(trace)
        critical = None
        delay_ms = settings.delay_step_ms
        while delay_ms <= settings.max_delay_ms:
            if progress:
                progress(f"R = {r:g}: delay {delay_ms:.0f} ms ({session.delay_at})")
            steps = round(settings.delay_seconds * settings.rate_hz)
            trace = await session.step_response(K, settings.step, steps, uplink_delay_ms=delay_ms)
            timing = _timing(trace, timing)
            if diverged(trace, settings.step):
                critical = delay_ms
                if on_trace:
                    on_trace(f"R={r:g}/delay={delay_ms:.0f}ms", trace)
                break
            delay_ms += settings.delay_step_ms
        await session.fresh_start(0.0)
        rows.append(
            {
                "R": r,
                "K": [float(k) for k in K],
                "settle_s": figures["settle_s"],
                "peak_u": figures["peak_u"],
                "wn_rad_s": d["wn_rad_s"],
                "zeta": d["zeta"],
                "critical_delay_ms": critical,
                "critical_delay_ms_analytic": d["critical_delay_ms_analytic"],
                "host_timing": timing,
            }
        )
    return {
        "experiment": "sweep",
        "target": session.target,
        "delay_at": session.delay_at,
        "clock": session.clock,
        "rate_hz": settings.rate_hz,
        "step_rad": settings.step,
        "Q": np.diag([1 / settings.q_tol**2, 1 / settings.v_tol**2]).tolist(),
        "rows": rows,
    }


def _timing(trace: Trace, so_far: dict[str, Any] | None = None) -> dict[str, Any]:
    """How well the host kept its period over a row's runs (realtime figures need it)."""
    late = max(trace.lateness_ms, default=0.0)
    before = so_far or {"deadline_misses": 0, "stale_ticks": 0, "max_lateness_ms": 0.0}
    return {
        "deadline_misses": before["deadline_misses"] + trace.deadline_misses,
        "stale_ticks": before["stale_ticks"] + trace.stale_ticks,
        "max_lateness_ms": max(before["max_lateness_ms"], late),
    }


def format_table(result: dict[str, Any]) -> str:
    head = (
        f"{'R':>10}  {'K = (kp, kd)':>16}  {'settle':>7}  {'peak u':>7}  {'wn':>6}  {'zeta':>5}  "
        f"{'crit. delay':>11}  {'analytic':>8}"
    )
    lines = [
        f"sweep on the {result.get('target', 'emulator')} ({result['clock']} clock, "
        f"{result['rate_hz']:g} Hz host loop, delay at {result.get('delay_at', 'link')})",
        head,
    ]
    for row in result["rows"]:
        k = row["K"]
        crit = "none" if row["critical_delay_ms"] is None else f"{row['critical_delay_ms']:.0f} ms"
        ana = (
            "none"
            if row["critical_delay_ms_analytic"] is None
            else f"{row['critical_delay_ms_analytic']:.0f} ms"
        )
        lines.append(
            f"{row['R']:>10.7g}  ({k[0]:6.1f}, {k[1]:5.1f})  {row['settle_s']:6.2f}s  "
            f"{row['peak_u']:7.1f}  {row['wn_rad_s']:6.1f}  {row['zeta']:5.2f}  "
            f"{crit:>11}  {ana:>8}"
        )
    starved = [row for row in result["rows"] if row.get("host_timing", {}).get("deadline_misses")]
    for row in starved:
        t = row["host_timing"]
        lines.append(
            f"  R = {row['R']:g}: {t['deadline_misses']} deadline misses, {t['stale_ticks']} "
            f"stale ticks, lateness up to {t['max_lateness_ms']:.1f} ms (host timing)"
        )
    return "\n".join(lines)
