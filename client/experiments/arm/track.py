"""`arm track`: follow a quintic joint move — the hover LQR as a tracker, with the trajectory's
inverse-dynamics feed-forward, the time-varying LQR, PD with feed-forward, and the vendor's
position mode streamed the same reference."""

from __future__ import annotations

from typing import Any

import numpy as np

from ...arm.controllers import VendorPosition, constant, trajectory_feedforward
from ...arm.design import tvlqr_schedule
from ...arm.model import InputMode
from ..checks import Check, as_dicts
from ._tables import error_table, host_loop_lines, title
from .common import Context, feedback


async def run_track(ctx: Context) -> dict[str, Any]:
    s = ctx.settings
    model = ctx.model()
    design = ctx.design(model)
    traj = s.trajectory()
    ctx.note("track: tvlqr schedule")
    schedule = tvlqr_schedule(model, traj, s.tolerances, s.dt, s.mode)
    ff = trajectory_feedforward(model, traj, s.mode)
    duration = s.track_lead_s + s.move_s + s.track_tail_s
    # The reference's own demand: is the move feasible at all (a reference problem)?
    times = np.arange(0.0, duration, s.dt)
    demand = np.array([np.abs(ff(t)) / model.effort_max for t in times]).max(axis=0)
    plans: dict[str, tuple[Any, InputMode | None]] = {
        "lqr": (
            feedback(s, traj, constant(design.lqr.K), constant(design.lin.u), model),
            s.mode,
        ),
        "lqr+ff": (feedback(s, traj, constant(design.lqr.K), ff, model), s.mode),
        "tvlqr": (feedback(s, traj, schedule.gain_at, ff, model), s.mode),
        "pd+ff": (feedback(s, traj, constant(design.pd.K), ff, model), s.mode),
        "vendor": (VendorPosition(traj, reference_lead_s=s.dt / 2), None),
    }
    rows = []
    for name, (controller, mode) in plans.items():
        ctx.note(f"track: {name}")
        await ctx.start(s.q_star, s.plant_kg)
        run = await ctx.session.run(name, controller, [(duration, None)], mode)
        fig = ctx.figures(run, model, t0=traj.t0, settle_from=traj.t1)
        rows.append({"controller": name, **fig})
        ctx.record(run, {"experiment": "track"})
    return {
        **ctx.header("track"),
        "trajectory": {
            "q0": traj.q0.tolist(),
            "q1": traj.q1.tolist(),
            "t0_s": traj.t0,
            "duration_s": traj.duration_s,
            "peak_velocity_rad_s": traj.peak_velocity().tolist(),
            "peak_acceleration_rad_s2": traj.peak_acceleration().tolist(),
            "feedforward_demand": demand.tolist(),
            "feedforward_demand_max": float(demand.max()),
        },
        "design": design.as_dict(),
        "tvlqr": {
            "ticks": len(schedule.gains),
            "frozen_critical_delay_ms": schedule.frozen_critical_delay_ms(),
        },
        "rows": rows,
        "checks": as_dicts(checks(rows)),
    }


def checks(rows: list[dict[str, Any]]) -> list[Check]:
    """Every loop follows the move within the joints' limits; the time-varying LQR, linearised
    along the move, tracks it with less than half the hover LQR's RMS error."""
    out = [
        Check.equal(f"{row['controller']}: within the joints' limits", row["limit_hit"], False)
        for row in rows
    ]
    by = {row["controller"]: row for row in rows}
    if "tvlqr" in by and "lqr" in by:
        out.append(
            Check.at_most(
                "tvlqr RMS error / hover lqr's",
                by["tvlqr"]["rms_all_rad"] / max(by["lqr"]["rms_all_rad"], 1e-12),
                0.5,
            )
        )
    return out


def format_track(result: dict[str, Any]) -> str:
    tr = result["trajectory"]
    lines = [
        title(result, "track"),
        f"quintic {tr['duration_s']:g} s from q* to [{', '.join(f'{v:g}' for v in tr['q1'])}] "
        f"at t = {tr['t0_s']:g} s; peak speed {max(tr['peak_velocity_rad_s']):.2f} rad/s; "
        f"feed-forward needs {tr['feedforward_demand_max']:.2f} of effort_max; "
        "errors from the move's start, settling from its end",
        *error_table(result["rows"]),
        "RMS over all joints (mrad): "
        + ", ".join(f"{r['controller']} {1e3 * r['rms_all_rad']:.2f}" for r in result["rows"]),
        *host_loop_lines(result["rows"]),
    ]
    return "\n".join(lines)
