"""`arm mpc`: the coupled arm's 6×12 LQR against MPC on the same 12-state model, for a move
that saturates the LQR.

From the hover q* (reached by the vendor's position mode) the reference steps to
q_goal = q* + Δ (the shoulder 0.8 rad, by default); both controllers use the linearisation at
q_goal (u* = g(q_goal) as feed-forward) and the LQR's weights. The LQR asks 2.5× the
controller's effort_max and is clipped there; clipped, it is no longer the loop its Riccati
equation analysed, and it drives the shoulder past velocity_max, which the controller (velocity
tolerance 0) answers with a joint-limit error. MPC plans within ±effort_max about u* and within
90 % of velocity_max, over a horizon of N host ticks, solved every tick (DAQP).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ...arm.controllers import StateFeedback, constant
from ...arm.metrics import SATURATION
from ...arm.model import N as NJ
from ...arm.mpc import VELOCITY_MARGIN, StateMpc, hover_mpc
from ...arm.trajectory import Hold
from ..checks import Check, as_dicts
from ._tables import error_table, host_loop_lines, title
from .common import Context

STEP_RAD = (0.0, 1.5, 0.0, 0.0, 0.0, 0.0)
HORIZON = 20
RUN_S = 2.0


def _solve_ms(seconds: list[float]) -> dict[str, float] | None:
    if not seconds:
        return None
    ms = np.asarray(seconds) * 1e3
    return {
        "p50": float(np.percentile(ms, 50)),
        "p99": float(np.percentile(ms, 99)),
        "max": float(ms.max()),
    }


async def run_arm_mpc(ctx: Context) -> dict[str, Any]:
    s = ctx.settings
    model = ctx.model()
    q_goal = np.asarray(s.q_star, dtype=float) + np.asarray(STEP_RAD)
    design = ctx.design(model, q_goal)
    hold = Hold(q_goal)
    e_max = model.effort_max[:NJ]
    x0 = np.concatenate([np.asarray(s.q_star) - q_goal, np.zeros(NJ)])
    asks = design.lin.u - design.lqr.K @ x0
    rows = []
    for name in ("lqr", "mpc"):
        ctx.note(f"mpc: {name}")
        await ctx.start(s.q_star, s.plant_kg)
        common: dict[str, Any] = {
            "feedforward": constant(design.lin.u),
            "mode": s.mode,
            "effort_max": model.effort_max,
            "reference_lead_s": s.dt / 2,
        }
        controller: StateFeedback
        if name == "lqr":
            controller = StateFeedback(hold, gain=constant(design.lqr.K), **common)
        else:
            mpc = hover_mpc(design, model.effort_max, model.velocity_max, HORIZON)
            controller = StateMpc(hold, mpc=mpc, **common)
        # Unguarded (emulator only: the experiment needs its reset): the point is to see the
        # clipped LQR overspeed into the controller's own limit error, and MPC plan to 90 %
        # of velocity_max, both beyond the envelope's 50 %.
        guarded, ctx.session.envelope_on = ctx.session.envelope_on, False
        try:
            run = await ctx.session.run(name, controller, [(RUN_S, None)], s.mode)
        finally:
            ctx.session.envelope_on = guarded
        fig = ctx.figures(run, model, t0=0.0, settle_from=0.0)
        commanded = np.abs(np.asarray(run.command))
        moved = int(np.argmax(np.abs(STEP_RAD)))
        sign = np.sign(STEP_RAD[moved])
        rows.append(
            {
                "controller": name,
                **fig,
                "ticks_at_effort_max": int(np.sum((commanded >= SATURATION * e_max).any(axis=1))),
                "overshoot_rad": max(0.0, float(np.max(sign * run.error[:, moved]))),
                "peak_velocity_rad_s": np.abs(run.qd).max(axis=0).tolist(),
                "solve_ms": _solve_ms(controller.solve_s)
                if isinstance(controller, StateMpc)
                else None,
            }
        )
        ctx.record(run, {"experiment": "mpc", "step_rad": list(STEP_RAD)})
    return {
        **ctx.header("mpc"),
        "q_goal": q_goal.tolist(),
        "step_rad": list(STEP_RAD),
        "horizon": HORIZON,
        "lqr_asks_effort_ratio": float(np.max(np.abs(asks) / e_max)),
        "velocity_max": model.velocity_max[:NJ].tolist(),
        "velocity_margin": VELOCITY_MARGIN,
        "rows": rows,
        "checks": as_dicts(checks(rows)),
    }


def checks(rows: list[dict[str, Any]]) -> list[Check]:
    """MPC's claims on the coupled arm: within every effort and velocity limit (the controller
    raised no error), and settled within the run. The clipped LQR's overspeed is the experiment's
    point, shown in its row, not a failure."""
    mpc = next(r for r in rows if r["controller"] == "mpc")
    return [
        Check.at_most("mpc: peak effort / effort_max", mpc["peak_effort_ratio"], 1.0 + 1e-6),
        Check.equal("mpc: the controller's error state", mpc["limits"]["error_state"], "none"),
        Check.equal("mpc: joints over velocity_max", len(mpc["limits"]["velocity_over"]), 0),
        Check.settles("mpc: settles within the run", mpc["settle_s"], RUN_S),
    ]


def format_mpc(result: dict[str, Any]) -> str:
    step = ", ".join(f"{v:g}" for v in result["step_rad"])
    lines = [
        title(result, "mpc"),
        f"step q* → q* + [{step}] rad; the LQR's first command is "
        f"{result['lqr_asks_effort_ratio']:.2f}× effort_max; MPC horizon {result['horizon']}",
        *error_table(result["rows"]),
    ]
    for row in result["rows"]:
        t = row["solve_ms"]
        solve = "" if t is None else f", solve {t['p50']:.2f}/{t['p99']:.2f}/{t['max']:.2f} ms"
        v = row["peak_velocity_rad_s"]
        j = int(np.argmax(v))
        lines.append(
            f"{row['controller']}: overshoot {row['overshoot_rad'] * 1e3:.1f} mrad, "
            f"{row['ticks_at_effort_max']} ticks at effort_max, peak |q̇| {v[j]:.2f} rad/s "
            f"(j{j}; velocity_max {result['velocity_max'][j]:.2f}){solve}"
        )
    return "\n".join(lines + host_loop_lines(result["rows"]))
