"""`arm payload`: the plant's payload jumps 0.2 → 0.5 kg mid-run (the lab's payload op): the
stale LQR, the recomputed one, the stale gain with the new τ*, and the vendor loop. Emulator
only: a real arm's payload is changed by hand, not by an op."""

from __future__ import annotations

from typing import Any

import numpy as np

from ...arm.controllers import VendorPosition, constant, switch_at
from ...arm.model import InputMode
from ...arm.trajectory import Hold
from ..checks import Check, as_dicts
from ._tables import error_table, host_loop_lines, mrad, settle_text, title
from .common import Context, feedback


async def run_payload(ctx: Context) -> dict[str, Any]:
    ctx.session.refuse_on_hardware("payload's mid-run change (the lab's payload op)")
    s = ctx.settings
    before, after = s.plant_kg, s.payload_after_kg
    stale_model = ctx.model(before)
    fresh_model = ctx.model(after)
    stale = ctx.design(stale_model)
    fresh = ctx.design(fresh_model)
    q_star = np.asarray(s.q_star, dtype=float)
    step = np.asarray(s.step_rad, dtype=float)
    t_up, t_back, t_change, t_up2, t_end = s.payload_times_s
    reference = Hold(q_star, ((t_up, step), (t_back, -step), (t_up2, step)))

    async def change() -> None:
        await ctx.lab.payload(after)

    segments = [(t_change, None), (t_end - t_change, change)]
    widen = float(np.abs(step).max())  # the reference steps by this much
    plans: dict[str, tuple[Any, InputMode | None]] = {
        "lqr stale": (
            feedback(s, reference, constant(stale.lqr.K), constant(stale.lin.u), stale_model),
            s.mode,
        ),
        "lqr recomputed": (
            feedback(
                s,
                reference,
                switch_at(t_change, constant(stale.lqr.K), constant(fresh.lqr.K)),
                switch_at(t_change, constant(stale.lin.u), constant(fresh.lin.u)),
                stale_model,
            ),
            s.mode,
        ),
        "lqr new τ* only": (
            feedback(
                s,
                reference,
                constant(stale.lqr.K),
                switch_at(t_change, constant(stale.lin.u), constant(fresh.lin.u)),
                stale_model,
            ),
            s.mode,
        ),
        "vendor": (VendorPosition(reference, reference_lead_s=s.dt / 2), None),
    }
    rows = []
    for name, (controller, mode) in plans.items():
        if name not in s.payload_controllers:
            continue
        ctx.note(f"payload: {name}")
        await ctx.start(q_star, before)
        run = await ctx.session.run(name, controller, segments, mode, widen)
        pre = ctx.figures(run, stale_model, t0=t_up, t1=t_back, settle_from=t_up)
        post = ctx.figures(run, fresh_model, t0=t_up2, t1=t_end, settle_from=t_up2)
        whole = ctx.figures(run, fresh_model, t0=0.0)
        sag = ctx.figures(run, fresh_model, t0=t_change, t1=t_up2, baseline=run.value_at(t_change))
        settle_pre, settle_post = pre["settle_s"], post["settle_s"]
        rows.append(
            {
                "controller": name,
                **whole,
                "settle_s": settle_post,
                "settle_pre_s": settle_pre,
                "settle_post_s": settle_post,
                "settle_ratio": None
                if settle_pre in (None, 0.0) or settle_post is None
                else settle_post / settle_pre,
                "steady_error_pre_rad": pre["final_error_rad"],
                "steady_error_post_rad": post["final_error_rad"],
                "sag_rad": sag["peak_deviation_rad"],
                "rms_pre_rad": pre["rms_rad"],
                "rms_post_rad": post["rms_rad"],
            }
        )
        ctx.record(run, {"experiment": "payload", "change_at_s": t_change})
    return {
        **ctx.header("payload"),
        "payload_before_kg": before,
        "payload_after_kg": after,
        "timeline_s": {
            "step": t_up,
            "back": t_back,
            "payload_change": t_change,
            "step_again": t_up2,
            "end": t_end,
        },
        "step_rad": step.tolist(),
        "stale_design": stale.as_dict(),
        "recomputed_design": fresh.as_dict(),
        "rows": rows,
        "checks": as_dicts(checks(rows)),
    }


def checks(rows: list[dict[str, Any]]) -> list[Check]:
    """No controller error, and every loop settles both before and after the payload change
    (the stale design settles too, only with the sag its old τ* leaves)."""
    out: list[Check] = []
    for row in rows:
        c = row["controller"]
        out.append(
            Check.equal(f"{c}: the controller's error state", row["limits"]["error_state"], "none")
        )
        for when, key in (("before", "settle_pre_s"), ("after", "settle_post_s")):
            settle = row[key]
            out.append(
                Check(f"{c}: settles {when} the change", "settles", settle, settle is not None, "s")
            )
    return out


def format_payload(result: dict[str, Any]) -> str:
    tl = result["timeline_s"]
    lines = [
        title(result, "payload"),
        f"step {mrad(result['step_rad'])} mrad at {tl['step']:g} s and back at {tl['back']:g} s; "
        f"payload {result['payload_before_kg']:g} → {result['payload_after_kg']:g} kg at "
        f"{tl['payload_change']:g} s (lab op); the step again at {tl['step_again']:g} s. "
        "Errors over the whole run; settle = after the second step",
        *error_table(result["rows"]),
        f"{'':<16} {'settle before → after':>22}  {'ratio':>6}  "
        f"{'steady error after the 2nd step (mrad)':>40}  sag (mrad)",
    ]
    for row in result["rows"]:
        ratio = "—" if row["settle_ratio"] is None else f"{row['settle_ratio']:.2f}"
        lines.append(
            f"{row['controller']:<16} {settle_text(row['settle_pre_s']):>10} → "
            f"{settle_text(row['settle_post_s']):<9}  {ratio:>6}  "
            f"{mrad(row['steady_error_post_rad']):>40}  {mrad(row['sag_rad'])}"
        )
    lines += host_loop_lines(result["rows"])
    return "\n".join(lines)
