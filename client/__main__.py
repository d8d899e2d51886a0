"""`python -m client <experiment>`: the lesson's experiments against a controller, over UDP.

Each prints the lesson's table, writes the figures as JSON (`--json`), and streams every run's
ticks to rerun while it runs (rerun's own flags: `--save DIR`, `--serve`, `--connect`, `--spawn`).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import signal
import sys
import threading
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from . import rerun_args
from .experiments import arm as arm_experiments
from .experiments import augmented, bryson, latency, mpc, plans, report, sweep
from .experiments.joint_model import ARM_JOINT_STEP, DEFAULT_START_POSE
from .experiments.progress import Progress
from .experiments.report import status, table_stream, write_json
from .experiments.session import Session
from .experiments.target import add_connection_options, format_plan, open_session, plan_header
from .settings import EXIT_USAGE, Parser, declare
from .traces import TraceSink

Runner = Callable[[Session, Callable[..., None], Progress], Awaitable[dict[str, Any]]]


def parser() -> argparse.ArgumentParser:
    p = Parser(prog="python -m client", description=__doc__)
    common = Parser(add_help=False)
    add_connection_options(common)
    common.add_argument(
        "--json", type=Path, metavar="PATH", help="write the result as JSON here ('-': stdout)"
    )
    rerun_args.add_args(common)
    common.add_argument(
        "--no-progress", action="store_true", help="no progress bar, even on a terminal"
    )
    sub = p.add_subparsers(dest="experiment", required=True)

    s = sub.add_parser(
        "sweep", parents=[common], help="the Q/R sweep table", description="the Q/R sweep table"
    )
    s.add_argument("--R", type=float, nargs="+", default=list(sweep.LESSON_R))
    s.add_argument("--q-tol", type=float)
    s.add_argument("--v-tol", type=float)
    s.add_argument(
        "--step",
        type=float,
        help=f"rad (default 0.05 on the double integrator; on an arm joint {ARM_JOINT_STEP:g}: "
        "the gentlest gain's first torque must break the joint's stiction)",
    )
    s.add_argument(
        "--arm-joint",
        type=int,
        metavar="J",
        help="an arm's joint J (index) as the lesson's plant (0 = base yaw, 1 = shoulder): "
        "external_effort, τ = M_jj·u, the other joints held (default: joint 0 as the double "
        "integrator; on the emulator's wxai plant, 0 as an arm joint; on a real arm give it)",
    )
    s.add_argument(
        "--start-pose",
        type=str,
        default=DEFAULT_START_POSE,
        help="--arm-joint: the pose the arm starts in and is held at, 7 values in rad",
    )
    s.add_argument("--payload-kg", type=float)
    s.add_argument(
        "--settle-max-s",
        type=float,
        metavar="S",
        help="check: each step settles (1 %%) within this, s (default: within the 3 s run)",
    )
    s.add_argument(
        "--settle-tol-s",
        type=float,
        metavar="S",
        help="check: ... and within this of the linear model's settling time, s "
        "(double integrator only)",
    )

    a = sub.add_parser(
        "augmented",
        parents=[common],
        help="naive Bryson vs delay-augmented LQR at a delay",
        description="naive Bryson vs delay-augmented LQR at a delay",
    )
    a.add_argument("--delay-ms", type=float, help="uplink delay (whole ticks)")
    _tolerances(a)
    a.add_argument("--step", type=float, help="position step from rest")

    lat = sub.add_parser(
        "latency",
        parents=[common],
        help="RTT histogram, loss, implications",
        description="RTT histogram, loss, implications",
    )
    lat.add_argument("--seconds", type=float, help="probe duration")
    lat.add_argument(
        "--resolution-ms",
        type=float,
        default=1.0,
        help="virtual clock: the time step replies are timed with",
    )

    b = sub.add_parser(
        "bryson",
        parents=[common],
        help="Bryson's rule, the design, checkpoints",
        description="Bryson's rule, the design, checkpoints",
    )
    _tolerances(b)
    b.add_argument("--step", type=float, help="position step from rest")
    m = sub.add_parser(
        "mpc",
        parents=[common],
        help="clipped LQR vs constrained MPC, delays",
        description="clipped LQR vs constrained MPC, delays",
    )
    m.add_argument("--u-max", type=float, help="actuator effort limit")
    m.add_argument("--horizon", type=int, help="MPC horizon N, host ticks")
    m.add_argument(
        "--delay-ms",
        type=float,
        nargs="+",
        default=[40.0, 80.0],
        help="uplink delays of the delayed rows, ms (whole host ticks)",
    )
    m.add_argument("--v-max", type=float, help="optional MPC velocity bound, rad/s (default: none)")
    m.add_argument("--step", type=float, help="position step from rest")
    arm_experiments.add_parser(sub, [common])
    return declare(p)  # every declared value checked while parsing (client/settings.py)


def _tolerances(p: argparse.ArgumentParser) -> None:
    p.add_argument("--q-tol", type=float, help="position tolerance")
    p.add_argument("--v-tol", type=float, help="velocity tolerance")
    p.add_argument("--u-tol", type=float, help="command tolerance")


def _sweep_units(settings: sweep.SweepSettings) -> int:
    """Runs a sweep will take: a step response, then delays up to the analytic ceiling."""
    units = 0
    for r in settings.R:
        crit = sweep.design(settings, r)["critical_delay_ms_analytic"]
        ceiling = settings.max_delay_ms if crit is None else min(crit, settings.max_delay_ms)
        units += 1 + math.ceil(ceiling / settings.delay_step_ms)
    return units


def experiment(args: argparse.Namespace) -> tuple[int, Runner, Callable[[dict[str, Any]], str]]:
    """What to run: (progress units, runner, table formatter)."""
    if args.experiment == "sweep":
        ss = sweep.SweepSettings(
            R=tuple(args.R),
            q_tol=args.q_tol,
            v_tol=args.v_tol,
            step=args.step,
            rate_hz=args.rate_hz,
            arm_joint=args.arm_joint,
            start_pose=tuple(args.start_pose),
            payload_kg=args.payload_kg,
            settle_max_s=args.settle_max_s,
            settle_tol_s=args.settle_tol_s,
        )
        return (
            _sweep_units(ss),
            lambda session, on_trace, progress: sweep.run_sweep(session, ss, on_trace, progress),
            sweep.format_table,
        )
    if args.experiment == "augmented":
        sa = augmented.AugmentedSettings(
            delay_ms=args.delay_ms,
            q_tol=args.q_tol,
            v_tol=args.v_tol,
            u_tol=args.u_tol,
            step=args.step,
            rate_hz=args.rate_hz,
        )
        return (
            len(augmented.RUNS),
            lambda session, on_trace, progress: augmented.run_augmented(
                session, sa, on_trace, progress
            ),
            augmented.format_table,
        )
    if args.experiment == "latency":
        sl = latency.LatencySettings(
            seconds=args.seconds, rate_hz=args.rate_hz, resolution_ms=args.resolution_ms
        )
        return (
            max(1, math.ceil(args.seconds)),
            lambda session, on_trace, progress: latency.run_latency(
                session, sl, on_trace, progress
            ),
            latency.format_table,
        )
    if args.experiment == "mpc":
        sm = mpc.MpcSettings(
            u_max=args.u_max,
            horizon=args.horizon,
            delays_ms=tuple(args.delay_ms),
            v_max=args.v_max,
            step=args.step,
            rate_hz=args.rate_hz,
        )
        return (
            sm.runs,
            lambda session, on_trace, progress: mpc.run_mpc(session, sm, on_trace, progress),
            mpc.format_table,
        )
    sb = bryson.BrysonSettings(
        q_tol=args.q_tol, v_tol=args.v_tol, u_tol=args.u_tol, step=args.step, rate_hz=args.rate_hz
    )
    return (
        1,
        lambda session, on_trace, progress: bryson.run_bryson(session, sb, on_trace, progress),
        bryson.format_table,
    )


async def run(args: argparse.Namespace, sink: TraceSink) -> dict[str, Any]:
    units, runner, table = experiment(args)
    out = table_stream(args.json)
    if args.dry_run:
        result = {**plan_header(args), **plans.plan(args)}
        print(format_plan(result), file=out)
        sink.close()
        write_json(args.json, result)
        return result
    progress = Progress(units, sys.stderr.isatty() and not args.no_progress)
    session: Session | None = None
    try:
        session = await open_session(args)
        result = {**await runner(session, sink.record, progress), **session.header()}
    finally:
        progress.finish()
        if session is not None:
            await session.close()
        written = sink.close()
    text = table(result)
    print(text, file=out, flush=True)
    sink.log_text(f"{args.experiment} table", text)
    if written:
        result["rerun"] = written
        cost = sink.cost.summary()
        result["rerun_cost"] = cost
        status(
            f"traces: {written} ({cost['runs']} runs, {cost['ticks']} ticks; "
            f"{cost['record_us_per_tick']:.2f} µs/tick in the experiment, "
            f"{cost['worker_us_per_tick']:.1f} µs/tick on the rerun thread)"
        )
    if sink.dropped:
        result["rerun_dropped"] = list(sink.dropped)
        status(f"traces: {len(sink.dropped)} of {len(sink.recorded)} runs dropped (no viewer)")
    write_json(args.json, result)
    return result


def hold_until_interrupted() -> None:
    """Keep a served stream up for late viewers until Ctrl-C or SIGTERM (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        return
    stop = threading.Event()
    signals = (signal.SIGINT, signal.SIGTERM)
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in signals}
    try:
        stop.wait()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def main(argv: list[str] | None = None) -> int:
    p = parser()
    return report.one_line_errors(p.prog, lambda: _main(p, p.parse_args(argv)))


def _main(p: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    try:
        target = rerun_args.target(args)
    except ValueError as exc:
        print(f"{p.prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.experiment == "arm":  # the coupled arm keeps its own sink (the 3D arm)
        result = asyncio.run(arm_experiments.run(args))
        return report.exit_status(result["experiment"], result, table_stream(args.json))
    sink = TraceSink(target, args.experiment)
    if sink.serving:
        status(f"rerun: serving at {sink.url} (view: rerun {sink.url})")
    try:
        result = asyncio.run(run(args, sink))
        code = report.exit_status(args.experiment, result, table_stream(args.json))
        if sink.serving:
            sys.stdout.flush()
            status("rerun: still serving for late viewers; Ctrl-C stops")
            hold_until_interrupted()
    finally:
        sink.stop()
    return code


if __name__ == "__main__":
    sys.exit(main())
