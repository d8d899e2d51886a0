"""Client cost: what the host side spends per tick, beside the 10 ms a 100 Hz tick has.

In this process, no sockets, each call timed on its own (`perf_counter_ns`), after a warm-up:

* controllers, observation in → `RobotInput` out: the lesson's 2-state LQR
  (`client.joint_control.JointStateFeedback`) and a 12-state one (u = −K x with a 6×12 gain on
  the six arm joints' positions and velocities, plus building the `RobotInput`); beside them
  the wire codecs the driver runs every tick (encode the input, decode the output);
* gains: `client.control.dlqr` on the double integrator at 100 Hz and on a random
  controllable 12×12 / 12×6 system;
* rerun logging: `client.traces.TraceSink` (`--save` to a temporary folder) times its
  `record()` on the caller's thread and its background write; beside it, the same signals
  logged tick by tick with `rr.log` (four 7-joint series and two timing scalars per tick, the
  recording saved to a file), whose cost falls on the loop thread at every tick.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from . import Options, Row, register
from .procs import dist

PERIOD_US = 10_000.0
"""A 100 Hz host tick."""
NUM_JOINTS = 7


def _time_calls(fn: Callable[[], Any], n: int, warmup: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """Wall time (`perf_counter_ns`) and this thread's CPU time of each of `n` calls, in µs:
    on a shared host the wall time's tail is preemption, which the CPU time leaves out."""
    for _ in range(warmup):
        fn()
    wall, cpu = np.empty(n), np.empty(n)
    clock, thread = time.perf_counter_ns, time.thread_time_ns
    for k in range(n):
        c0 = thread()
        t0 = clock()
        fn()
        t1 = clock()
        cpu[k] = thread() - c0
        wall[k] = t1 - t0
    return wall / 1e3, cpu / 1e3


def _timed_row(name: str, kind: str, fn: Callable[[], Any], n: int, warmup: int) -> Row:
    wall, cpu = _time_calls(fn, n, warmup)
    return {"name": name, "kind": kind, **dist(wall, "us_"), **dist(cpu, "cpu_us_")}


def _observation(rng: np.random.Generator) -> Any:
    from client.loop import Observation
    from protocol.wire import ErrorState

    return Observation(
        0.0,
        rng.normal(size=NUM_JOINTS),
        rng.normal(size=NUM_JOINTS),
        np.zeros(NUM_JOINTS),
        ErrorState.NONE,
        0,
    )


def _lqr2() -> np.ndarray:
    from client.control import dlqr, double_integrator

    a, b = double_integrator(0.01)
    k, _p, _e = dlqr(a, b, np.diag([400.0, 1.0]), np.array([[0.25]]))
    return k


def _system12(rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    from client.control import is_controllable

    for _ in range(100):
        a = np.eye(12) + 0.05 * rng.normal(size=(12, 12))
        b = 0.1 * rng.normal(size=(12, 6))
        if is_controllable(a, b):
            return a, b, np.eye(12), np.eye(6)
    raise RuntimeError("no controllable random system drawn")


class TwelveState:
    """u = −K x, x = (q₁…q₆, q̇₁…q̇₆), efforts on the six arm joints, the gripper at zero."""

    def __init__(self, k: np.ndarray) -> None:
        self.K = k

    def __call__(self, obs: Any) -> Any:
        from protocol.wire import JointInput, RobotInput

        x = np.concatenate((obs.q[:6], obs.qd[:6]))
        u = -(self.K @ x)
        efforts = [*u.tolist(), 0.0]
        return RobotInput(tuple(JointInput.effort_command(e) for e in efforts))


def _controllers(n: int, rng: np.random.Generator) -> list[Row]:
    from client.control import dlqr
    from client.joint_control import JointStateFeedback
    from protocol.wire import (
        ErrorState,
        JointOutput,
        RobotOutput,
        decode_robot_output,
        encode_robot_output,
        encode_udp_request,
    )

    obs = _observation(rng)
    two = JointStateFeedback(_lqr2())
    two.reset()
    a, b, q, r = _system12(rng)
    k12, _p, _e = dlqr(a, b, q, r)
    twelve = TwelveState(k12)
    command = twelve(obs)
    reply = encode_robot_output(
        RobotOutput(
            ErrorState.NONE, 1, 0, tuple(JointOutput(*rng.normal(size=6)) for _ in range(7))
        )
    )
    cases: list[tuple[str, Callable[[], Any]]] = [
        ("2-state LQR (JointStateFeedback)", lambda: two(obs)),
        ("12-state LQR (6×12 K @ x + RobotInput)", lambda: twelve(obs)),
        ("wire: encode the input (113 B)", lambda: encode_udp_request(command)),
        ("wire: decode the output (185 B)", lambda: decode_robot_output(reply)),
    ]
    return [_timed_row(name, "per_tick", fn, n, 200) for name, fn in cases]


def _gains(n: int, rng: np.random.Generator) -> list[Row]:
    from client.control import dlqr, double_integrator

    a2, b2 = double_integrator(0.01)
    q2, r2 = np.diag([400.0, 1.0]), np.array([[0.25]])
    a, b, q, r = _system12(rng)
    cases: list[tuple[str, Callable[[], Any]]] = [
        ("dlqr, double integrator (2×2, 2×1)", lambda: dlqr(a2, b2, q2, r2)),
        ("dlqr, random 12×12, 12×6", lambda: dlqr(a, b, q, r)),
    ]
    return [_timed_row(name, "gain", fn, n, 5) for name, fn in cases]


def _gains_in(env_threads: str | None, n: int) -> list[Row]:
    """`_gains` in a fresh interpreter, OpenBLAS's thread count as given (None: its default,
    one thread per CPU): it is read once, when numpy loads."""
    env = dict(os.environ)
    env.pop("OPENBLAS_NUM_THREADS", None)
    if env_threads is not None:
        env["OPENBLAS_NUM_THREADS"] = env_threads
    out = subprocess.run(
        [sys.executable, "-m", __name__, "--gains", str(n)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    rows: list[Row] = json.loads(out.stdout)
    label = f"{env_threads} thread" if env_threads else "default threads"
    for row in rows:
        row["blas_threads"] = env_threads or "default"
        row["name"] += f" [OpenBLAS {label}]"
    return rows


def _trace(ticks: int, rng: np.random.Generator) -> Any:
    from client.loop import Trace

    trace = Trace(100.0)
    for k in range(ticks):
        trace.t.append(k / 100.0)
        trace.q.append(rng.normal(size=NUM_JOINTS))
        trace.qd.append(rng.normal(size=NUM_JOINTS))
        trace.reference.append(np.zeros(NUM_JOINTS))
        trace.command.append(rng.normal(size=NUM_JOINTS))
        trace.rtt_ms.append(float(rng.uniform(0.1, 1.0)))
        trace.lateness_ms.append(float(rng.uniform(0.0, 0.2)))
    return trace


def _sink(runs: int, ticks: int, rng: np.random.Generator, tmp: Path) -> Row:
    from client.rerun_args import Target
    from client.traces import TraceSink

    sink = TraceSink(Target.save(tmp / "sink"), "bench")
    trace = _trace(ticks, rng)
    record_us: list[float] = []
    t0 = time.perf_counter()
    for k in range(runs):
        s = time.perf_counter_ns()
        sink.record(f"run{k}", trace)
        record_us.append((time.perf_counter_ns() - s) / 1e3 / ticks)
    sink.close()
    wall = time.perf_counter() - t0
    cost = sink.cost.summary()
    size = sum(f.stat().st_size for f in (tmp / "sink").glob("*.rrd"))
    return {
        "name": "TraceSink.record (batched, background)",
        "kind": "logging",
        "runs": runs,
        "ticks_per_run": ticks,
        **dist(record_us, "loop_us_per_tick_"),
        "worker_us_per_tick": cost["worker_us_per_tick"],
        "worker_cpu_us_per_tick": cost["worker_cpu_us_per_tick"],
        "total_wall_us_per_tick": wall * 1e6 / (runs * ticks),
        "bytes_per_tick": size / (runs * ticks),
    }


def _per_tick_log(ticks: int, rng: np.random.Generator, tmp: Path) -> Row:
    import rerun as rr

    from client.trace_views import GROUPS, JOINT_NAMES

    trace = _trace(ticks, rng).arrays()
    rec = rr.RecordingStream("inerve-bench", recording_id="per-tick")
    rec.save(tmp / "per_tick.rrd")
    rec.set_time("t", duration=0.0)
    for group in GROUPS:
        rec.log(f"/signals/{group}", rr.SeriesLines(names=JOINT_NAMES), static=True)
    keys = [key for key, _unit in GROUPS.values()]
    per_tick = np.empty(ticks)
    clock = time.perf_counter_ns
    t0 = time.perf_counter()
    for k in range(ticks):
        s = clock()
        rec.set_time("t", duration=float(trace["t"][k]))
        rec.set_time("tick", sequence=k)
        for group, key in zip(GROUPS, keys, strict=True):
            rec.log(f"/signals/{group}", rr.Scalars(trace[key][k]))
        rec.log("/timing/rtt_ms", rr.Scalars(float(trace["rtt_ms"][k])))
        rec.log("/timing/lateness_ms", rr.Scalars(float(trace["lateness_ms"][k])))
        per_tick[k] = clock() - s
    f0 = time.perf_counter()
    rec.flush()
    rec.disconnect()
    flush = time.perf_counter() - f0
    wall = time.perf_counter() - t0
    size = (tmp / "per_tick.rrd").stat().st_size
    return {
        "name": "rr.log every tick (6 entities)",
        "kind": "logging",
        "runs": 1,
        "ticks_per_run": ticks,
        **dist(per_tick / 1e3, "loop_us_per_tick_"),
        "flush_us_per_tick": flush * 1e6 / ticks,
        "total_wall_us_per_tick": wall * 1e6 / ticks,
        "bytes_per_tick": size / ticks,
    }


def render(rows: list[Row], opts: Options, machine: dict[str, Any]) -> str:
    lines = [
        f"client cost (µs; a 100 Hz tick has {PERIOD_US:g})",
        f"{'per tick (wall; CPU p99 beside)':<41}{'p50':>8}{'p99':>8}{'mean':>8}{'% tick':>8}"
        f"{'CPU p99':>9}",
    ]
    for row in rows:
        if row["kind"] == "per_tick":
            lines.append(
                f"{row['name']:<41}{row['us_p50']:8.1f}{row['us_p99']:8.1f}{row['us_mean']:8.1f}"
                f"{row['us_mean'] / PERIOD_US * 100:7.2f}%{row['cpu_us_p99']:9.1f}"
            )
    lines.append(f"{'gain computation':<52}{'p50':>8}{'p99':>8}{'mean':>8}{'CPU p50':>9}")
    for row in rows:
        if row["kind"] == "gain":
            lines.append(
                f"{row['name']:<52}{row['us_p50']:8.0f}{row['us_p99']:8.0f}{row['us_mean']:8.0f}"
                f"{row['cpu_us_p50']:9.0f}"
            )
    lines.append(
        f"{'rerun logging, per tick logged':<41}{'p50':>8}{'p99':>8}{'mean':>8}{'% tick':>8}"
        "  off the loop thread"
    )
    logging = [r for r in rows if r["kind"] == "logging"]
    for row in logging:
        off = (
            f"worker {row['worker_us_per_tick']:.1f} µs/tick "
            f"(CPU {row['worker_cpu_us_per_tick']:.1f})"
            if "worker_us_per_tick" in row
            else f"flush {row['flush_us_per_tick']:.1f} µs/tick"
        )
        lines.append(
            f"{row['name']:<41}{row['loop_us_per_tick_p50']:8.2f}{row['loop_us_per_tick_p99']:8.2f}"
            f"{row['loop_us_per_tick_mean']:8.2f}"
            f"{row['loop_us_per_tick_mean'] / PERIOD_US * 100:7.2f}%  {off}; "
            f"{row['bytes_per_tick']:.0f} B/tick"
        )
    if len(logging) == 2 and logging[0]["loop_us_per_tick_mean"]:
        factor = logging[1]["loop_us_per_tick_mean"] / logging[0]["loop_us_per_tick_mean"]
        lines.append(f"  per-tick rr.log costs the loop thread {factor:.0f}× what TraceSink does")
    return "\n".join(lines)


@register("client_cost", render=render)
def run(opts: Options) -> list[Row]:
    rng = np.random.default_rng(8)
    n = 5_000 if opts.quick else 20_000
    rows = _controllers(n, rng)
    gains_n = 30 if opts.quick else 150
    rows += _gains_in(None, gains_n) + _gains_in("1", gains_n)
    with tempfile.TemporaryDirectory(prefix="bench-rrd-") as tmp:
        ticks = 1000
        rows.append(_sink(3 if opts.quick else 10, ticks, rng, Path(tmp)))
        rows.append(_per_tick_log(2000 if opts.quick else 5000, rng, Path(tmp)))
    return rows


def _main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--gains", type=int, required=True, metavar="N")
    args = p.parse_args()
    rows = _gains(min(max(args.gains, 1), 1000), np.random.default_rng(8))
    sys.stdout.write(json.dumps(rows) + "\n")


if __name__ == "__main__":
    _main()
