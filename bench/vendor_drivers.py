"""Vendor drivers: four arms in one daemon, each driven by the vendor's driver without sleeps.

The vendor's teleoperation pattern reads one arm and commands another as fast as the driver
returns: no sleep in the loop, so each driver process keeps a core as busy as it can. Here four
such processes (`trossen_arm`, position mode, `get_all_positions` then `set_all_positions(...,
0.0, False)` in a loop, each on its own arm) share this 2-core machine with the daemon serving
all four arms. After the drivers have configured and run for a warm-up, the lab's
`status(reset_timing=True)` opens the daemon's timing window; it closes after the measurement.

The figure is the daemon's tick lateness p99 as a ratio to a bare timerfd loop doing no work,
measured in the same run, once on the daemon's defaults (SCHED_FIFO 20 where the process may,
as it may when the bench runs as root) and once under the normal scheduler (`--rt-priority 0`),
and whether every driver call succeeded (a driver whose daemon thread saw no reply raises at
its next call). Target: ratio ≤ 2 and no failed call. Beside it, the datagram rate the drivers
reach, the ticks the daemon missed (a p99 counts only the ticks that ran), and what the drivers
said about lost replies: a driver warns when more than 1 000 of its last 5 000 were lost, and
retransmits up to 100 times when its first reply does not come.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import subprocess
import sys
import time
from typing import Any

from emulator.settings import RT_AUTO
from hostio.ports import free_loopbacks

from . import HostLoad, Options, Row, register
from .procs import daemon, fmt, ratio
from .tick_timing import BARE_NO_WORK, baseline_phase

ARMS = 4
WARMUP_S = 2.0
CONFIGURE_S = 30.0
TARGET_RATIO = 2.0
PHASES = ((RT_AUTO, "the daemon's defaults"), (0, "--rt-priority 0"))
"""Each phase's --rt-priority, and how the table names it."""

WORKER = """
import json, sys, time
import trossen_arm as ta

ip, seconds = sys.argv[1], float(sys.argv[2])
driver = ta.TrossenArmDriver()
driver.configure(ta.Model.wxai_v0, ta.StandardEndEffector.wxai_v0_follower, ip, False, 5.0)
driver.set_all_modes(ta.Mode.position)
hold = list(driver.get_all_positions())
print("ready", flush=True)
calls = failures = 0
error = ""
end = time.monotonic() + seconds
while time.monotonic() < end and calls < 10_000_000:
    try:
        q = driver.get_all_positions()
        driver.set_all_positions(hold, 0.0, False)
        calls += 2
    except Exception as exc:
        failures += 1
        error = str(exc)[:200]
        break
driver.cleanup()
print(json.dumps({"ip": ip, "calls": calls, "failures": failures, "error": error}), flush=True)
"""


def _worker(ip: str, seconds: float) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", WORKER, ip, str(seconds)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


async def _line(proc: subprocess.Popen[str], timeout_s: float) -> str:
    assert proc.stdout is not None
    line = await asyncio.wait_for(asyncio.to_thread(proc.stdout.readline), timeout_s)
    if not line:
        assert proc.stderr is not None
        raise RuntimeError(f"a driver exited ({proc.poll()}): {proc.stderr.read()[-500:]}")
    return line.strip()


async def _phase(seconds: float, rt_priority: int, label: str) -> Row:
    from client.lab import LabClient

    ips = free_loopbacks(ARMS)
    host = HostLoad()
    extra = ("--rt-priority", str(rt_priority))
    async with daemon(ips, "wxai", extra, stop_timeout_s=3.0) as d:
        lab = await LabClient("127.0.0.1", d.lab_port).connect()
        workers = [_worker(ip, WARMUP_S + seconds) for ip in ips]
        try:
            for proc in workers:
                assert await _line(proc, CONFIGURE_S) == "ready"
            await asyncio.sleep(WARMUP_S)
            start = await lab.status(reset_timing=True)
            t0 = time.monotonic()
            await asyncio.sleep(seconds)
            end = await lab.status(reset_timing=True)
            window = time.monotonic() - t0
            results = [json.loads(await _line(p, seconds + CONFIGURE_S)) for p in workers]
        finally:
            for proc in workers:
                if proc.poll() is None:
                    proc.kill()
                proc.wait(5.0)
            with contextlib.suppress(Exception):
                await lab.close()
    said = "".join(proc.stderr.read() for proc in workers if proc.stderr is not None)
    timing = end["timing"]
    inputs = sum(
        b["datagrams"]["in"] - a["datagrams"]["in"]
        for a, b in zip(start["arms"], end["arms"], strict=True)
    )
    got = end.get("rt_priority", 0)
    scheduler = f"SCHED_FIFO {got}" if got else "normal scheduler"
    return {
        "name": f"{ARMS} vendor drivers without sleeps, {label} ({scheduler})",
        "kind": "vendor_drivers",
        "rt_priority_asked": rt_priority,
        "rt_priority": got,
        "window_s": window,
        "p99_ms": timing.get("lateness_ms_p99"),
        "max_ms": timing.get("lateness_ms_max"),
        "missed": int(timing["missed"]),
        "ticks": int(timing["ticks"]),
        "calls_per_driver_s": [r["calls"] / (WARMUP_S + seconds) for r in results],
        "datagrams_in_per_s": inputs / window,
        "failures": sum(r["failures"] for r in results),
        "lost_warnings": said.count("messages were lost"),
        "retransmissions": said.count("Retransmission attempt"),
        "errors": [r["error"] for r in results if r["error"]],
        "arm_errors": [a["error_state"] for a in end["arms"] if a["error_state"] != "none"],
        "others_cpu_cores": host.others_cores(),
    }


async def _measure(opts: Options) -> list[Row]:
    base = await baseline_phase(BARE_NO_WORK, opts.seconds)
    rows = [await _phase(opts.seconds, asked, label) for asked, label in PHASES]
    for row in rows:
        row["baseline_p99_ms"] = base["p99_ms"]
        row["p99_ratio"] = ratio(row["p99_ms"], base["p99_ms"])
        row["met"] = bool(
            row["p99_ratio"] is not None
            and row["p99_ratio"] <= TARGET_RATIO
            and row["failures"] == 0
            and not row["arm_errors"]
        )
    return [base, *rows]


def render(rows: list[Row], opts: Options, machine: dict[str, Any]) -> str:
    base, *phases = rows
    width = max(len(r["name"]) for r in rows) + 1
    lines = [
        f"{'phase':<{width}} {'p99 ms':>8} {'max ms':>8} {'missed':>7}",
        f"{BARE_NO_WORK:<{width}} {fmt(base['p99_ms'])} {fmt(base['max_ms'])} {base['missed']:>7}",
    ]
    for row in phases:
        lines.append(
            f"{row['name']:<{width}} {fmt(row['p99_ms'])} {fmt(row['max_ms'])} {row['missed']:>7}"
        )
    for row in phases:
        rates = ", ".join(f"{r:.0f}" for r in row["calls_per_driver_s"])
        verdict = "met" if row["met"] else "NOT met"
        lines.append(
            f"{row['name']}: p99 {fmt(row['p99_ratio'], '.2f', 0)}x the bare loop's (target ≤ "
            f"{TARGET_RATIO:g}x, every call succeeding: {verdict}); calls/s per driver {rates}; "
            f"failed calls {row['failures']}; arm errors {row['arm_errors'] or 'none'}; "
            f"{row['datagrams_in_per_s']:.0f} datagrams/s in, {row['missed']} of "
            f"{row['ticks'] + row['missed']} ticks missed (the bare loop {base['missed']}); "
            f"the drivers warned of lost replies {row['lost_warnings']} times and retransmitted "
            f"{row['retransmissions']} times"
        )
    if not phases[0]["rt_priority"]:
        lines.append(
            "(SCHED_FIFO was refused here: no root, CAP_SYS_NICE or RLIMIT_RTPRIO, so both "
            "daemons ran under the normal scheduler)"
        )
    lines.append(
        "the drivers spin both cores: under the normal scheduler the daemon gets what is left; "
        "under SCHED_FIFO its loop preempts them, as a controller's own processor would"
    )
    return "\n".join(lines)


@register("vendor_drivers", render=render)
def run(opts: Options) -> list[Row]:
    return asyncio.run(_measure(opts))
