"""`arm hover`: hold q* against a 1 N·m step on the shoulder (the lab's disturbance op, on the
physics itself): the 6×12 LQR, the six per-joint PD loops, and the vendor's position mode.
Emulator only: a real arm has no lab to push it."""

from __future__ import annotations

from typing import Any

import numpy as np

from ...arm.controllers import StateFeedback, VendorPosition, constant, no_disturbance
from ...arm.design import Design
from ...arm.model import InputMode
from ...arm.model import N as NJ
from ...arm.trajectory import Hold
from ..checks import Check, as_dicts
from ._tables import error_table, host_loop_lines, mrad, title
from .common import HOVER_DISTURBANCE, ArmSettings, Context, feedback


def predicted_deviation(design: Design, which: str, settings: ArmSettings) -> list[float]:
    """The linear model's answer (no friction, no damping): peak |δq| per joint under the
    disturbance step, from x_{k+1} = Ad x_k + Bd (−K x_k + d)."""
    gain = design.lqr if which == "lqr" else design.pd
    d = np.zeros(NJ)
    d[settings.disturbance_joint] = settings.disturbance_nm
    x = np.zeros(2 * NJ)
    peak = np.zeros(NJ)
    for _ in range(
        round(max(settings.hover_s - settings.disturbance_at_s, 1.0) * settings.rate_hz)
    ):
        x = gain.Ad @ x + gain.Bd @ (-gain.K @ x + d)
        peak = np.maximum(peak, np.abs(x[:NJ]))
    return peak.tolist()


async def run_hover(ctx: Context) -> dict[str, Any]:
    ctx.session.refuse_on_hardware("hover's 1 N·m step (the lab's disturbance op)")
    s = ctx.settings
    model = ctx.model()
    design = ctx.design(model)
    hold = Hold(np.asarray(s.q_star, dtype=float))
    disturbance = no_disturbance  # the push comes from the lab, on the physics itself

    async def push() -> None:
        await ctx.lab.disturbance(joint=s.disturbance_joint, effort=s.disturbance_nm)

    segments = [(s.disturbance_at_s, None), (s.hover_s - s.disturbance_at_s, push)]
    rows = []
    for name in ("lqr", "pd", "vendor"):
        ctx.note(f"hover: {name}")
        await ctx.start(s.q_star, s.plant_kg)
        controller: StateFeedback | VendorPosition
        if name == "vendor":
            controller = VendorPosition(
                hold, disturbance=disturbance, model=model, reference_lead_s=s.dt / 2
            )
            mode: InputMode | None = None
        else:
            gain = design.lqr if name == "lqr" else design.pd
            controller = feedback(
                s, hold, constant(gain.K), constant(design.lin.u), model, disturbance
            )
            mode = s.mode
        run = await ctx.session.run(name, controller, segments, mode)
        await ctx.lab.disturbance(efforts=[0.0] * 7)
        baseline = run.value_at(s.disturbance_at_s)
        fig = ctx.figures(
            run, model, t0=s.disturbance_at_s, settle_from=s.disturbance_at_s, baseline=baseline
        )
        other = [j for j in range(NJ) if j != s.disturbance_joint]
        dev = np.array(fig["peak_deviation_rad"])
        weighted = np.array(fig["peak_rad"]) / np.asarray(s.tolerances.position_rad)
        row = {
            "controller": name,
            **fig,
            "error_before_rad": baseline.tolist(),
            "peak_other_rad": float(np.max(np.array(fig["peak_rad"])[other])),
            "peak_deviation_other_rad": float(dev[other].max()),
            "peak_deviation_other_joint": int(other[int(np.argmax(dev[other]))]),
            "weighted_peak": float(np.sqrt((weighted**2).sum())),
        }
        if name != "vendor":
            d = np.zeros(NJ)
            d[s.disturbance_joint] = s.disturbance_nm
            gain = design.lqr if name == "lqr" else design.pd
            row["predicted_deviation_rad"] = predicted_deviation(design, name, s)
            row["predicted_static_rad"] = gain.static_response(d).tolist()
        rows.append(row)
        ctx.record(run, {"experiment": "hover", "disturbance": HOVER_DISTURBANCE})
    return {
        **ctx.header("hover"),
        "disturbance": {
            "joint": s.disturbance_joint,
            "effort_nm": s.disturbance_nm,
            "at_s": s.disturbance_at_s,
            "injected": HOVER_DISTURBANCE,
        },
        "design": design.as_dict(),
        "rows": rows,
        "checks": as_dicts(checks(rows)),
    }


def checks(rows: list[dict[str, Any]]) -> list[Check]:
    """Each loop holds the pose against the push within the joints' limits and settles within
    a second; the LQR, which knows the coupling, deviates at the pushed joint no more than PD."""
    out: list[Check] = []
    for row in rows:
        c = row["controller"]
        out.append(Check.equal(f"{c}: within the joints' limits", row["limit_hit"], False))
        out.append(Check.settles(f"{c}: settles after the push", row["settle_s"], 1.0))
    by = {row["controller"]: row for row in rows}
    if "lqr" in by and "pd" in by:
        j = int(np.argmax(by["lqr"]["peak_deviation_rad"]))
        out.append(
            Check.at_most(
                f"lqr: peak deviation at joint {j} / pd's",
                by["lqr"]["peak_deviation_rad"][j] / max(by["pd"]["peak_deviation_rad"][j], 1e-12),
                1.0,
            )
        )
    return out


def format_hover(result: dict[str, Any]) -> str:
    d = result["disturbance"]
    q = ", ".join(f"{v:g}" for v in result["q_star"])
    lines = [
        title(result, "hover"),
        f"hold q* = [{q}] against a {d['effort_nm']:g} N·m step on joint {d['joint']} at "
        f"t = {d['at_s']:g} s ({d['injected']}); errors from the step on",
        *error_table(result["rows"]),
        "deviation the step caused, peak |q − q(t⁻)| (mrad), measured / linear model:",
    ]
    for row in result["rows"]:
        predicted = row.get("predicted_deviation_rad")
        lines.append(
            f"  {row['controller']:<8} {mrad(row['peak_deviation_rad'])}"
            + (f"   model {mrad(predicted)}" if predicted else "")
        )
    lines += host_loop_lines(result["rows"])
    lqr = result["design"]["lqr"]
    lines.append(
        f"LQR coupling: largest off-diagonal gain / largest diagonal = "
        f"{lqr['coupling_ratio']:.2f}; controllable: {result['design']['controllable']}"
    )
    return "\n".join(lines)
