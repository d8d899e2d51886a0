"""`mpc`: the lesson's saturating row, with the actuator as it is, against constrained MPC.

The controller's effort limit of the regulated joint is set to u_max (8 rad/s²) through the
joint-limits configuration, so a command beyond it is clipped by the controller, as on
hardware. Over the socket, at 100 Hz, each from rest to the step:

* the aggressive LQR (R = 1/1024: 25 rad/s² wanted), clipped by the actuator;
* the Bryson LQR (R = 1/64: it never reaches the bound on the lesson's step);
* MPC with the aggressive cost, |u| <= u_max, horizon N, solved every tick (DAQP);
* at each uplink delay (40, 80 ms): the naive Bryson gain, the delay-augmented Bryson LQR,
  and MPC on the augmented model z = (x, u_{k-d}, …, u_{k-1}) with the aggressive cost.

A larger step (0.5 rad) repeats the clipped LQR and MPC: on the lesson's 0.05 rad step the two
coincide (the clipped LQR *is* the constrained optimum there, the bound being active only for
the first few ticks and released before the braking), while a step whose braking reaches the
bound shows the clipped loop overshoot and MPC brake in time. The horizon sweep is analytic:
unconstrained MPC with the stage weight as terminal weight, whose first move converges to the
DARE gain as N grows (with the DARE terminal weight it is that gain at every N).

Per run: settle (1 % band), peak |u| commanded, ticks at the bound, violations (commands the
actuator had to clip), the controller's compute time per tick (the QP solve for MPC, the gain
product for LQR) against the period, and the host loop's deadline misses.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..control import augment_cost, delay_augment, dlqr, finite_horizon_lqr
from ..control.mpc import Mpc, Solver, StateBound, first_move_gain
from ..joint_control import JointMpc, JointStateFeedback
from ..loop import Controller, Observation, Trace
from .lesson import LESSON_TOLERANCES, bryson_design, finite, lqr_design, plant
from .metrics import step_figures
from .session import Session

AGGRESSIVE_R = 1 / 1024
SWEEP_N = (1, 2, 5, 10, 20, 30, 40, 60, 80)
MATCH_TOL = 1e-6


@dataclass(frozen=True)
class MpcSettings:
    u_max: float = 8.0
    horizon: int = 40
    delays_ms: tuple[float, ...] = (40.0, 80.0)
    v_max: float | None = None
    """Optional |q̇| bound (rad/s) on MPC's predicted states."""
    step: float = 0.05
    large_step: float | None = 0.5
    rate_hz: float = 100.0
    step_seconds: float = 3.0
    solver: Solver = "daqp"

    def ticks(self, delay_ms: float) -> int:
        return round(delay_ms * self.rate_hz / 1e3)

    @property
    def runs(self) -> int:
        return 3 + 3 * len(self.delays_ms) + (2 if self.large_step else 0)


@dataclass
class Timed:
    """A controller whose every call is timed (wall clock, perf_counter)."""

    inner: Controller
    seconds: list[float] = field(default_factory=list)

    def reset(self) -> None:
        self.inner.reset()
        self.seconds = []

    def __call__(self, obs: Observation) -> Any:
        t0 = time.perf_counter()
        cmd = self.inner(obs)
        self.seconds.append(time.perf_counter() - t0)
        return cmd


def row(
    name: str, delay_ms: float, trace: Trace, timed: Timed, step: float, u_max: float
) -> dict[str, Any]:
    """One table row, in the JSON's exact schema."""
    f = step_figures(trace, step)
    u = np.abs(trace.arrays()["command"][:, 0])
    ms = np.asarray(timed.seconds) * 1e3 if timed.seconds else np.zeros(1)
    return {
        "controller": name,
        "delay_ms": delay_ms,
        "settle_s": None if f["diverged"] else finite(float(f["settle_s"])),
        "peak_u": float(u.max()),
        "at_bound": int(np.sum(u >= u_max * (1 - 1e-9))),
        "violations": int(np.sum(u > u_max * (1 + 1e-9))),
        "solve_ms": {
            "p50": float(np.percentile(ms, 50)),
            "p99": float(np.percentile(ms, 99)),
            "max": float(ms.max()),
        },
        "deadline_misses": trace.deadline_misses,
    }


def overshoot(trace: Trace, step: float) -> float:
    """How far past the step the joint went (0 if never), rad."""
    q = trace.arrays()["q"][:, 0]
    return max(0.0, float(np.max(np.sign(step) * (q - step))))


def predicted_overshoot(plans: list[Any], step: float) -> float:
    """The largest overshoot any tick's plan predicted (its x[:, 0] is q − step)."""
    worst = max(float(np.max(np.sign(step) * p.x[:, 0])) for p in plans)
    return max(0.0, worst)


def horizon_sweep(settings: MpcSettings) -> dict[str, Any]:
    """Unconstrained MPC's first move (terminal weight Q) against the DARE gain, per N."""
    A, B = plant(settings.rate_hz)
    d = lqr_design(bryson_design(*LESSON_TOLERANCES, settings.rate_hz).Q, _r(), settings.rate_hz)
    K = d.K
    scale = float(np.max(np.abs(K)))
    rows = []
    for n in SWEEP_N:
        KN = first_move_gain(A, B, d.Q, d.R, n)
        rows.append(
            {"N": n, "K": KN.ravel().tolist(), "rel_err": float(np.max(np.abs(KN - K)) / scale)}
        )
    # The same gains from the Riccati recursion: K_j of an M-step problem has M − j steps to go.
    Ks = finite_horizon_lqr(A, B, d.Q, d.R, 200)[0]
    first = next(
        (n for n in range(1, 201) if np.max(np.abs(Ks[200 - n] - K)) / scale < MATCH_TOL), None
    )
    return {"terminal": "Q", "tolerance": MATCH_TOL, "matches_from_N": first, "rows": rows}


def _r() -> np.ndarray:
    return np.array([[AGGRESSIVE_R]])


async def run_mpc(
    session: Session,
    settings: MpcSettings,
    on_trace: Callable[..., None] | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    A, B = plant(settings.rate_hz)
    bry = bryson_design(*LESSON_TOLERANCES, settings.rate_hz)
    Q = bry.Q
    aggressive = dlqr(A, B, Q, _r())[0]
    bounds = () if settings.v_max is None else (StateBound(1, settings.v_max),)
    steps = round(settings.step_seconds * settings.rate_hz)
    session.effort_max = settings.u_max
    overshoots: list[dict[str, Any]] = []

    def mpc(d: int, step: float) -> JointMpc:
        Aa, Ba = delay_augment(A, B, d)
        Qa, Ra = augment_cost(Q, _r(), d)
        model = Mpc(
            Aa,
            Ba,
            Qa,
            Ra,
            settings.horizon,
            settings.u_max,
            state_bounds=bounds,
            solver=settings.solver,
        )
        return JointMpc(model, reference=step, delay_ticks=d)

    def lqr(K: np.ndarray, d: int, step: float) -> JointStateFeedback:
        return JointStateFeedback(np.asarray(K, dtype=float).ravel(), step, delay_ticks=d)

    async def one(
        name: str, delay_ms: float, controller: Controller, step: float
    ) -> dict[str, Any]:
        if progress:
            progress(f"{name}: step {step:g} rad, uplink delay {delay_ms:.0f} ms")
        timed = Timed(controller)
        trace = await session.regulate(timed, step, steps, uplink_delay_ms=delay_ms)
        plans = controller.plans if isinstance(controller, JointMpc) else None
        if on_trace:
            label = f"{name}/step={step:g}/delay={delay_ms:.0f}ms"
            if plans:  # the horizon each tick predicted, in joint coordinates
                on_trace(label, trace, horizon=[p.x[:, 0] + step for p in plans])
            else:
                on_trace(label, trace)
        overshoots.append(
            {
                "controller": name,
                "delay_ms": delay_ms,
                "step_rad": step,
                "overshoot_rad": overshoot(trace, step),
                "predicted_rad": None if plans is None else predicted_overshoot(plans, step),
            }
        )
        return row(name, delay_ms, trace, timed, step, settings.u_max)

    s = settings.step
    rows = [
        await one("lqr aggressive", 0.0, lqr(aggressive, 0, s), s),
        await one("lqr bryson", 0.0, lqr(bry.K, 0, s), s),
        await one("mpc", 0.0, mpc(0, s), s),
    ]
    for delay_ms in settings.delays_ms:
        d = settings.ticks(delay_ms)
        Aa, Ba = delay_augment(A, B, d)
        Qa, Ra = augment_cost(Q, bry.R, d)
        K_aug = dlqr(Aa, Ba, Qa, Ra)[0]
        rows.append(await one("lqr naive", delay_ms, lqr(bry.K, 0, s), s))
        rows.append(await one("lqr augmented", delay_ms, lqr(K_aug, d, s), s))
        rows.append(await one("mpc augmented", delay_ms, mpc(d, s), s))
    result: dict[str, Any] = {
        "experiment": "mpc",
        "clock": session.clock,
        "rate_hz": settings.rate_hz,
        "step_rad": s,
        "horizon": settings.horizon,
        "solver": settings.solver,
        "v_max": settings.v_max,
        "u_max": settings.u_max,
        "rows": rows,
    }
    if settings.large_step:
        big = settings.large_step
        result["large_step"] = {
            "step_rad": big,
            "rows": [
                await one("lqr aggressive", 0.0, lqr(aggressive, 0, big), big),
                await one("mpc", 0.0, mpc(0, big), big),
            ],
        }
    session.effort_max = None
    await session.fresh_start(0.0)
    result["overshoot"] = overshoots
    result["horizon_sweep"] = horizon_sweep(settings)
    return result


def _table(rows: list[dict[str, Any]]) -> list[str]:
    lines = [
        f"{'controller':>15}  {'delay':>5}  {'settle':>9}  {'peak u':>6}  {'at bound':>8}  "
        f"{'violations':>10}  {'solve ms p50/p99/max':>22}  {'misses':>6}"
    ]
    for r in rows:
        settle = "never" if r["settle_s"] is None else f"{r['settle_s']:.2f}s"
        t = r["solve_ms"]
        solve = f"{t['p50']:.3f}/{t['p99']:.3f}/{t['max']:.3f}"
        lines.append(
            f"{r['controller']:>15}  {r['delay_ms']:3.0f}ms  {settle:>9}  {r['peak_u']:6.1f}  "
            f"{r['at_bound']:8d}  {r['violations']:10d}  {solve:>22}  {r['deadline_misses']:6d}"
        )
    return lines


def format_table(result: dict[str, Any]) -> str:
    period = 1e3 / result["rate_hz"]
    lines = [
        f"mpc over the socket ({result['clock']} clock, {result['rate_hz']:g} Hz host loop, "
        f"period {period:g} ms, |u| <= {result['u_max']:g} rad/s² at the actuator, "
        f"N = {result['horizon']}, {result['solver']}"
        + ("" if result["v_max"] is None else f", |q̇| <= {result['v_max']:g} rad/s")
        + f"), step {result['step_rad']:g} rad",
        *_table(result["rows"]),
    ]
    big = result.get("large_step")
    if big:
        lines += [f"step {big['step_rad']:g} rad", *_table(big["rows"])[1:]]
    lines.append("overshoot, mrad (MPC: and the largest any of its plans predicted)")
    for p in result["overshoot"]:
        predicted = (
            "" if p["predicted_rad"] is None else f" (predicted {p['predicted_rad'] * 1e3:.3f})"
        )
        lines.append(
            f"  {p['controller']:>15} {p['delay_ms']:3.0f}ms {p['step_rad']:g} rad: "
            f"{p['overshoot_rad'] * 1e3:.3f}{predicted}"
        )
    sweep = result["horizon_sweep"]
    errs = ", ".join(f"N={r['N']}: {r['rel_err']:.1e}" for r in sweep["rows"])
    lines.append(
        f"horizon sweep (unconstrained, terminal weight Q): first move vs DARE gain, rel. err "
        f"{errs}; within {sweep['tolerance']:g} from N = {sweep['matches_from_N']}"
    )
    return "\n".join(lines)
