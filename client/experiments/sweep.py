"""`sweep`: the lesson's Q/R table, measured over the socket, beside the analytic figures.

For each R: the LQR gain of the exact ZOH double integrator, a 0.05 rad step regulated by the
host loop through the emulator (1 % settling time, peak command), the closed-loop ωn and ζ
from the discrete poles, and the critical delay measured by raising the emulator's uplink
delay in 10 ms steps until the loop diverges, next to the analytic spectral-radius figure.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..arm.model import N as NJ
from ..control import (
    bryson,
    c2d_zoh,
    critical_delay_ticks,
    dlqr,
    double_integrator,
    natural_frequency_damping,
)
from ..joint_control import NUM_JOINTS
from ..loop import Trace
from .checks import Check, as_dicts
from .joint_model import (
    ARM_JOINT_STEP,
    DEFAULT_START_POSE,
    FIRMWARE_TICK_S,
    ArmJoint,
    inertia,
    leftovers,
    predicted,
)
from .metrics import diverged, host_timing, not_at_rest, step_figures
from .session import Session, SessionError

LESSON_R = (0.25, 0.015625, 0.0009765625)
DOUBLE_INTEGRATOR_STEP = 0.05
"""The lesson's step (rad) on the double integrator."""
SETTLE_TOL_S = 0.01
"""Measured against modelled settling: one host tick, the resolution the lesson prints settling
to. In realtime the command takes effect at the controller's first tick after it lands, 2 ms
after the sample it was computed from when the host's ticks sit just after the controller's
(`client.tick_phase`); at a phase where the command lands just after a controller tick that
becomes 4 ms, and the gentle step's 1 % settling comes a tick earlier (1.03 s, not 1.04)."""


@dataclass(frozen=True)
class SweepSettings:
    R: tuple[float, ...] = LESSON_R
    q_tol: float = 0.05
    v_tol: float = 1.0
    step: float | None = None
    """rad; None: 0.05 on the double integrator, ARM_JOINT_STEP on an arm joint."""
    rate_hz: float = 100.0
    step_seconds: float = 3.0
    delay_seconds: float = 8.0
    delay_step_ms: float = 10.0
    max_delay_ms: float = 300.0
    arm_joint: int | None = None
    """J: arm joint J as the lesson's plant. None: joint 0 as a double integrator, except on
    the emulator's wxai plant, where it means the base yaw as an arm joint (`resolved`)."""
    start_pose: tuple[float, ...] = DEFAULT_START_POSE
    """--arm-joint: where the arm starts and the other joints are held (6 joints + gripper)."""
    payload_kg: float = 0.0
    """--arm-joint: the payload the model is told (M_jj depends on it)."""
    settle_max_s: float | None = None
    """Each row's step must settle (1 %) within this (None: within the run, step_seconds)."""
    settle_tol_s: float = SETTLE_TOL_S
    """... and within this of the linear model's settling time (double integrator only)."""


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
    settings = resolved(settings, session.plant)
    step = settings.step
    assert step is not None
    arm = _arm_joint(session, settings)
    joint = 0 if arm is None else arm.joint
    start = 0.0 if arm is None else float(arm.pose[joint])
    on_joint: dict[str, Any] = {}
    if arm is not None:
        on_joint = {"joint": arm.joint, "inertia": arm.inertia, "hold": arm.pose}

    async def step_response(K: np.ndarray, steps: int, delay_ms: float = 0.0) -> Trace:
        return await session.step_response(K, step, steps, uplink_delay_ms=delay_ms, **on_joint)

    for r in settings.R:
        d = design(settings, r)
        K = d["K"]
        steps = round(settings.step_seconds * settings.rate_hz)
        if progress:
            progress(f"R = {r:g}: step response")
        trace = await step_response(K, steps)
        if on_trace:
            on_trace(f"R={r:g}/step", trace)
        figures = step_figures(trace, step, joint, start, None if arm is None else arm.inertia)
        extra: dict[str, Any] = {}
        tick = 0.0 if session.virtual else FIRMWARE_TICK_S
        model = predicted(K, 1.0 / settings.rate_hz, tick, step, settings.step_seconds)
        if arm is None:
            extra["model_settle_s"] = model["settle_s"]
        else:
            extra["model"] = {
                **model,
                "dead_band_mrad": 1e3 * arm.stiction_nm / (float(K[0]) * arm.inertia),
            }
            extra["leftovers"] = leftovers(trace, joint, arm.pose, start + step)
        runs = [trace]
        critical = None
        delay_ms = settings.delay_step_ms
        while delay_ms <= settings.max_delay_ms:
            if progress:
                progress(f"R = {r:g}: delay {delay_ms:.0f} ms ({session.delay_at})")
            steps = round(settings.delay_seconds * settings.rate_hz)
            trace = await step_response(K, steps, delay_ms)
            runs.append(trace)
            if (
                diverged(trace, step, joint, start)
                if arm is None
                else not_at_rest(trace, step, joint, start)
            ):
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
                "host_timing": host_timing(*runs),
                **extra,
            }
        )
    return {
        "experiment": "sweep",
        "target": session.target,
        "delay_at": session.delay_at,
        "clock": session.clock,
        "rate_hz": settings.rate_hz,
        "step_rad": step,
        "Q": np.diag([1 / settings.q_tol**2, 1 / settings.v_tol**2]).tolist(),
        "rows": rows,
        **({} if arm is None else {"arm_joint": arm.as_dict()}),
        "checks": as_dicts(checks(rows, settings)),
    }


def checks(rows: list[dict[str, Any]], settings: SweepSettings) -> list[Check]:
    """Each row's step settles within the flags' time, and (double integrator) where the linear
    model says, and its loop diverges at the analytic critical delay, to the sweep's step.

    On an arm joint only the first holds: friction makes the joint come to rest sooner than the
    frictionless model settles, and diverge no sooner than its critical delay (measured: 130 ms
    against the model's 120 ms for the gentle gain), so the model is a bound there, not a match.
    """
    within = settings.step_seconds if settings.settle_max_s is None else settings.settle_max_s
    out: list[Check] = []
    for row in rows:
        r = f"R = {row['R']:g}"
        settle = row["settle_s"] if np.isfinite(row["settle_s"]) else None
        out.append(Check.settles(f"{r}: the step settles (1 %)", settle, within))
        if settings.arm_joint is not None:
            continue
        out.append(
            Check.near(f"{r}: settling as modelled", settle, row["model_settle_s"],
                       settings.settle_tol_s, "s")
        )  # fmt: skip
        analytic = row["critical_delay_ms_analytic"]
        name = f"{r}: diverges at the critical delay"
        if analytic is None or analytic > settings.max_delay_ms:
            out.append(Check.equal(name, row["critical_delay_ms"], None))
        else:
            out.append(
                Check.near(name, row["critical_delay_ms"], analytic, settings.delay_step_ms, "ms")
            )
    return out


def resolved(settings: SweepSettings, plant: str | None) -> SweepSettings:
    """The joint and step the sweep runs on: an arm's joint is not a double integrator, so
    without --arm-joint the emulator's wxai plant sweeps its base yaw. On hardware (`plant`
    None) nothing tells an arm from a lab-less double integrator: --arm-joint says which."""
    joint = settings.arm_joint
    if joint is None and plant == "wxai":
        joint = 0
    step = settings.step
    if step is None:
        step = DOUBLE_INTEGRATOR_STEP if joint is None else ARM_JOINT_STEP
    return replace(settings, arm_joint=joint, step=step)


def _arm_joint(session: Session, settings: SweepSettings) -> ArmJoint | None:
    if settings.arm_joint is None:
        return None
    if session.description is None or session.description.num_joints < NUM_JOINTS:
        raise SessionError("--arm-joint needs an arm's description from the controller")
    if not 0 <= settings.arm_joint < NJ:
        raise SessionError(f"--arm-joint must be an arm joint, 0..{NJ - 1}")
    pose = np.asarray(settings.start_pose, dtype=float)
    if pose.shape != (NUM_JOINTS,):
        raise SessionError(f"the start pose needs {NUM_JOINTS} values (6 joints + gripper)")
    j = settings.arm_joint
    stiction = max(session.description.joint_characteristics[j].friction_constant_term, 0.0)
    return ArmJoint(j, pose, inertia(session.description, pose, j, settings.payload_kg), stiction)


def _ms(value: float | None) -> str:
    return "none" if value is None else f"{value:.0f} ms"


def _arm_heading(arm: dict[str, Any]) -> list[str]:
    pose = ", ".join(f"{v:g}" for v in arm["start_pose"])
    return [
        f"arm joint {arm['joint']} ({arm['name']}) as the lesson's plant: {arm['mode']}; "
        f"M_jj = {arm['inertia_kg_m2']:.4g} kg·m² at q* = [{pose}]"
    ]


def _arm_lines(rows: list[dict[str, Any]]) -> list[str]:
    """The linear model's figures beside each measured row, and what differs, measured."""
    lines = [
        "linear model of the joint (double integrator, u applied one firmware tick late):",
        f"{'R':>10}  {'tick':>6}  {'settle':>7}  {'peak u':>7}  {'crit. delay':>11}  "
        f"{'dead band':>9}  {'friction left':>13}  {'coupling':>16}",
    ]
    for row in rows:
        m, left = row["model"], row["leftovers"]
        lines.append(
            f"{row['R']:>10.7g}  {m['tick_ms']:4.1f}ms  {m['settle_s']:6.2f}s  "
            f"{m['peak_u']:7.1f}  {_ms(m['critical_delay_ms']):>11}  "
            f"{m['dead_band_mrad']:4.1f} mrad  {left['friction_left_mrad']:8.2f} mrad  "
            f"{left['coupling_mrad']:6.2f} mrad j{left['coupling_joint']}"
        )
    lines.append(
        "dead band: F/(kp·M_jj), where the calibrated friction F holds the joint (the "
        "firmware's compensation is zero at rest); friction left: measured, mean |error| over "
        "the last 0.5 s; coupling: the held joints' largest give; settle: about the rest point"
    )
    return lines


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
    if "arm_joint" in result:
        lines[1:1] = _arm_heading(result["arm_joint"])
        lines += _arm_lines(result["rows"])
    starved = [row for row in result["rows"] if row.get("host_timing", {}).get("deadline_misses")]
    for row in starved:
        t = row["host_timing"]
        lines.append(
            f"  R = {row['R']:g}: {t['deadline_misses']} deadline misses, {t['stale_ticks']} "
            f"stale ticks, lateness up to {t['lateness_ms_max']:.1f} ms (host timing)"
        )
    return "\n".join(lines)
