"""`mpc`: the lesson's saturating row, with the actuator as it is, against constrained MPC.

The controller's effort limit of the regulated joint is set to u_max (8 rad/s²) through the
joint-limits configuration, so a command beyond it is clipped by the controller, as on
hardware. Over the socket, at 100 Hz, each from rest to the step:

* the aggressive LQR (R = 1/1024: 25 rad/s² wanted), clipped by the actuator;
* the Bryson LQR (R = 1/64: it never reaches the bound on the lesson's step);
* MPC with the aggressive cost, |u| <= u_max, horizon N, solved every tick (DAQP);
* the fast cost (Q = diag(400, 1/4), R = 1/65536), which only a constrained controller can
  use: clipped LQR with it, and MPC with it;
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

from ..control import (
    augment_cost,
    delay_augment,
    delayed_closed_loop,
    dlqr,
    finite_horizon_lqr,
    spectral_radius,
)
from ..control.mpc import Mpc, Solver, StateBound, first_move_gain
from ..joint_control import JointMpc, JointStateFeedback
from ..loop import Controller, Observation, Trace
from .checks import Check, as_dicts
from .lesson import LESSON_TOLERANCES, bryson_design, finite, lqr_design, plant
from .metrics import step_figures
from .session import Session

AGGRESSIVE_R = 1 / 1024
FAST_V_TOL = 2.0
FAST_R = 1 / 65536
"""The fast cost: Bryson's rule with a 2 rad/s velocity tolerance, Q = diag(400, 1/4), and a
command that is almost free, R = 1/65536 (= 1/256², the lesson's R sequence two steps on).

MPC's point is that the bound is in the problem, so its cost need not keep the command small:
with R → 0 and the bound doing the limiting, the plan approaches the time-optimal bang-bang
(accelerate at +u_max, brake at −u_max: 2·sqrt(0.05/8) = 0.16 s for the lesson's step). The
velocity weight sets the final approach: the cheap-control loop slides in along q̇ = −(√Q11/√Q22)·q,
a time constant of 1/40 s here. Chosen by simulating the 0.05 rad step on the ZOH model, |u| <= 8,
N = 40 (Q22 from 1 to 1e-4, R from 1/1024 to 1e-8): with Q22 = 1 (the lesson's) no R settles
sooner than 0.26 s (the 1/20 s slide is the limit); with Q22 = 1/4 and R <= 1/16384 MPC settles
in 0.16 s without overshoot, the time-optimal figure; a smaller Q22 (1/9 and below) makes the
plan itself overshoot (1-2.6 mrad, settling in 0.19-0.21 s). The same cost as an LQR gain
(K ≈ (2400, 93)) asks ~118 rad/s² and, clipped, overshoots and settles later."""
SWEEP_N = (1, 2, 5, 10, 20, 30, 40, 60, 80)
MATCH_TOL = 1e-6
OVERSHOOT_TOL_RAD = 1e-5
"""MPC's overshoot may exceed its plans' largest prediction by this much: positions cross the
wire as float32 (an ulp at 0.5 rad is 6e-8), and in realtime the command lands a fraction of a
firmware tick later than the model assumes. 1e-5 rad is 2 % of the 1 % band of the 0.05 rad step."""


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
        return 5 + 3 * len(self.delays_ms) + (2 if self.large_step else 0)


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


def fast_cost() -> tuple[np.ndarray, np.ndarray]:
    """(Q, R) of the fast cost (see FAST_R)."""
    return np.diag([1 / LESSON_TOLERANCES[0] ** 2, 1 / FAST_V_TOL**2]), np.array([[FAST_R]])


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

    Q_fast, R_fast = fast_cost()
    fast = dlqr(A, B, Q_fast, R_fast)[0]

    def mpc(d: int, step: float, cost: tuple[np.ndarray, np.ndarray] = (Q, _r())) -> JointMpc:
        Aa, Ba = delay_augment(A, B, d)
        Qa, Ra = augment_cost(*cost, d)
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
        await one("lqr fast", 0.0, lqr(fast, 0, s), s),
        await one("mpc fast", 0.0, mpc(0, s, (Q_fast, R_fast)), s),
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
        "costs": {
            "aggressive": {"Q": Q.tolist(), "R": AGGRESSIVE_R, "K": aggressive.ravel().tolist()},
            "bryson": {"Q": Q.tolist(), "R": float(bry.R[0, 0]), "K": bry.K.ravel().tolist()},
            "fast": {"Q": Q_fast.tolist(), "R": FAST_R, "K": fast.ravel().tolist()},
        },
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
    result["checks"] = as_dicts(checks(result, settings, bry.K))
    return result


def checks(result: dict[str, Any], settings: MpcSettings, K_bryson: np.ndarray) -> list[Check]:
    """What the experiment claims, per row: MPC never commands outside the budget and settles;
    the naive gain never settles where its delayed closed loop has ρ >= 1; an LQR row that never
    clipped settles; MPC overshoots no more than its own plans predicted; and MPC with the fast
    cost settles the step sooner than the clipped aggressive LQR. Otherwise a clipped LQR row
    has no settling check: once it clips the analysis no longer applies (that is the lesson's
    point), and its row reports what it did."""
    A, B = plant(settings.rate_hz)
    within = settings.step_seconds
    out: list[Check] = []
    big = result.get("large_step")
    tables = [(result["step_rad"], result["rows"])] + (
        [] if not big else [(big["step_rad"], big["rows"])]
    )
    for step, rows in tables:
        for r in rows:
            name = f"{r['controller']} {r['delay_ms']:.0f} ms, step {step:g} rad"
            if r["controller"].startswith("mpc"):
                out.append(Check.equal(f"{name}: commands beyond the bound", r["violations"], 0))
                out.append(Check.settles(f"{name}: settles", r["settle_s"], within))
                continue
            if r["controller"] == "lqr naive":  # the Bryson gain, blind to the delay
                d = settings.ticks(r["delay_ms"])
                rho = spectral_radius(delayed_closed_loop(A, B, K_bryson.ravel(), d))
                if rho >= 1:  # diverges; clipped, its oscillation holds its amplitude
                    out.append(Check.never_settles(f"{name} (ρ = {rho:.3f})", r["settle_s"]))
                    continue
            if not r["violations"]:  # the DARE gain of its own (augmented) model: stable
                out.append(Check.settles(f"{name}: settles", r["settle_s"], within))
    for o in result["overshoot"]:
        if o["predicted_rad"] is None:
            continue
        out.append(
            Check.at_most(
                f"{o['controller']} {o['delay_ms']:.0f} ms, step {o['step_rad']:g} rad: "
                "overshoot within its plans' prediction",
                o["overshoot_rad"],
                o["predicted_rad"] + OVERSHOOT_TOL_RAD,
                "rad",
            )
        )
    rows = {(r["controller"], r["delay_ms"]): r for r in result["rows"]}
    clipped = rows["lqr aggressive", 0.0]["settle_s"]
    out.append(
        Check(
            "mpc fast settles the step sooner than the clipped aggressive LQR",
            f"< {'never' if clipped is None else f'{clipped:.2f}'} s",
            rows["mpc fast", 0.0]["settle_s"],
            _sooner(rows["mpc fast", 0.0]["settle_s"], clipped),
            "s",
        )
    )
    return out


def _sooner(a: float | None, b: float | None) -> bool:
    return a is not None and (b is None or a < b - 1e-9)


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
