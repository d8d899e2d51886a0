"""Scale: how many arms one daemon serves on one core at 500 Hz, and what each arm costs.

For each plant and N = 1, 2, 4, 8, 12, 16, 24, 32, 48, 64: a fresh daemon serving N arms (on
127.0.0.x addresses checked free), pinned to CPU 0 (`sched_setaffinity` at spawn), and this
process, pinned to CPU 1, driving every arm at 100 Hz with the lesson's traffic (per host tick
a poll and a position command, as `HostLoop` sends; the replies are read by each `ArmDriver`,
but no controller runs, so that the client core keeps up at large N). After a warm-up the lab's
`status(reset_timing=True)` opens the timing window, and closes it after the measurement:
p99 lateness and missed ticks cover exactly that window, the daemon's CPU time
(/proc/<pid>/stat utime + stime) the same interval.

A step passes with p99 lateness ≤ 0.5 ms and no missed tick; beside that verdict, each step is
compared with the bare timerfd loop (no work, pinned to the daemon's CPU, for the same window,
measured once before the steps): p99 within 1.2× of the loop's and no more missed ticks, since
on a shared VM the loop itself may miss the absolute target. Stepping goes on past a failing
step (on a shared host one may be another job's burst) and stops after three failing in a
row, or when the daemon is overloaded: its core saturated, more than 3 ticks per wake-up on
average, or the lab or a client's connection not answered in time (an overloaded daemon runs
every overdue tick back to back, so it falls further behind and stops answering).

CPU per arm per tick = daemon CPU / (window ticks × N); its slope over N (least squares, over
the steps that were not overloaded) is the marginal cost of one more arm, without the loop's
fixed cost; 2 ms over that slope is the compute bound on arms per core.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import sys
import time
from typing import Any

import numpy as np

from hostio.ports import free_loopbacks

from . import HostLoad, Options, Row, register
from .procs import connect_holding, cpu_seconds, daemon, fmt, host_cpus
from .tick_timing import BARE_NO_WORK, baseline_phase

STEPS = (1, 2, 4, 8, 12, 16, 24, 32, 48, 64)
PLANTS = ("wxai", "double-integrator")
CLIENT_HZ = 100.0
PERIOD_US = 2000.0
WARMUP_S = 1.0
TARGET_P99_MS = 0.5
TARGET_ARMS = 8
TARGET_CPU_US = 40.0
BARE_P99_RATIO = 1.2
"""A step keeps up with the bare loop: p99 lateness within this ratio of its, no more missed."""
SATURATED = 0.9
"""Daemon CPU use (cores) at which stepping further only measures an overloaded core."""
MAX_FAILS = 3
MAX_TICKS_PER_WAKE = 3.0
"""Ticks per wake-up beyond which the loop is catching up rather than keeping time."""
MAX_LAB_S = 1.0
"""A lab status slower than this: the loop is so far behind that it barely serves sockets."""
LAB_TIMEOUT_S = 30.0


async def _drive(driver: Any, hold: Any, offset_s: float, stop: asyncio.Event) -> None:
    """100 Hz from `offset_s` on: a poll and a command per tick; replies handled by the driver.

    On the host loop's own ticker: a late wake-up skips the ticks it slept through, never bursts.
    """
    from client.loop import fixed_rate

    ticks = fixed_rate(1.0 / CLIENT_HZ, sys.maxsize, start_in_s=offset_s)
    async with contextlib.aclosing(ticks):
        async for k, _late, _missed in ticks:
            if stop.is_set():
                return
            driver.poll()
            driver.send(hold)
            if (k + 1) % 64 == 0:
                driver.drain()  # the driver keeps receptions until drained


async def drive_for(ips: list[str], seconds: float) -> None:
    """Every arm held at 100 Hz (phases spread over the period) for `seconds`, then closed."""
    stop = asyncio.Event()
    drivers = [await connect_holding(ip) for ip in ips]
    try:
        tasks = [
            asyncio.create_task(_drive(d, h, i / len(ips) / CLIENT_HZ, stop))
            for i, (d, h) in enumerate(drivers)
        ]
        await asyncio.sleep(seconds)
        stop.set()
        await asyncio.gather(*tasks)
    finally:
        for d, _h in drivers:
            await d.close()


class Overloaded(Exception):
    """The daemon could not keep its clients or its lab answered in time."""


def _against(row: Row, bare: Row | None) -> None:
    """The step beside the bare loop's window of the same length (None: not measured)."""
    p99, bare_p99 = row.get("lateness_ms_p99"), (bare or {}).get("p99_ms")
    if bare is None or p99 is None or not bare_p99 or "missed" not in row:
        row["vs_bare"] = None
        return
    row["vs_bare"] = {
        "p99_ratio": p99 / bare_p99,
        "missed": row["missed"],
        "bare_missed": bare["missed"],
        "keeps_up": bool(p99 <= BARE_P99_RATIO * bare_p99 and row["missed"] <= bare["missed"]),
    }


async def _step(plant: str, ips: list[str], seconds: float, pin: bool) -> Row:
    n = len(ips)
    row: Row = {"name": f"{plant}, {n} arm(s)", "kind": "step", "plant": plant, "arms": n}
    try:
        row.update(await _measure_step(plant, ips, seconds, pin))
    except Overloaded as exc:
        row.update(overloaded=str(exc), passes=False)
        return row
    p99 = row["lateness_ms_p99"]
    per_wake = row["ticks"] / row["wakeups"] if row["wakeups"] else math.inf
    row["overloaded"] = (
        f"{per_wake:.1f} ticks per wake-up (catching up)"
        if per_wake > MAX_TICKS_PER_WAKE
        else f"the lab took {row['lab_s']:.1f} s to answer"
        if row["lab_s"] > MAX_LAB_S
        else None
    )
    row["passes"] = bool(
        p99 is not None and p99 <= TARGET_P99_MS and row["missed"] == 0 and not row["arm_errors"]
    )
    return row


async def _measure_step(plant: str, ips: list[str], seconds: float, pin: bool) -> Row:
    from client.driver import ConnectionLost
    from client.lab import LabClient

    n = len(ips)
    async with daemon(ips, plant, cpus={0} if pin else None, stop_timeout_s=3.0) as d:
        lab = await LabClient("127.0.0.1", d.lab_port).connect()
        stop = asyncio.Event()
        drivers: list[Any] = []
        tasks: list[asyncio.Task[None]] = []
        try:
            try:
                for ip in ips:
                    drivers.append(await connect_holding(ip))
            except (asyncio.TimeoutError, ConnectionLost, OSError) as exc:
                raise Overloaded(
                    f"a client could not connect ({len(drivers)}/{n} had): "
                    f"{type(exc).__name__} {exc}"
                ) from None
            tasks = [
                asyncio.create_task(_drive(drv, hold, i / n / CLIENT_HZ, stop))
                for i, (drv, hold) in enumerate(drivers)
            ]
            await asyncio.sleep(WARMUP_S)
            try:
                start = await asyncio.wait_for(lab.status(reset_timing=True), LAB_TIMEOUT_S)
                c0, t0 = cpu_seconds(d.pid), time.monotonic()
                await asyncio.sleep(seconds)
                end = await asyncio.wait_for(lab.status(reset_timing=True), LAB_TIMEOUT_S)
                c1, t1 = cpu_seconds(d.pid), time.monotonic()
                s0 = time.monotonic()
                await asyncio.wait_for(lab.status(arm=0), LAB_TIMEOUT_S)
                lab_s = time.monotonic() - s0
            except asyncio.TimeoutError:
                raise Overloaded(f"the lab did not answer within {LAB_TIMEOUT_S:g} s") from None
        finally:
            stop.set()
            for task in tasks:
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(task, 1.0)
            for drv, _hold in drivers:
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(drv.close(), 2.0)
            with contextlib.suppress(Exception):
                await asyncio.wait_for(lab.close(), 2.0)
    timing = end["timing"]
    ticks = int(timing["ticks"])
    cpu = c1 - c0
    inputs = sum(
        b["datagrams"]["in"] - a["datagrams"]["in"]
        for a, b in zip(start["arms"], end["arms"], strict=True)
    )
    return {
        "window_s": t1 - t0,
        "ticks": ticks,
        "wakeups": int(timing.get("wakeups", 0)),
        "missed": int(timing["missed"]),
        "lateness_ms_p50": timing.get("lateness_ms_p50"),
        "lateness_ms_p99": timing.get("lateness_ms_p99"),
        "lateness_ms_max": timing.get("lateness_ms_max"),
        "window_complete": timing.get("window_complete"),
        "daemon_cpu_s": cpu,
        "daemon_cores": cpu / (t1 - t0),
        "cpu_us_per_arm_tick": cpu / (ticks * n) * 1e6 if ticks else None,
        "inputs_per_arm_s": inputs / n / (t1 - t0),
        "arm_errors": [a["error_state"] for a in end["arms"] if a["error_state"] != "none"],
        "lab_s": lab_s,
    }


def _slope(rows: list[Row]) -> float | None:
    """Least-squares µs of daemon CPU per tick per extra arm."""
    pts = [
        (r["arms"], r["daemon_cpu_s"] / r["ticks"] * 1e6)
        for r in rows
        if r.get("ticks") and not r.get("overloaded")
    ]
    if len(pts) < 2:
        return None
    x, y = np.array(pts, dtype=float).T
    return float(np.polyfit(x, y, 1)[0])


async def _measure(opts: Options) -> list[Row]:
    seconds = max(2.0, opts.seconds / 6.0)
    budget_s = 40.0 if opts.quick else 70.0
    cpus = host_cpus()
    pin = len(cpus) >= 2 and 0 in cpus and 1 in cpus
    ips = free_loopbacks(max(STEPS))
    rows: list[Row] = []
    mine = os.sched_getaffinity(0)
    if pin:
        os.sched_setaffinity(0, {1})
    try:
        bare = {
            **await baseline_phase(BARE_NO_WORK, seconds, {0} if pin else None),
            "name": f"bare loop, {seconds:g} s" + (", CPU 0" if pin else ""),
            "kind": "bare",
        }
        rows.append(bare)
        for plant in PLANTS:
            t_plant = time.monotonic()
            steps: list[Row] = []
            fails = 0
            stopped = "reached the last step"
            for n in STEPS:
                if time.monotonic() - t_plant > budget_s:
                    stopped = f"time budget ({budget_s:g} s) spent"
                    break
                row = await _step(plant, ips[:n], seconds, pin)
                _against(row, bare)
                steps.append(row)
                fails = 0 if row["passes"] else fails + 1
                if row.get("overloaded"):
                    stopped = f"overloaded at {n} arms: {row['overloaded']}"
                    break
                if row["daemon_cores"] >= SATURATED:
                    stopped = f"the daemon's core saturated at {n} arms"
                    break
                if fails >= MAX_FAILS:
                    stopped = f"{MAX_FAILS} failing steps in a row"
                    break
            passing = [r["arms"] for r in steps if r["passes"]]
            keeping_up = [r["arms"] for r in steps if (r.get("vs_bare") or {}).get("keeps_up")]
            slope = _slope(steps)
            rows += steps
            rows.append(
                {
                    "name": f"{plant}: summary",
                    "kind": "summary",
                    "plant": plant,
                    "most_arms_passing": max(passing) if passing else 0,
                    "most_arms_keeping_up": max(keeping_up) if keeping_up else 0,
                    "stopped": stopped,
                    "marginal_cpu_us_per_arm_tick": slope,
                    "compute_bound_arms": int(PERIOD_US // slope) if slope and slope > 0 else None,
                    "pinned": pin,
                }
            )
    finally:
        if pin:
            os.sched_setaffinity(0, mine)
    return rows


def render(rows: list[Row], opts: Options, machine: dict[str, Any]) -> str:
    host = next((r for r in rows if r["kind"] == "host"), {})
    pinned = any(r.get("pinned") for r in rows if r["kind"] == "summary")
    lines = [
        "scale: one daemon, N arms, 500 Hz"
        + (", daemon pinned to CPU 0, clients on CPU 1" if pinned else " (not pinned: < 2 CPUs)")
        + f"; every arm driven at {CLIENT_HZ:g} Hz (poll + command)",
        f"{'step':<26}{'p50 ms':>8}{'p99 ms':>8}{'max ms':>8}{'missed':>7}{'cores':>7}"
        f"{'µs/arm/tick':>12}{'in/arm/s':>9}  verdict; against the bare loop",
    ]
    for row in rows:
        if row["kind"] == "bare":
            lines.append(
                f"{row['name']:<26}{fmt(row['p50_ms'])}{fmt(row['p99_ms'])}{fmt(row['max_ms'])}"
                f"{row['missed']:>7}{row['cores']:7.2f}  (the baseline)"
            )
        elif row["kind"] == "step" and "ticks" not in row:
            lines.append(f"{row['name']:<26}  FAIL: overloaded ({row['overloaded']})")
        elif row["kind"] == "step":
            verdict = "pass" if row["passes"] else "FAIL"
            if row.get("overloaded"):
                verdict += f" (overloaded: {row['overloaded']})"
            if row["arm_errors"]:
                verdict += f" ({len(row['arm_errors'])} arm errors: {row['arm_errors'][0]})"
            if vs := row.get("vs_bare"):
                verdict += (
                    f"; p99 {vs['p99_ratio']:.2f}×, missed {vs['missed']} vs {vs['bare_missed']}: "
                    + ("keeps up" if vs["keeps_up"] else "does NOT keep up")
                )
            lines.append(
                f"{row['name']:<26}{fmt(row['lateness_ms_p50'])}{fmt(row['lateness_ms_p99'])}"
                f"{fmt(row['lateness_ms_max'])}{row['missed']:>7}{row['daemon_cores']:7.2f}"
                f"{fmt(row['cpu_us_per_arm_tick'], '12.1f', 12)}{row['inputs_per_arm_s']:9.0f}"
                f"  {verdict}"
            )
        elif row["kind"] == "summary":
            slope = row["marginal_cpu_us_per_arm_tick"]
            bound = row["compute_bound_arms"]
            lines.append(
                f"  {row['plant']}: most arms passing {row['most_arms_passing']}, keeping up "
                f"with the bare loop {row['most_arms_keeping_up']} "
                f"(target ≥ {TARGET_ARMS} for wxai; stopped: {row['stopped']}); marginal CPU "
                f"{fmt(slope, '.1f', 1)} µs/arm/tick (target ≤ {TARGET_CPU_US:g}), "
                f"compute bound {bound if bound is not None else '-'} arms per core"
            )
    if host.get("others_cpu_cores") is not None:
        lines.append(
            f"(pass: p99 ≤ {TARGET_P99_MS:g} ms and 0 missed; keeps up: p99 ≤ {BARE_P99_RATIO:g}× "
            f"the bare loop's and no more missed; the rest of the host used "
            f"{host['others_cpu_cores']:.1f} cores meanwhile, on both CPUs)"
        )
    return "\n".join(lines)


@register("scale", render=render)
def run(opts: Options) -> list[Row]:
    host = HostLoad()
    rows = asyncio.run(_measure(opts))
    rows.append({"name": "host", "kind": "host", "others_cpu_cores": host.others_cores()})
    return rows
