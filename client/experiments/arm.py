"""`arm hover|track|payload|delay`: the coupled arm over the socket.

The client reads the arm's description from the controller, builds the model with
`protocol.model`'s builder and a payload it is told, linearises about the hover q*, and runs
the controllers of `client.arm` through the emulator's UDP interface:

* `hover` — hold q* against a 1 N·m step on the shoulder: the 6×12 LQR, the six per-joint PD
  loops tuned by the same Bryson rule, and the vendor's position mode.
* `track` — follow a quintic joint move: the hover LQR as a tracker, the same gain with the
  trajectory's inverse-dynamics feed-forward, the time-varying LQR, the PD loops with that
  feed-forward, and the vendor's position mode streamed the same reference.
* `payload` — the plant's payload jumps 0.2 → 0.5 kg mid-run (the lab's `payload` op): the
  stale LQR (gain and τ* for 0.2 kg), the recomputed one (told 0.5 kg at the change), and the
  vendor loop; the same reference step before and after the change times the settling.
* `delay` — each controller's critical input delay, from the delayed closed loop and measured
  by raising the emulator's uplink delay until the loop stops holding.

Every run starts the same way: the lab resets the arm (at rest on its stops), sets the plant's
payload, and the vendor's position mode carries it to the start pose on a quintic; then the
joints switch to the controller's mode (the gripper stays in position mode, held). The hover's
1 N·m step comes from the lab's `disturbance` op (a torque on the physics the firmware does not
see); the delay experiment's kick is added client-side (see `client.arm.controllers`), labelled
so in its table.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from protocol.description import ArmDescription
from protocol.lab import LAB_PORT, ImpairmentSpec
from protocol.wire import ErrorState, Mode

from .. import rerun_args
from ..arm.controllers import (
    Record,
    StateFeedback,
    VendorPosition,
    constant,
    no_disturbance,
    step_disturbance,
    switch_at,
    trajectory_feedforward,
)
from ..arm.design import Design, Tolerances, hover_design, tvlqr_schedule
from ..arm.metrics import ArmRun, figures
from ..arm.model import ArmModel, InputMode, read_description
from ..arm.model import N as NJ
from ..arm.trajectory import Hold, Trajectory
from ..arm.viz import ArmTraceSink
from ..driver import ArmDriver
from ..lab import LabClient
from ..loop import HostLoop, Trace
from .session import connect

DEFAULT_Q_STAR = (0.0, 1.0, 1.0, 0.0, 0.0, 0.0)
"""The hover: shoulder and elbow 1 rad (well inside 0..π and 0..3π/4), wrist neutral."""
DEFAULT_Q_GOAL = (0.5, 1.4, 0.6, 0.4, -0.4, 0.5)
"""The quintic's goal: every joint moves (0.4–0.5 rad), inside every limit."""
SUBCOMMANDS = ("hover", "track", "payload", "delay")
DISTURBANCE_LABEL = "client-side effort offset"
HOVER_DISTURBANCE = "lab disturbance op: an external torque on the plant, unseen by the firmware"
DIVERGED_RAD = 0.15
MOVING_RAD_S = 0.05
APPROACH_TRIES = 3
APPROACH_STEP_RAD = 0.03
"""Largest target step per command in the approach (3 rad/s at 100 Hz; the quintic's peak
is 1.9 rad/s for the shoulder's 1 rad in 1 s)."""
DELAY_SETTLE_S = 0.3
"""Delay runs: this long undelayed after the mode switch, then the uplink delay is set."""
DELAY_KICK_S = 0.6
"""... and the hover's disturbance step comes this late (after the delay is in force)."""


@dataclass(frozen=True)
class ArmSettings:
    rate_hz: float = 100.0
    q_star: tuple[float, ...] = DEFAULT_Q_STAR
    payload_kg: float = 0.2
    """What the client is told (its model's payload)."""
    plant_payload_kg: float | None = None
    """What the lab sets on the plant (default: the same as told)."""
    mode: InputMode = "effort"
    tolerances: Tolerances = field(default_factory=Tolerances)
    approach_s: float = 1.0
    approach_hold_s: float = 0.3
    # hover
    disturbance_nm: float = 1.0
    disturbance_joint: int = 1
    disturbance_at_s: float = 1.0
    hover_s: float = 3.0
    # track
    q_goal: tuple[float, ...] = DEFAULT_Q_GOAL
    move_s: float = 2.0
    track_lead_s: float = 0.5
    track_tail_s: float = 1.5
    # payload
    payload_after_kg: float = 0.5
    step_rad: tuple[float, ...] = (0.0, 0.1, -0.1, 0.0, 0.0, 0.0)
    payload_times_s: tuple[float, float, float, float, float] = (0.5, 1.8, 3.0, 3.5, 4.8)
    """Step, step back, payload change (lab op; the recomputed gain switches), the same step
    again, end. Each step has 1.3 s to settle (the loops settle in about 0.5 s)."""
    payload_controllers: tuple[str, ...] = (
        "lqr stale",
        "lqr recomputed",
        "lqr new τ* only",
        "vendor",
    )
    """"lqr new τ* only" keeps the stale gain but recomputes the feed-forward: it separates
    what the payload change does to the gain from what it does to the gravity cancellation."""
    # delay
    delay_step_ms: float = 10.0
    max_delay_ms: float = 60.0
    delay_hold_s: float = 2.5
    delay_motion: str = "track"
    """"track": every controller follows the quintic while the delay is raised; "hover": the
    LQR and PD loops hold q* against a 1 N·m kick instead (friction then masks the margin)."""
    delay_controllers: tuple[str, ...] = ("lqr", "pd", "tvlqr", "vendor")

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def plant_kg(self) -> float:
        return self.payload_kg if self.plant_payload_kg is None else self.plant_payload_kg

    def trajectory(self) -> Trajectory:
        return Trajectory.quintic(self.q_star, self.q_goal, self.move_s, t0=self.track_lead_s)

    def as_dict(self) -> dict[str, Any]:
        return {
            "rate_hz": self.rate_hz,
            "q_star": list(self.q_star),
            "payload_kg_told": self.payload_kg,
            "payload_kg_plant": self.plant_kg,
            "mode": self.mode,
            "tolerances": self.tolerances.as_dict(),
        }


# --- the session: one controller, its lab channel, the description it holds ----------------


@dataclass
class ArmLab:
    driver: ArmDriver
    lab: LabClient
    clock: str
    description: ArmDescription
    on_run_start: Callable[[], None] | None = None
    """Called as a measured run starts (not an approach): a live trace sink opens its recording."""

    @classmethod
    async def open(
        cls,
        host: str,
        lab_host: str,
        lab_port: int,
        clock: str,
        lab_token: str | None = None,
    ) -> ArmLab:
        driver, lab = await connect(host, lab_host, lab_port, clock, lab_token)
        return cls(driver, lab, clock, await read_description(driver))

    async def close(self) -> None:
        await self.driver.close()
        await self.lab.close()

    @property
    def virtual(self) -> bool:
        return self.clock == "virtual"

    async def fresh_start(self, payload_kg: float, uplink_delay_ms: float = 0.0) -> None:
        """The arm at rest (lab reset), the plant's payload set, the uplink delay set."""
        await self.lab.set_impairment(ImpairmentSpec(delay_ms=uplink_delay_ms), "uplink")
        await self.lab.reset()
        await self.lab.payload(payload_kg)
        await self.driver.clear_error()

    async def measured(self) -> np.ndarray:
        status = await self.lab.status(arm=0)
        return np.array(status["arms"][0]["positions"], dtype=float)

    async def approach(self, q_target: ArrayLike, settings: ArmSettings) -> Trace:
        """The vendor's position mode carries the arm to q_target on a quintic, then holds.

        On a busy realtime host the approach can still trip a limit (a stall mid-move); it is
        then retried from a fresh start, up to `APPROACH_TRIES` times."""
        for attempt in range(APPROACH_TRIES):
            await self.driver.set_modes((Mode.POSITION,) * 7)
            q0 = await self.measured()
            move = Trajectory.quintic(q0[:NJ], q_target, settings.approach_s)
            controller = VendorPosition(
                move,
                gripper_m=0.0,
                reference_lead_s=settings.dt / 2,
                max_step_rad=APPROACH_STEP_RAD,
            )
            steps = round((settings.approach_s + settings.approach_hold_s) * settings.rate_hz)
            trace = await self._loop(controller, steps, settings.rate_hz)
            if trace.error_state == ErrorState.NONE:
                return trace
            log = await self.driver.get_log()
            print(
                f"approach {attempt + 1}/{APPROACH_TRIES} failed ({log.strip()}); retrying",
                file=sys.stderr,
            )
            await self.lab.reset()
            await self.driver.clear_error()
        raise RuntimeError(f"the approach to {np.asarray(q_target).tolist()} failed repeatedly")

    async def _loop(self, controller: Any, steps: int, rate_hz: float) -> Trace:
        def reference(t: float) -> np.ndarray:
            q, _, _ = controller.reference(t + controller.time_offset_s)
            return np.concatenate([q, [controller.gripper_m]])

        lab = self.lab if self.virtual else None
        return await HostLoop(self.driver, controller, rate_hz, lab=lab, reference=reference).run(
            steps
        )

    async def run(
        self,
        name: str,
        controller: StateFeedback | VendorPosition,
        segments: Sequence[tuple[float, Callable[[], Awaitable[None]] | None]],
        mode: InputMode | None,
        rate_hz: float,
    ) -> ArmRun:
        """Run `controller` over consecutive segments (duration, hook before it) on one clock.

        `mode` None keeps the arm in position mode (the vendor loop); otherwise the six arm
        joints switch to effort or external_effort, the gripper stays held in position mode.
        """
        if mode is not None:
            arm_mode = Mode.EFFORT if mode == "effort" else Mode.EXTERNAL_EFFORT
            await self.driver.set_modes((arm_mode,) * NJ + (Mode.POSITION,))
            if isinstance(controller, StateFeedback):
                self.driver.send(controller.first_command())
        joined = Trace(rate_hz)
        if self.on_run_start is not None:  # after `joined`: the segments' traces are the run
            self.on_run_start()
        elapsed = 0.0
        for duration, hook in segments:
            if hook is not None:
                await hook()
            controller.time_offset_s = elapsed
            steps = round(duration * rate_hz)
            trace = await self._loop(controller, steps, rate_hz)
            _append(joined, trace, elapsed)
            elapsed += steps / rate_hz
            if trace.error_state != ErrorState.NONE:
                joined.error_state = trace.error_state
                break
        if joined.error_state != ErrorState.NONE:
            await self.driver.clear_error()
        return _arm_run(name, joined, controller.record)


def _append(joined: Trace, trace: Trace, offset: float) -> None:
    joined.t.extend(t + offset for t in trace.t)
    for key in ("q", "qd", "reference", "command", "rtt_ms", "lateness_ms"):
        getattr(joined, key).extend(getattr(trace, key))
    joined.deadline_misses += trace.deadline_misses
    joined.stale_ticks += trace.stale_ticks


def _arm_run(name: str, trace: Trace, record: Record) -> ArmRun:
    n = min(len(trace), len(record.t))
    if n == 0:
        raise RuntimeError(f"{name}: the run produced no samples ({trace.error_state.name})")
    a = trace.arrays()
    return ArmRun(
        name=name,
        t=np.array(record.t[:n]),
        q=a["q"][:n, :NJ],
        qd=a["qd"][:n, :NJ],
        q_ref=np.array(record.q_ref[:n]),
        effort=np.array(record.effort[:n]),
        command=np.array(record.command[:n]),
        disturbance=np.array(record.disturbance[:n]),
        error_state=trace.error_state,
        trace=trace,
    )


# --- experiments ----------------------------------------------------------------------------


@dataclass
class Context:
    """What every experiment shares: the session, its settings, the model and a trace sink."""

    lab: ArmLab
    settings: ArmSettings
    sink: ArmTraceSink | None = None
    progress: Callable[[str], None] | None = None

    def model(self, payload_kg: float | None = None) -> ArmModel:
        s = self.settings
        return ArmModel(self.lab.description, s.payload_kg if payload_kg is None else payload_kg)

    def design(self, model: ArmModel, q: ArrayLike | None = None) -> Design:
        s = self.settings
        return hover_design(model, s.q_star if q is None else q, s.tolerances, s.dt, s.mode)

    def note(self, message: str) -> None:
        if self.progress is not None:
            self.progress(message)

    def record(self, run: ArmRun, meta: dict[str, Any]) -> None:
        if self.sink is not None:
            self.sink.record_run(run, meta)

    async def start(self, q: ArrayLike, payload_kg: float, delay_ms: float = 0.0) -> None:
        await self.lab.fresh_start(payload_kg, delay_ms)
        await self.lab.approach(q, self.settings)

    def figures(self, run: ArmRun, model: ArmModel, **kwargs: Any) -> dict[str, Any]:
        return figures(run, model.effort_max, self.lab.description.joint_limits, **kwargs)

    def header(self, experiment: str) -> dict[str, Any]:
        return {
            "experiment": f"arm {experiment}",
            "clock": self.lab.clock,
            **self.settings.as_dict(),
        }


def _feedback(
    settings: ArmSettings,
    reference: Any,
    gain: Callable[[float], np.ndarray],
    feedforward: Callable[[float], np.ndarray],
    model: ArmModel,
    disturbance: Callable[[float], np.ndarray] | None = None,
) -> StateFeedback:
    c = StateFeedback(
        reference,
        gain=gain,
        feedforward=feedforward,
        mode=settings.mode,
        effort_max=model.effort_max,
        reference_lead_s=settings.dt / 2,
    )
    if disturbance is not None:
        c.disturbance = disturbance
    return c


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
    s = ctx.settings
    model = ctx.model()
    design = ctx.design(model)
    hold = Hold(np.asarray(s.q_star, dtype=float))
    disturbance = no_disturbance  # the push comes from the lab, on the physics itself

    async def push() -> None:
        await ctx.lab.lab.disturbance(joint=s.disturbance_joint, effort=s.disturbance_nm)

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
            controller = _feedback(
                s, hold, constant(gain.K), constant(design.lin.u), model, disturbance
            )
            mode = s.mode
        run = await ctx.lab.run(name, controller, segments, mode, s.rate_hz)
        await ctx.lab.lab.disturbance(efforts=[0.0] * 7)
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
    }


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
            _feedback(s, traj, constant(design.lqr.K), constant(design.lin.u), model),
            s.mode,
        ),
        "lqr+ff": (_feedback(s, traj, constant(design.lqr.K), ff, model), s.mode),
        "tvlqr": (_feedback(s, traj, schedule.gain_at, ff, model), s.mode),
        "pd+ff": (_feedback(s, traj, constant(design.pd.K), ff, model), s.mode),
        "vendor": (VendorPosition(traj, reference_lead_s=s.dt / 2), None),
    }
    rows = []
    for name, (controller, mode) in plans.items():
        ctx.note(f"track: {name}")
        await ctx.start(s.q_star, s.plant_kg)
        run = await ctx.lab.run(name, controller, [(duration, None)], mode, s.rate_hz)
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
    }


async def run_payload(ctx: Context) -> dict[str, Any]:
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
        await ctx.lab.lab.payload(after)

    segments = [(t_change, None), (t_end - t_change, change)]
    plans: dict[str, tuple[Any, InputMode | None]] = {
        "lqr stale": (
            _feedback(s, reference, constant(stale.lqr.K), constant(stale.lin.u), stale_model),
            s.mode,
        ),
        "lqr recomputed": (
            _feedback(
                s,
                reference,
                switch_at(t_change, constant(stale.lqr.K), constant(fresh.lqr.K)),
                switch_at(t_change, constant(stale.lin.u), constant(fresh.lin.u)),
                stale_model,
            ),
            s.mode,
        ),
        "lqr new τ* only": (
            _feedback(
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
        run = await ctx.lab.run(name, controller, segments, mode, s.rate_hz)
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
    }


def diverged(run: ArmRun, baseline: np.ndarray, hold_from: float) -> bool:
    """Not holding: an error state, a deviation beyond 0.15 rad, or still moving at the end
    (RMS joint speed over the last 0.5 s above 0.05 rad/s)."""
    if run.error_state != ErrorState.NONE:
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
                c = _feedback(s, hold, constant(K), constant(design.lin.u), model, kick)
                return c, s.mode, s.delay_hold_s
            return _feedback(s, traj, constant(K), ff, model), s.mode, track_s
        if name == "tvlqr":
            return _feedback(s, traj, schedule.gain_at, ff, model), s.mode, track_s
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
                await ctx.lab.lab.set_impairment(ImpairmentSpec(delay_ms=delay_ms), "uplink")

            # The mode switch and a short undelayed hold first: inputs already in flight when
            # the mode changes would be refused (mode mismatch), and a delayed first command
            # would leave the arm on the mode switch's zero effort for the whole delay.
            run = await ctx.lab.run(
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
    await ctx.lab.fresh_start(s.plant_kg, 0.0)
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
    }


def frozen_critical_delay_ms(
    discrete: Sequence[tuple[np.ndarray, np.ndarray]], K: np.ndarray, dt: float, stride: int = 10
) -> float | None:
    """The smallest critical delay of (A_k, B_k, K) over the frozen-time loops of a move."""
    from ..control import critical_delay_ticks

    worst: float | None = None
    for a, b in discrete[::stride]:
        ticks = critical_delay_ticks(a, b, K, 100)
        if ticks is not None:
            worst = ticks * dt * 1e3 if worst is None else min(worst, ticks * dt * 1e3)
    return worst


async def run_mpc(ctx: Context) -> dict[str, Any]:
    from .arm_mpc import run_arm_mpc  # it builds on this module's Context and tables

    return await run_arm_mpc(ctx)


EXPERIMENTS: dict[str, Callable[[Context], Awaitable[dict[str, Any]]]] = {
    "hover": run_hover,
    "track": run_track,
    "payload": run_payload,
    "delay": run_delay,
    "mpc": run_mpc,
}


# --- tables ---------------------------------------------------------------------------------


def _mrad(values: Sequence[float]) -> str:
    return " ".join(f"{1e3 * v:6.1f}" for v in values)


def _limits(row: dict[str, Any]) -> str:
    hit = row["limits"]
    parts = []
    if hit["error_state"] != "none":
        parts.append(hit["error_state"])
    if hit["effort_saturated"]:
        parts.append("effort j" + ",".join(map(str, hit["effort_saturated"])))
    if hit["position_outside"]:
        parts.append("position j" + ",".join(map(str, hit["position_outside"])))
    if hit["velocity_over"]:
        parts.append("velocity j" + ",".join(map(str, hit["velocity_over"])))
    return "; ".join(parts) or "none"


def _settle(value: float | None) -> str:
    return "never" if value is None else f"{value:.2f}s"


def _error_table(rows: list[dict[str, Any]], width: int = 16) -> list[str]:
    joints = " ".join(f"{'j' + str(j):>6}" for j in range(NJ))
    lines = [
        f"{'controller':<{width}} {'(mrad)':<5} {joints}   {'peak |u|/max':>14}  "
        f"{'settle':>7}  limits"
    ]
    for row in rows:
        peak_u = f"{row['peak_effort_ratio']:.2f} (j{row['peak_effort_joint']})"
        lines.append(
            f"{row['controller']:<{width}} {'rms':<5} {_mrad(row['rms_rad'])}   {peak_u:>14}  "
            f"{_settle(row['settle_s']):>7}  {_limits(row)}"
        )
        lines.append(f"{'':<{width}} {'peak':<5} {_mrad(row['peak_rad'])}")
    return lines


def _host_loop(rows: list[dict[str, Any]]) -> list[str]:
    """A realtime loop that missed deadlines says so (virtual time never does)."""
    misses = sum(int(r.get("deadline_misses", 0)) for r in rows)
    stale = sum(int(r.get("stale_ticks", 0)) for r in rows)
    if not misses and not stale:
        return []
    return [f"host loop: {misses} deadline misses, {stale} ticks on a stale sample"]


def _title(result: dict[str, Any], what: str) -> str:
    return (
        f"arm {what} over the socket ({result['clock']} clock, {result['rate_hz']:g} Hz host "
        f"loop, {result['mode']} mode, payload told {result['payload_kg_told']:g} kg, plant "
        f"{result['payload_kg_plant']:g} kg)"
    )


def format_table(result: dict[str, Any]) -> str:
    kind = result["experiment"].split()[-1]
    if kind == "mpc":
        from .arm_mpc import format_mpc

        return format_mpc(result)
    return {
        "hover": _format_hover,
        "track": _format_track,
        "payload": _format_payload,
        "delay": _format_delay,
    }[kind](result)


def _format_hover(result: dict[str, Any]) -> str:
    d = result["disturbance"]
    q = ", ".join(f"{v:g}" for v in result["q_star"])
    lines = [
        _title(result, "hover"),
        f"hold q* = [{q}] against a {d['effort_nm']:g} N·m step on joint {d['joint']} at "
        f"t = {d['at_s']:g} s ({d['injected']}); errors from the step on",
        *_error_table(result["rows"]),
        "deviation the step caused, peak |q − q(t⁻)| (mrad), measured / linear model:",
    ]
    for row in result["rows"]:
        predicted = row.get("predicted_deviation_rad")
        lines.append(
            f"  {row['controller']:<8} {_mrad(row['peak_deviation_rad'])}"
            + (f"   model {_mrad(predicted)}" if predicted else "")
        )
    lines += _host_loop(result["rows"])
    lqr = result["design"]["lqr"]
    lines.append(
        f"LQR coupling: largest off-diagonal gain / largest diagonal = "
        f"{lqr['coupling_ratio']:.2f}; controllable: {result['design']['controllable']}"
    )
    return "\n".join(lines)


def _format_track(result: dict[str, Any]) -> str:
    tr = result["trajectory"]
    lines = [
        _title(result, "track"),
        f"quintic {tr['duration_s']:g} s from q* to [{', '.join(f'{v:g}' for v in tr['q1'])}] "
        f"at t = {tr['t0_s']:g} s; peak speed {max(tr['peak_velocity_rad_s']):.2f} rad/s; "
        f"feed-forward needs {tr['feedforward_demand_max']:.2f} of effort_max; "
        "errors from the move's start, settling from its end",
        *_error_table(result["rows"]),
        "RMS over all joints (mrad): "
        + ", ".join(f"{r['controller']} {1e3 * r['rms_all_rad']:.2f}" for r in result["rows"]),
        *_host_loop(result["rows"]),
    ]
    return "\n".join(lines)


def _format_payload(result: dict[str, Any]) -> str:
    tl = result["timeline_s"]
    lines = [
        _title(result, "payload"),
        f"step {_mrad(result['step_rad'])} mrad at {tl['step']:g} s and back at {tl['back']:g} s; "
        f"payload {result['payload_before_kg']:g} → {result['payload_after_kg']:g} kg at "
        f"{tl['payload_change']:g} s (lab op); the step again at {tl['step_again']:g} s. "
        "Errors over the whole run; settle = after the second step",
        *_error_table(result["rows"]),
        f"{'':<16} {'settle before → after':>22}  {'ratio':>6}  "
        f"{'steady error after the 2nd step (mrad)':>40}  sag (mrad)",
    ]
    for row in result["rows"]:
        ratio = "—" if row["settle_ratio"] is None else f"{row['settle_ratio']:.2f}"
        lines.append(
            f"{row['controller']:<16} {_settle(row['settle_pre_s']):>10} → "
            f"{_settle(row['settle_post_s']):<9}  {ratio:>6}  "
            f"{_mrad(row['steady_error_post_rad']):>40}  {_mrad(row['sag_rad'])}"
        )
    lines += _host_loop(result["rows"])
    return "\n".join(lines)


def _format_delay(result: dict[str, Any]) -> str:
    def ms(v: float | None, limit: float | None = None) -> str:
        if v is None:
            return f"> {limit:.0f} ms" if limit is not None else "none"
        return f"{v:.0f} ms"

    lines = [
        _title(result, "delay"),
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


# --- command line ---------------------------------------------------------------------------


def common_parser() -> argparse.ArgumentParser:
    """The options every client experiment takes (as `python -m client` defines them)."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--host", default="127.0.0.1", help="the controller's address")
    common.add_argument("--lab-host", default="127.0.0.1")
    common.add_argument("--lab-port", type=int, default=LAB_PORT)
    common.add_argument("--clock", choices=("virtual", "realtime"), default="virtual")
    common.add_argument("--rate-hz", type=float, default=100.0, help="host loop rate")
    common.add_argument("--json", type=Path, help="write the result here")
    rerun_args.add_args(common)
    return common


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(x) for x in text.replace(",", " ").split())


def arm_options() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(add_help=False)
    g = p.add_argument_group("arm")
    g.add_argument("--mode", choices=("effort", "external_effort"), default="effort")
    g.add_argument("--payload-kg", type=float, default=0.2, help="the payload the client is told")
    g.add_argument(
        "--plant-payload-kg", type=float, help="the payload the lab sets (default: as told)"
    )
    g.add_argument("--q-star", type=_floats, default=DEFAULT_Q_STAR, help="hover pose, 6 rad")
    g.add_argument("--q-tol", type=float, default=0.05, help="Bryson position tolerance (rad)")
    g.add_argument("--v-tol", type=float, default=1.0, help="Bryson velocity tolerance (rad/s)")
    g.add_argument(
        "--a-tol", type=float, default=8.0, help="Bryson acceleration budget (rad/s², × M_jj)"
    )
    return p


def _add_subcommands(sub: Any, shared: Sequence[argparse.ArgumentParser]) -> None:
    sub.add_parser("hover", parents=shared, help="hold q* against a 1 N·m shoulder step")
    track = sub.add_parser("track", parents=shared, help="follow a quintic joint move")
    track.add_argument("--q-goal", type=_floats, default=DEFAULT_Q_GOAL)
    track.add_argument("--move-s", type=float, default=2.0)
    payload = sub.add_parser("payload", parents=shared, help="payload 0.2 → 0.5 kg mid-run")
    payload.add_argument("--payload-after-kg", type=float, default=0.5)
    delay = sub.add_parser("delay", parents=shared, help="critical delay per controller")
    delay.add_argument("--max-delay-ms", type=float, default=60.0)
    delay.add_argument("--delay-step-ms", type=float, default=10.0)
    delay.add_argument("--motion", dest="delay_motion", choices=("track", "hover"), default="track")
    delay.add_argument("--q-goal", type=_floats, default=DEFAULT_Q_GOAL)
    delay.add_argument("--move-s", type=float, default=2.0)
    sub.add_parser("mpc", parents=shared, help="6×12 LQR vs MPC on a move that saturates it")


DESCRIPTION = "The coupled arm over the socket: hover, track, payload, delay."


def add_parser(
    subparsers: Any, parents: Sequence[argparse.ArgumentParser] = ()
) -> argparse.ArgumentParser:
    """`arm <hover|track|payload|delay>` under `python -m client`'s sub-parsers; `parents` are
    its common options (--host, --lab-host, --lab-port, --clock, --rate-hz, --json, rerun's flags).
    The chosen sub-command lands in `args.arm_experiment`; `run(args)` does the rest."""
    arm = subparsers.add_parser("arm", help=DESCRIPTION, description=DESCRIPTION)
    sub = arm.add_subparsers(dest="arm_experiment", required=True)
    _add_subcommands(sub, [*parents, arm_options()])
    return arm


def settings_from(args: argparse.Namespace) -> ArmSettings:
    s = ArmSettings(
        rate_hz=args.rate_hz,
        q_star=tuple(args.q_star),
        payload_kg=args.payload_kg,
        plant_payload_kg=args.plant_payload_kg,
        mode=args.mode,
        tolerances=Tolerances.of(args.q_tol, args.v_tol, args.a_tol),
    )
    extra: dict[str, Any] = {}
    keys = ("q_goal", "move_s", "payload_after_kg", "max_delay_ms", "delay_step_ms", "delay_motion")
    for key in keys:
        if getattr(args, key, None) is not None:
            value = getattr(args, key)
            extra[key] = tuple(value) if isinstance(value, tuple | list) else value
    return replace(s, **extra)


def _progress(enabled: bool) -> Callable[[str], None]:
    def show(message: str) -> None:
        if enabled:
            print(f"\r\033[K… {message}", end="", file=sys.stderr, flush=True)

    return show


async def run(args: argparse.Namespace) -> dict[str, Any]:
    """Run one arm experiment as the command line asked; print its table; return the result."""
    experiment = args.arm_experiment
    settings = settings_from(args)
    lab = await ArmLab.open(
        args.host, args.lab_host, args.lab_port, args.clock, getattr(args, "lab_token", None)
    )
    sink = ArmTraceSink(rerun_args.target(args), f"arm-{experiment}", lab.description)
    lab.on_run_start = sink.begin_run
    progress = _progress(sys.stderr.isatty() and args.json is None)
    try:
        ctx = Context(lab, settings, sink, progress)
        result = await EXPERIMENTS[experiment](ctx)
        progress("")
        table = format_table(result)
        print(table)
        sink.log_text(f"arm {experiment}", table)
    finally:
        await lab.close()
        written = sink.close()
    if written:
        result["rerun"] = written
        print(f"traces: {written}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return result


def parser() -> argparse.ArgumentParser:
    """Standalone: `python -m client.experiments.arm <hover|track|payload|delay> …`."""
    p = argparse.ArgumentParser(prog="python -m client.experiments.arm", description=DESCRIPTION)
    sub = p.add_subparsers(dest="arm_experiment", required=True)
    _add_subcommands(sub, [common_parser(), arm_options()])
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    asyncio.run(run(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
