"""`bryson`: Q and R from tolerances, the design they give, and the lesson's checkpoints.

Mostly arithmetic, shown so a student can check the lesson's numbers: Q = diag(1/x_max²),
R = 1/u_max², the LQR gain, its closed-loop poles (discrete and continuous), ωn and ζ, the
analytic critical delay — and one step response over the socket, so the design is seen
working on the (emulated) controller. The checkpoints are checked (`checks`, see
`client.experiments.checks`): scaling Q and R together leaves K unchanged (both gains shown),
360·f·τ for the lesson's two delays, the camera-aliasing example and, when the settings are
the lesson's, its design figures and its step response, each to the digits the lesson prints.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..control import (
    alias_frequency,
    ctrb,
    delay_phase_deg,
    discrete_pole_to_continuous,
    is_controllable,
)
from ..loop import Trace
from .checks import Check, as_dicts
from .lesson import LESSON_TOLERANCES, bryson_design, finite, lqr_design, plant
from .metrics import host_timing, step_figures
from .session import Session

SCALE = 10.0
"""Checkpoint 02: a teammate multiplies both Q and R by 10."""
DELAY_PHASE_EXAMPLES = ((2.0, 0.1), (1.0, 0.25))
"""(f Hz, τ s): the lesson's 2 Hz loop through 100 ms, and checkpoint 03's 1 Hz through 250 ms."""
ALIAS_EXAMPLE = (18.0, 30.0)
"""An 18 Hz vibration seen by a 30 fps camera."""


@dataclass(frozen=True)
class LessonFigures:
    """The lesson's own figures for its settings (0.05 rad, 1 rad/s, 8 rad/s², 100 Hz,
    0.05 rad step), to the digits it prints them; each check's tolerance is half that digit."""

    delay_phase_deg: tuple[float, float] = (72.0, 90.0)
    alias_hz: float = 12.0
    K: tuple[float, float] = (145.1, 18.5)
    wn_rad_s: float = 12.6
    zeta: float = 0.77
    critical_delay_ms: float = 60.0
    settle_s: float = 0.52
    peak_u: float = 7.3


LESSON = LessonFigures()
SAME_K_REL = 1e-9
"""Checkpoint 02's "K unchanged": exact in exact arithmetic; the two DARE solves differ by
rounding only (measured: 4e-16 of max |K|)."""
SETTLE_TOL_S = {"virtual": 0.005, "realtime": 0.035}
"""The lesson prints settling to two decimals, the 10 ms tick: half a tick of rounding, which
lockstep reproduces exactly; in realtime a burst of late ticks on a shared host moves one step
by a tick or two (0.54 s measured under load), so three ticks plus the rounding."""


@dataclass(frozen=True)
class BrysonSettings:
    q_tol: float = LESSON_TOLERANCES[0]
    v_tol: float = LESSON_TOLERANCES[1]
    u_tol: float = LESSON_TOLERANCES[2]
    step: float = 0.05
    rate_hz: float = 100.0
    step_seconds: float = 3.0

    @property
    def lesson(self) -> bool:
        """The lesson's own settings: its figures apply (otherwise only the checkpoints do)."""
        return (self.q_tol, self.v_tol, self.u_tol) == LESSON_TOLERANCES and (
            self.step,
            self.rate_hz,
        ) == (0.05, 100.0)


async def run_bryson(
    session: Session,
    settings: BrysonSettings,
    on_trace: Callable[[str, Trace], None] | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    dt = 1.0 / settings.rate_hz
    A, B = plant(settings.rate_hz)
    design = bryson_design(settings.q_tol, settings.v_tol, settings.u_tol, settings.rate_hz)
    scaled = lqr_design(SCALE * design.Q, SCALE * design.R, settings.rate_hz)
    s = discrete_pole_to_continuous(design.poles, dt)
    if progress:
        progress("step response over the socket")
    K = design.K.ravel()
    trace = await session.step_response(
        K, settings.step, round(settings.step_seconds * settings.rate_hz)
    )
    if on_trace:
        on_trace("step", trace)
    await session.fresh_start(0.0)
    figures = step_figures(trace, settings.step)
    settle = None if figures["diverged"] else finite(float(figures["settle_s"]))
    alias = alias_frequency(*ALIAS_EXAMPLE)
    phases = [delay_phase_deg(f, tau) for f, tau in DELAY_PHASE_EXAMPLES]
    diff = float(np.max(np.abs(scaled.K - design.K)))
    checks = [
        Check.equal("the plant is controllable", is_controllable(A, B), True),
        Check.at_most(
            f"checkpoint 02: Q and R × {SCALE:g} leave K unchanged (max |K' − K| / max |K|)",
            diff / float(np.max(np.abs(design.K))),
            SAME_K_REL,
        ),
        *(
            Check.near(f"delay phase 360 · {f:g} Hz · {tau * 1e3:g} ms", phi, lesson, 0.5, "°")
            for (f, tau), phi, lesson in zip(
                DELAY_PHASE_EXAMPLES, phases, LESSON.delay_phase_deg, strict=True
            )
        ),
        Check.near(
            f"aliasing: {ALIAS_EXAMPLE[0]:g} Hz seen at {ALIAS_EXAMPLE[1]:g} Hz",
            alias,
            LESSON.alias_hz,
            0.5,
            "Hz",
        ),
        Check.settles("the step settles (1 %) within the run", settle, settings.step_seconds),
    ]
    if settings.lesson:
        K_lesson = LESSON.K
        checks += [
            Check.near("K kp as the lesson's", float(K[0]), K_lesson[0], 0.05),
            Check.near("K kd as the lesson's", float(K[1]), K_lesson[1], 0.05),
            Check.near("ωn as the lesson's", design.wn_rad_s, LESSON.wn_rad_s, 0.05, "rad/s"),
            Check.near("ζ as the lesson's", design.zeta, LESSON.zeta, 0.005),
            Check.equal(
                "critical delay as the lesson's",
                design.critical_delay_ms,
                LESSON.critical_delay_ms,
                "ms",
            ),
            Check.near(
                "settling over the socket as the lesson's",
                settle,
                LESSON.settle_s,
                SETTLE_TOL_S["virtual" if session.virtual else "realtime"],
                "s",
            ),
            Check.near(
                "peak command over the socket as the lesson's",
                float(figures["peak_u"]),
                LESSON.peak_u,
                0.05,
                "rad/s²",
            ),
        ]
    return {
        "experiment": "bryson",
        "target": session.target,
        "delay_at": session.delay_at,
        "clock": session.clock,
        "rate_hz": settings.rate_hz,
        "step_rad": settings.step,
        "tolerances": {
            "position_rad": settings.q_tol,
            "velocity_rad_s": settings.v_tol,
            "command": settings.u_tol,
        },
        "controllable": is_controllable(A, B),
        "controllability_det": float(np.linalg.det(ctrb(A, B))),
        **design.as_dict(),
        "poles_s": [[float(p.real), float(p.imag)] for p in np.atleast_1d(s)],
        "bandwidth_hz": design.bandwidth_hz,
        "step": {
            "settle_s": settle,
            "peak_u": float(figures["peak_u"]),
            "diverged": bool(figures["diverged"]),
            "host_timing": host_timing(trace),
        },
        "checks": as_dicts(checks),
        "checkpoints": {
            "scaled_QR": {
                "factor": SCALE,
                "K": K.tolist(),
                "K_scaled": scaled.K.ravel().tolist(),
                "max_abs_diff": diff,
            },
            "delay_phase": [
                {"f_hz": f, "tau_s": tau, "phi_deg": phi}
                for (f, tau), phi in zip(DELAY_PHASE_EXAMPLES, phases, strict=True)
            ],
            "alias": {
                "f_hz": ALIAS_EXAMPLE[0],
                "fs_hz": ALIAS_EXAMPLE[1],
                "alias_hz": alias,
            },
        },
    }


def _complex(pair: list[float], digits: int) -> str:
    re, im = pair
    return f"{re:.{digits}f} ± {abs(im):.{digits}f}j" if im else f"{re:.{digits}f}"


def _distinct(poles: list[list[float]]) -> list[list[float]]:
    """One of each conjugate pair (the ± already says the other)."""
    return [p for p in poles if p[1] >= 0]


def format_table(result: dict[str, Any]) -> str:
    tol = result["tolerances"]
    Q, R = result["Q"], result["R"]
    K = result["K"]
    crit = result["critical_delay_ms_analytic"]
    step = result["step"]
    settle = (
        "diverged"
        if step["diverged"]
        else ("unsettled" if step["settle_s"] is None else f"{step['settle_s']:.2f} s")
    )
    cp = result["checkpoints"]
    scaled = cp["scaled_QR"]
    lines = [
        f"Bryson's rule (on the {result.get('target', 'emulator')}, {result['clock']} clock, "
        f"{result['rate_hz']:g} Hz host loop): "
        f"tolerances {tol['position_rad']:g} rad, {tol['velocity_rad_s']:g} rad/s, "
        f"{tol['command']:g} rad/s²",
        f"  Q = diag({Q[0][0]:g}, {Q[1][1]:g})   R = {R[0][0]:g} (= 1/{1 / R[0][0]:g})",
        f"  plant: exact ZOH double integrator, controllable: {result['controllable']} "
        f"(det C = {result['controllability_det']:.3g})",
        "design:",
        f"  K = ({K[0]:.1f}, {K[1]:.1f})",
        "  poles z = " + ", ".join(_complex(p, 4) for p in _distinct(result["poles"])),
        "  poles s = " + ", ".join(_complex(p, 2) for p in _distinct(result["poles_s"])) + " rad/s",
        f"  ωn = {result['wn_rad_s']:.1f} rad/s ({result['bandwidth_hz']:.1f} Hz), "
        f"ζ = {result['zeta']:.2f}",
        "  critical delay (analytic) = " + ("none" if crit is None else f"{crit:.0f} ms"),
        f"over the socket: {result['step_rad']:g} rad step settles (1 %) in {settle}, "
        f"peak command {step['peak_u']:.1f}",
        "checkpoints (checked: see the checks line):",
        f"  Q and R both × {scaled['factor']:g}: K = ({scaled['K'][0]:.9f}, {scaled['K'][1]:.9f})",
        f"  {'':>18}K' = ({scaled['K_scaled'][0]:.9f}, {scaled['K_scaled'][1]:.9f})  "
        f"max |K' − K| = {scaled['max_abs_diff']:.1e}",
    ]
    for ex in cp["delay_phase"]:
        lines.append(
            f"  delay phase: 360 · {ex['f_hz']:g} Hz · {ex['tau_s'] * 1e3:g} ms = "
            f"{ex['phi_deg']:.0f}°"
        )
    alias = cp["alias"]
    lines.append(
        f"  aliasing: {alias['f_hz']:g} Hz sampled at {alias['fs_hz']:g} Hz appears at "
        f"{alias['alias_hz']:g} Hz"
    )
    return "\n".join(lines)
