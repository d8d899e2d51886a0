"""`arm delay`: each controller's critical input delay, from the delayed closed loop and
measured by raising the command delay (the emulator's uplink, or the host's FIFO) until the loop
stops holding."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from protocol.wire import ErrorState

from ...arm.controllers import (
    VendorPosition,
    constant,
    step_disturbance,
    trajectory_feedforward,
)
from ...arm.design import tvlqr_schedule
from ...arm.metrics import ArmRun
from ...arm.model import InputMode
from ...arm.model import N as NJ
from ...arm.trajectory import Hold
from ...control import critical_delay_ticks
from ..checks import Check, as_dicts
from ._tables import title
from .common import DELAY_KICK_S, DELAY_SETTLE_S, DIVERGED_RAD, MOVING_RAD_S, Context, feedback


def diverged(run: ArmRun, baseline: np.ndarray, hold_from: float) -> bool:
    """Not holding: an error state, a deviation beyond 0.15 rad, or still moving at the end
    (RMS joint speed over the last 0.5 s above 0.05 rad/s)."""
    if run.error_state != ErrorState.NONE or run.trace.stopped is not None:
        return True
    w = run.window(hold_from)
    if not w.any():
        return False
    if np.abs(run.error[w] - baseline).max() > DIVERGED_RAD:
        return True
    tail = run.t >= run.t[-1] - 0.5
    return bool(np.sqrt((run.qd[tail] ** 2).mean()) > MOVING_RAD_S)


async def run_delay(ctx: Context) -> dict[str, Any]:
    """Critical delay per controller, measured while tracking the quintic (every joint moving:
    at rest, dry friction holds a delay-destabilised loop still — `delay_motion="hover"` shows
    that for the LQR and PD loops), and from the delayed closed loop: at the hover and as the
    smallest over the frozen-time loops (A_k, B_k, K) along the move."""
    s = ctx.settings
    model = ctx.model()
    design = ctx.design(model)
    traj = s.trajectory()
    schedule = tvlqr_schedule(model, traj, s.tolerances, s.dt, s.mode)
    ff = trajectory_feedforward(model, traj, s.mode)
    hold = Hold(np.asarray(s.q_star, dtype=float))
    kick = step_disturbance(s.disturbance_joint, s.disturbance_nm, DELAY_KICK_S)
    track_s = s.track_lead_s + s.move_s + s.track_tail_s
    at_rest = s.delay_motion == "hover"

    def make(name: str) -> tuple[Any, InputMode | None, float]:
        if name in ("lqr", "pd"):
            K = (design.lqr if name == "lqr" else design.pd).K
            if at_rest:
                c = feedback(s, hold, constant(K), constant(design.lin.u), model, kick)
                return c, s.mode, s.delay_hold_s
            return feedback(s, traj, constant(K), ff, model), s.mode, track_s
        if name == "tvlqr":
            return feedback(s, traj, schedule.gain_at, ff, model), s.mode, track_s
        return VendorPosition(traj, reference_lead_s=s.dt / 2), None, track_s

    along = {
        "lqr": frozen_critical_delay_ms(schedule.discrete, design.lqr.K, s.dt),
        "pd": frozen_critical_delay_ms(schedule.discrete, design.pd.K, s.dt),
        "tvlqr": schedule.frozen_critical_delay_ms(),
        "vendor": None,
    }
    at_hover = {
        "lqr": design.lqr.critical_delay_ms(),
        "pd": design.pd.critical_delay_ms(),
        "tvlqr": schedule.final.critical_delay_ms(),
        "vendor": None,
    }
    rows = []
    for name in s.delay_controllers:
        critical: float | None = None
        tried: list[dict[str, Any]] = []
        delay = s.delay_step_ms
        while delay <= s.max_delay_ms + 1e-9:
            ctx.note(f"delay: {name} at {delay:.0f} ms")
            controller, mode, seconds = make(name)
            await ctx.start(s.q_star, s.plant_kg)

            async def impair(delay_ms: float = delay) -> None:
                await ctx.session.set_delay(delay_ms)

            # The mode switch and a short undelayed hold first: inputs already in flight when
            # the mode changes would be refused (mode mismatch), and a delayed first command
            # would leave the arm on the mode switch's zero effort for the whole delay.
            run = await ctx.session.run(
                f"{name}/delay={delay:.0f}ms",
                controller,
                [(DELAY_SETTLE_S, None), (seconds - DELAY_SETTLE_S, impair)],
                mode,
                s.rate_hz,
            )
            rest = at_rest and name in ("lqr", "pd")
            baseline = run.value_at(DELAY_KICK_S) if rest else np.zeros(NJ)
            bad = diverged(run, baseline, DELAY_SETTLE_S)
            tried.append(
                {
                    "delay_ms": delay,
                    "diverged": bad,
                    "error_state": run.error_state.name.lower(),
                    "peak_rad": float(np.abs(run.error).max(initial=0.0)),
                }
            )
            if bad:
                critical = delay
                ctx.record(run, {"experiment": "delay", "uplink_delay_ms": delay})
                break
            delay += s.delay_step_ms
        rows.append(
            {
                "controller": name,
                "motion": "hover" if at_rest and name in ("lqr", "pd") else "track",
                "critical_delay_ms": critical,
                "critical_delay_ms_analytic": at_hover[name],
                "critical_delay_ms_along_move": along[name],
                "max_tried_ms": s.max_delay_ms,
                "tried": tried,
            }
        )
    await ctx.session.reset(None if ctx.session.hardware else s.plant_kg, 0.0)
    return {
        **ctx.header("delay"),
        "delay_step_ms": s.delay_step_ms,
        "analytic_note": (
            "analytic: first whole-tick delay with rho(delayed closed loop) >= 1 on the hover "
            "model (tvlqr: its final hover gain); along the move: the smallest over frozen-time "
            "loops (A_k, B_k, K_k) every 10 ticks; vendor: closed in the drives, the host's delay "
            "only delays its reference"
        ),
        "rows": rows,
        "checks": as_dicts(checks(rows, s.delay_step_ms)),
    }


def frozen_critical_delay_ms(
    discrete: Sequence[tuple[np.ndarray, np.ndarray]], K: np.ndarray, dt: float, stride: int = 10
) -> float | None:
    """The smallest critical delay of (A_k, B_k, K) over the frozen-time loops of a move."""
    worst: float | None = None
    for a, b in discrete[::stride]:
        ticks = critical_delay_ticks(a, b, K, 100)
        if ticks is not None:
            worst = ticks * dt * 1e3 if worst is None else min(worst, ticks * dt * 1e3)
    return worst


def checks(rows: list[dict[str, Any]], step_ms: float) -> list[Check]:
    """At hover the measured critical delay is the analytic one or one delay step more (the
    plant's dry friction and damping eat the first unstable tick's slow growth), never less; a
    loop closed in the drives (vendor: no analytic figure) has none within the delays tried."""
    out: list[Check] = []
    for row in rows:
        c, measured, analytic = (
            row["controller"],
            row["critical_delay_ms"],
            row["critical_delay_ms_analytic"],
        )
        if analytic is None:
            out.append(
                Check.equal(
                    f"{c}: critical delay within {row['max_tried_ms']:g} ms", measured, None, "ms"
                )
            )
        elif row["motion"] == "hover" and analytic <= row["max_tried_ms"]:
            name = f"{c}: critical delay (analytic {analytic:g} ms, or one step more)"
            out.append(Check.near(name, measured, analytic + step_ms / 2, step_ms / 2, "ms"))
    return out


def format_delay(result: dict[str, Any]) -> str:
    def ms(v: float | None, limit: float | None = None) -> str:
        if v is None:
            return f"> {limit:.0f} ms" if limit is not None else "none"
        return f"{v:.0f} ms"

    lines = [
        title(result, "delay"),
        f"uplink delay raised in {result['delay_step_ms']:g} ms steps until the loop stops holding",
        f"{'controller':<10}  {'motion':<6}  {'measured':>10}  {'analytic':>10}  "
        f"{'along move':>10}",
    ]
    for row in result["rows"]:
        lines.append(
            f"{row['controller']:<10}  {row['motion']:<6}  "
            f"{ms(row['critical_delay_ms'], row['max_tried_ms']):>10}  "
            f"{ms(row['critical_delay_ms_analytic']):>10}  "
            f"{ms(row['critical_delay_ms_along_move']):>10}"
        )
    lines.append(result["analytic_note"])
    return "\n".join(lines)
