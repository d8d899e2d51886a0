"""`--dry-run`: what the lesson's experiments would do, computed without a controller.

Every figure here is arithmetic on the settings (the designs are the same functions the runs
use), so a plan can be read before an arm on the desk is moved.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np

from . import augmented, bryson, mpc, sweep
from .lesson import bryson_design


def _run(step: float, seconds: float, rate_hz: float) -> dict[str, Any]:
    return {"joint": 0, "step_rad": step, "seconds": seconds, "ticks": round(seconds * rate_hz)}


def plan(args: argparse.Namespace) -> dict[str, Any]:
    start: dict[str, Any] = {"start_pose_rad": [0.0] * 7}
    if args.experiment == "sweep":
        # A dry run connects to nothing, so it cannot ask which plant an emulator runs.
        ss = sweep.resolved(
            sweep.SweepSettings(
                R=tuple(args.R), q_tol=args.q_tol, v_tol=args.v_tol, step=args.step,
                rate_hz=args.rate_hz, arm_joint=args.arm_joint,
            ),
            None,
        )  # fmt: skip
        step = ss.step
        assert step is not None  # resolved() always chooses one
        rows = []
        for r in ss.R:
            d = sweep.design(ss, r)
            crit = d["critical_delay_ms_analytic"]
            ceiling = ss.max_delay_ms if crit is None else min(crit, ss.max_delay_ms)
            delays = [
                ss.delay_step_ms * (i + 1) for i in range(math.ceil(ceiling / ss.delay_step_ms))
            ]
            rows.append(
                {
                    "R": r,
                    "K": [float(k) for k in d["K"]],
                    "step": _run(step, ss.step_seconds, ss.rate_hz),
                    "delays_ms": delays,
                    "delay_run_seconds": ss.delay_seconds,
                    "critical_delay_ms_analytic": crit,
                }
            )
        if ss.arm_joint is not None:
            start = {
                "start_pose_rad": list(args.start_pose),
                "arm_joint": ss.arm_joint,
                "mode": "external_effort on the joint (τ = M_jj·u, M_jj from the controller's "
                "description), the others held in position mode",
            }
        elif args.target != "hardware":
            start["note"] = (
                "planned for the double integrator; if the emulator's lab says its plant is "
                f"wxai, the run drives arm joint 0 (base yaw) with a {sweep.ARM_JOINT_STEP:g} rad "
                "step unless --step is given"
            )
        return {"experiment": "sweep", **start, "rows": rows}
    if args.experiment == "augmented":
        sa = augmented.AugmentedSettings(
            delay_ms=args.delay_ms, q_tol=args.q_tol, v_tol=args.v_tol, u_tol=args.u_tol,
            step=args.step, rate_hz=args.rate_hz,
        )  # fmt: skip
        naive = bryson_design(sa.q_tol, sa.v_tol, sa.u_tol, sa.rate_hz)
        return {
            "experiment": "augmented",
            **start,
            "delay_ms": sa.delay_ms,
            "delay_ticks": sa.delay_ticks,
            "K_naive": naive.K.ravel().tolist(),
            "runs": [
                {"name": name, **_run(sa.step, sa.step_seconds, sa.rate_hz)}
                for name in augmented.RUNS
            ],
        }
    if args.experiment == "mpc":
        sm = mpc.MpcSettings(
            u_max=args.u_max, horizon=args.horizon, delays_ms=tuple(args.delay_ms),
            v_max=args.v_max, step=args.step, rate_hz=args.rate_hz,
        )  # fmt: skip
        return {
            "experiment": "mpc",
            **start,
            "u_max": sm.u_max,
            "horizon": sm.horizon,
            "runs": sm.runs,
            "delays_ms": list(sm.delays_ms),
            "step": _run(sm.step, sm.step_seconds, sm.rate_hz),
            "large_step_rad": sm.large_step,
        }
    if args.experiment == "latency":
        return {
            "experiment": "latency",
            "polls": round(args.seconds * args.rate_hz),
            "seconds": args.seconds,
            "moves": "nothing: output requests only (0x01)",
        }
    sb = bryson.BrysonSettings(
        q_tol=args.q_tol, v_tol=args.v_tol, u_tol=args.u_tol, step=args.step, rate_hz=args.rate_hz
    )
    design = bryson_design(sb.q_tol, sb.v_tol, sb.u_tol, sb.rate_hz)
    return {
        "experiment": "bryson",
        **start,
        "K": design.K.ravel().tolist(),
        "Q": np.asarray(design.Q).tolist(),
        "R": np.asarray(design.R).tolist(),
        "step": _run(sb.step, sb.step_seconds, sb.rate_hz),
    }
