"""Tick timing: how late the emulator's 500 Hz firmware loop wakes, beside a naive baseline.

The daemon paces its loop with a timerfd; the baseline is the loop anyone would write first,
`asyncio.sleep` to each 2 ms deadline, running the same per-tick work (one arm's `process` and
`tick`) in its own process for the same time, so the ratio shows what the timerfd buys. Two
more loops bound the daemon from below: a bare timerfd loop with the same work (what the
daemon's sockets and lab cost on top) and one with no work (what this machine's scheduler and
timers allow at all: on a shared VM, that floor can already miss the targets). All record
through `TickTiming`, so lateness (wake − deadline) and missed ticks mean the same; lateness
stays under about one period, since a wake-up later than that counts the skipped ticks missed.
The per-tick CPU cost of `arm.tick` says how much of the 2 ms budget the physics takes.

Each paced phase also reports the CPU its process used (cores, from utime + stime), and the
bare loop with work the time its ticks took there: on a VM whose vCPU halts between wake-ups,
a wake-up has a cost of its own and the tick after it runs on cold caches, several times
slower than back to back. Those two figures, beside the back-to-back tick, say what a
daemon's CPU is made of.

The daemon has no lab op to reset its timing window, so each phase gets a fresh daemon; its
window then also covers the daemon's first ~0.1 s and, under load, the client's connect.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import time
from typing import Any

import numpy as np

from hostio.ports import free_loopbacks

from . import HostLoad, Options, Row, register
from .procs import cpu_seconds, daemon, die_with_parent

RATE_HZ = 500.0
PERIOD_S = 1.0 / RATE_HZ
BASELINE_IP = "127.0.0.62"
START_TIMEOUT_S = 30.0
CPU_TICKS = 5000
CPU_WARMUP = 500
TARGET_IDLE_P99_MS = 0.2
TARGET_LOADED_P99_MS = 0.5
PLANTS = ("wxai", "double-integrator")


async def idle_load(ip: str, seconds: float) -> dict[str, Any]:
    await asyncio.sleep(seconds)
    return {}


async def host_loop_load(ip: str, seconds: float) -> dict[str, Any]:
    """The lesson's client shape: `HostLoop` at 100 Hz holding the arm where it is."""
    from client.driver import ArmDriver
    from client.loop import HostLoop, Observation
    from protocol.wire import JointInput, Mode, RobotInput

    class Hold:
        """Position mode, commanding the first position seen: the cheapest honest controller."""

        def __init__(self) -> None:
            self.q: np.ndarray | None = None

        def reset(self) -> None:
            self.q = None

        def __call__(self, obs: Observation) -> RobotInput:
            if self.q is None:
                self.q = obs.q.copy()
            return RobotInput(tuple(JointInput.position_command(float(x)) for x in self.q))

    driver = ArmDriver(ip)
    await driver.connect()
    try:
        await driver.set_modes((Mode.POSITION,) * 7)
        steps = round(seconds * 100.0)
        loop = HostLoop(driver, Hold(), rate_hz=100.0)
        t0 = time.monotonic()
        trace = await asyncio.wait_for(loop.run(steps), seconds + 10.0)
        elapsed = time.monotonic() - t0
        rtt = np.array(driver.stats.rtt_s) * 1e3
        return {
            "client_ticks": len(trace),
            "client_deadline_misses": trace.deadline_misses,
            "client_stale_ticks": trace.stale_ticks,
            "client_rate_hz": len(trace) / elapsed,
            **_rtt(rtt),
        }
    finally:
        await driver.close()


async def full_rate_load(ip: str, seconds: float) -> dict[str, Any]:
    """Send a command, wait for its reply, repeat: as fast as the driver and daemon allow."""
    from client.driver import ArmDriver, ConnectionLost
    from protocol.wire import JointInput, Mode, RobotInput

    driver = ArmDriver(ip)
    await driver.connect()
    try:
        await driver.set_modes((Mode.POSITION,) * 7)
        driver.poll()
        first = await driver.wait_output(2.0)
        hold = RobotInput(
            tuple(JointInput.position_command(j.position) for j in first.output.joints)
        )
        driver.drain()
        driver.stats.rtt_s.clear()
        round_trips = timeouts = 0
        cap = int(seconds * 100_000)  # a bound on the count as well as the time
        t0 = time.monotonic()
        end = t0 + seconds
        while round_trips < cap and time.monotonic() < end:
            driver.send(hold)
            try:
                await driver.wait_output(1.0)
                round_trips += 1
            except ConnectionLost:
                timeouts += 1
            if round_trips % 1024 == 0:
                driver.drain()
        elapsed = time.monotonic() - t0
        rtt = np.array(driver.stats.rtt_s) * 1e3
        return {
            "client_round_trips": round_trips,
            "client_timeouts": timeouts,
            "client_rate_hz": round_trips / elapsed,
            **_rtt(rtt),
        }
    finally:
        await driver.close()


def _rtt(rtt_ms: np.ndarray) -> dict[str, float]:
    if rtt_ms.size == 0:
        return {}
    return {
        "client_rtt_ms_p50": float(np.percentile(rtt_ms, 50)),
        "client_rtt_ms_p99": float(np.percentile(rtt_ms, 99)),
    }


LOADS = {"idle": idle_load, "100 Hz client": host_loop_load, "full-rate client": full_rate_load}


async def timerfd_phase(name: str, seconds: float) -> Row:
    """One fresh daemon, one load for `seconds`, then its own account of its tick timing."""
    from client.lab import LabClient

    host = HostLoad()
    async with daemon(free_loopbacks(1), "wxai") as d:
        lab = await LabClient("127.0.0.1", d.lab_port).connect()
        try:
            before = (await lab.status())["timing"]
            cpu0, wall0 = cpu_seconds(d.pid), time.monotonic()
            client = await LOADS[name](d.ips[0], seconds)
            cores = (cpu_seconds(d.pid) - cpu0) / (time.monotonic() - wall0)
            status = await lab.status()
        finally:
            await lab.close()
    timing = status["timing"]
    arm = status["arms"][0]
    return {
        "name": f"timerfd, {name}",
        "kind": "lateness",
        "pacing": "timerfd",
        "load": name,
        **_lateness(timing),
        "missed_in_phase": timing["missed"] - before["missed"],
        "cores": cores,
        "target_p99_ms": TARGET_IDLE_P99_MS if name == "idle" else TARGET_LOADED_P99_MS,
        "arm_error_state": arm["error_state"],
        "others_cpu_cores": host.others_cores(),
        **client,
    }


def _lateness(timing: dict[str, Any]) -> dict[str, Any]:
    return {
        "p50_ms": timing.get("lateness_ms_p50"),
        "p99_ms": timing.get("lateness_ms_p99"),
        "max_ms": timing.get("lateness_ms_max"),
        "missed": timing["missed"],
        "ticks": timing["ticks"],
        "samples": timing.get("samples", 0),
    }


# --- the baselines: the same loop outside the daemon ------------------------------------


def _build_arm(plant: str, ip: str = BASELINE_IP) -> Any:
    from emulator import config
    from emulator.core.assemble import build_arm

    cfg = config.load(["--arm-ip", ip, "--payload-kg", "0", "--plant", plant])
    return build_arm(cfg.arms[0], cfg, 0)


class _Loop:
    """The daemon's tick bookkeeping (`Daemon._on_tick_timer`), whatever paces the wake-ups.

    On a wake-up every due deadline is run (catch-up); lateness is taken against the last of
    them and the others count as missed.
    """

    def __init__(self, arm: Any | None) -> None:
        from hostio.timerfd import TickTiming, monotonic

        self.arm, self.timing, self.clock = arm, TickTiming(), monotonic
        self.t0 = monotonic() + 0.01
        self.index = 0
        self.tick_s: list[float] = []
        """Each tick's wall time, paced as it runs (not back to back)."""

    def wake(self, due: int) -> None:
        wake = self.clock()
        for _ in range(due):
            nominal = self.t0 + self.index * PERIOD_S
            if self.arm is not None:
                start = time.perf_counter()
                self.arm.firmware.publish(nominal)
                self.arm.firmware.tick(nominal)
                self.tick_s.append(time.perf_counter() - start)
            self.index += 1
        self.timing.record(wake - nominal, due - 1)

    def due_by_clock(self) -> int:
        return max(1, int((self.clock() - self.t0) / PERIOD_S) + 1 - self.index)


async def paced_loop(seconds: float, pace: str, arm: Any | None) -> dict[str, Any]:
    """`pace` "sleep": `asyncio.sleep` to each deadline; "timerfd": a periodic timerfd read
    through `loop.add_reader`, as the daemon does, without the daemon's sockets around it."""
    from hostio.timerfd import TimerFd

    loop = _Loop(arm)
    end = loop.t0 + seconds
    cpu0, wall0 = time.process_time(), time.monotonic()

    def summary() -> dict[str, Any]:
        out = loop.timing.summary()
        out["cores"] = (time.process_time() - cpu0) / (time.monotonic() - wall0)
        if loop.tick_s:
            out["paced_tick_us_mean"] = float(np.mean(loop.tick_s) * 1e6)
        return out

    if pace == "sleep":
        while (deadline := loop.t0 + loop.index * PERIOD_S) < end:
            await asyncio.sleep(max(0.0, deadline - loop.clock()))
            loop.wake(loop.due_by_clock())
        return summary()
    timer, done = TimerFd(), asyncio.Event()

    def on_timer() -> None:
        if expirations := timer.expirations():
            loop.wake(expirations)
            if loop.t0 + loop.index * PERIOD_S >= end:
                done.set()

    running = asyncio.get_running_loop()
    timer.arm(loop.t0, PERIOD_S)
    running.add_reader(timer.fd, on_timer)
    try:
        await asyncio.wait_for(done.wait(), seconds + 5.0)
    finally:
        running.remove_reader(timer.fd)
        timer.close()
    return summary()


BARE_SAME_WORK = "bare timerfd loop, same work"
BARE_NO_WORK = "bare timerfd loop, no work"
"""The floor every daemon figure is compared with (here, in `scale` and `vendor_drivers`)."""
BASELINES = {
    # name: (pace, work)
    "asyncio.sleep, idle": ("sleep", "arm"),
    BARE_SAME_WORK: ("timerfd", "arm"),
    BARE_NO_WORK: ("timerfd", "none"),
}


async def baseline_phase(name: str, seconds: float, cpus: set[int] | None = None) -> Row:
    """A baseline in its own process, as the daemon is: no client, same plant, same time
    (`cpus`: pinned there, as a pinned daemon is)."""
    pace, work = BASELINES[name]
    host = HostLoad()
    proc = await asyncio.create_subprocess_exec(
        *(sys.executable, "-m", __name__, "--loop", str(seconds)),
        *("--pace", pace, "--work", work),
        stdin=asyncio.subprocess.DEVNULL,
        stdout=asyncio.subprocess.PIPE,
        preexec_fn=die_with_parent,
    )
    if cpus is not None:
        os.sched_setaffinity(proc.pid, cpus)  # before it has imported anything
    try:
        out, _ = await asyncio.wait_for(proc.communicate(), seconds + START_TIMEOUT_S)
    except asyncio.TimeoutError:
        proc.kill()  # our own child, by its pid
        await proc.wait()
        raise
    if proc.returncode != 0:
        raise RuntimeError(f"baseline {name!r} exited with {proc.returncode}")
    summary = json.loads(out)
    return {
        "name": name,
        "kind": "lateness",
        "pacing": pace,
        "work": work,
        "load": "idle",
        **_lateness(summary),
        "cores": summary["cores"],
        "paced_tick_us_mean": summary.get("paced_tick_us_mean"),
        "others_cpu_cores": host.others_cores(),
    }


# --- CPU cost of one tick --------------------------------------------------------------------


def tick_cpu(plant: str, ticks: int = CPU_TICKS) -> Row:
    """`arm.tick` back to back (no pacing): wall time, and this thread's CPU time beside it.

    Wall time (`perf_counter_ns`) is what the loop's budget sees; on a shared host its tail is
    preemption, which the thread's CPU time (`thread_time_ns`) leaves out.
    """
    arm = _build_arm(plant)
    for k in range(CPU_WARMUP):
        arm.firmware.tick(k * PERIOD_S)
    wall, cpu = np.empty(ticks), np.empty(ticks)
    host = HostLoad()
    for k in range(ticks):
        t = (CPU_WARMUP + k) * PERIOD_S
        c, w = time.thread_time_ns(), time.perf_counter_ns()
        arm.firmware.tick(t)
        wall[k], cpu[k] = time.perf_counter_ns() - w, time.thread_time_ns() - c
    us, cpu_us = wall / 1e3, cpu / 1e3
    return {
        "name": f"arm.tick CPU µs ({plant})",
        "kind": "cpu",
        "plant": plant,
        "n": ticks,
        "mean_us": float(us.mean()),
        "p50_us": float(np.percentile(us, 50)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
        "thread_cpu_mean_us": float(cpu_us.mean()),
        "thread_cpu_p99_us": float(np.percentile(cpu_us, 99)),
        "budget_pct_mean": float(us.mean() / (PERIOD_S * 1e6) * 100),
        "others_cpu_cores": host.others_cores(),
    }


# --- the benchmark -------------------------------------------------------------------------


def _ratio(name: str, num: Row, den: Row) -> Row:
    def r(key: str) -> float | None:
        a, b = num.get(key), den.get(key)
        return a / b if a is not None and b else None

    return {
        "name": name,
        "kind": "ratio",
        "p50": r("p50_ms"),
        "p99": r("p99_ms"),
        "max": r("max_ms"),
    }


def _verdict(row: Row) -> Row:
    target = row.get("target_p99_ms")
    if target is not None and row["p99_ms"] is not None:
        row["meets_target"] = bool(row["p99_ms"] <= target and row["missed"] == 0)
    return row


def render(rows: list[Row], opts: Options, machine: dict[str, Any]) -> str:
    m = machine
    load = " ".join(f"{x:.2f}" for x in m["loadavg_start"])
    lines = [
        f"tick timing, {RATE_HZ:g} Hz, {opts.seconds:g} s per phase "
        f"(machine: {m['cpu_model']}, {m['cpu_count']} CPUs, {m['platform']}, "
        f"Python {m['python']}; load average at start {load})",
        f"{'phase':<37}{'p50 ms':>9}{'p99 ms':>9}{'max ms':>9}{'missed':>8}{'cores':>7}  notes",
    ]

    def ms(x: float | None) -> str:
        return f"{x:9.3f}" if x is not None else f"{'-':>9}"

    for row in rows:
        if row["kind"] == "lateness":
            notes = []
            if "target_p99_ms" in row:
                ok = "met" if row.get("meets_target") else "NOT met"
                notes.append(f"target p99≤{row['target_p99_ms']:g} & 0 missed {ok}")
            if "client_rate_hz" in row:
                notes.append(f"client {row['client_rate_hz']:.0f}/s")
            if "client_rtt_ms_p50" in row:
                notes.append(
                    f"rtt p50 {row['client_rtt_ms_p50']:.3f} p99 {row['client_rtt_ms_p99']:.3f} ms"
                )
            if row.get("others_cpu_cores") is not None:
                notes.append(f"others {row['others_cpu_cores']:.1f} cores")
            if row.get("arm_error_state", "none") != "none":
                notes.append(f"arm error {row['arm_error_state']}")
            cores = row.get("cores")
            lines.append(
                f"{row['name']:<37}{ms(row['p50_ms'])}{ms(row['p99_ms'])}{ms(row['max_ms'])}"
                f"{row['missed']:>8}{f'{cores:7.3f}' if cores is not None else '      -'}"
                f"  {'; '.join(notes)}"
            )
        elif row["kind"] == "ratio":
            cells = "".join(
                f"{row[k]:8.1f}x" if row[k] is not None else f"{'-':>9}"
                for k in ("p50", "p99", "max")
            )
            lines.append(f"{row['name']:<37}{cells}")
        elif row["kind"] == "cpu":
            others = row["others_cpu_cores"]
            lines.append(
                f"{row['name']:<37} mean {row['mean_us']:6.1f}  p50 {row['p50_us']:6.1f}"
                f"  p99 {row['p99_us']:7.1f}  (thread CPU mean {row['thread_cpu_mean_us']:.1f}"
                f" p99 {row['thread_cpu_p99_us']:.1f}"
                + (f"; others {others:.1f} cores)" if others is not None else ")")
            )
    lines.extend(_cpu_parts(rows))
    checked = [r for r in rows if "meets_target" in r]
    met = sum(r["meets_target"] for r in checked)
    lines.append(
        f"targets: p99 ≤ {TARGET_IDLE_P99_MS:g} ms idle, ≤ {TARGET_LOADED_P99_MS:g} ms loaded, "
        f"0 missed ticks — met by {met}/{len(checked)} timerfd phases"
    )
    lines.append(
        f"(each timerfd phase is a fresh daemon, its window from its first tick; "
        f"{m['cpu_count']} CPUs shared by the daemon, the client and any other jobs: "
        f"'others' is the CPU the rest of the host used meanwhile)"
    )
    return "\n".join(lines)


def _cpu_parts(rows: list[Row]) -> list[str]:
    """What an idle daemon's CPU is made of, per 2 ms tick: the wake-up alone (the bare loop
    with no work), the tick as it runs paced (cold) beside back to back, and the rest."""
    by_name = {r["name"]: r for r in rows}
    floor, bare = by_name.get(BARE_NO_WORK), by_name.get(BARE_SAME_WORK)
    idle, warm = by_name.get("timerfd, idle"), by_name.get("arm.tick CPU µs (wxai)")
    if not (floor and bare and idle and warm) or bare.get("paced_tick_us_mean") is None:
        return []
    per_tick = PERIOD_S * 1e6
    wake, daemon = floor["cores"] * per_tick, idle["cores"] * per_tick
    paced, back_to_back = bare["paced_tick_us_mean"], warm["mean_us"]
    rest = daemon - wake - paced
    why = (
        "the shell's transmit and timer, the lab"
        if rest >= 0
        else "below zero: the parts ran one after another on a shared machine, and its speed "
        "moved between them"
    )
    return [
        f"CPU per 2 ms tick (wxai, no client): the idle daemon {daemon:.0f} µs = a wake-up "
        f"{wake:.0f} (the bare loop with no work) + the tick paced {paced:.0f} "
        f"({paced / back_to_back:.1f}× its {back_to_back:.0f} back to back: cold caches after "
        f"the wait) + the rest {rest:.0f} ({why})"
    ]


@register("tick_timing", render=render)
def run(opts: Options) -> list[Row]:
    """CPU cost first, then the baselines, then one daemon per load: one at a time, so that
    nothing of ours competes with what is being measured but the load itself."""
    cpu = [tick_cpu(plant) for plant in PLANTS]

    async def timed() -> list[Row]:
        baselines = [await baseline_phase(name, opts.seconds) for name in BASELINES]
        phases = [_verdict(await timerfd_phase(name, opts.seconds)) for name in LOADS]
        sleep, bare, floor = baselines
        return [
            *phases,
            sleep,
            _ratio("ratio sleep/timerfd daemon (idle)", sleep, phases[0]),
            bare,
            _ratio("ratio sleep/bare timerfd loop", sleep, bare),
            floor,
        ]

    return [*asyncio.run(timed()), *cpu]


def _loop_main() -> None:
    """`python -m bench.tick_timing --loop S --pace P --work W`: one baseline, as JSON."""
    p = argparse.ArgumentParser()
    p.add_argument("--loop", type=float, required=True, metavar="SECONDS")
    p.add_argument("--pace", choices=("sleep", "timerfd"), required=True)
    p.add_argument("--work", choices=("arm", "none"), required=True)
    p.add_argument("--plant", choices=PLANTS, default="wxai")
    args = p.parse_args()
    arm = _build_arm(args.plant) if args.work == "arm" else None
    summary = asyncio.run(paced_loop(min(args.loop, 600.0), args.pace, arm))
    sys.stdout.write(json.dumps(summary) + "\n")


if __name__ == "__main__":
    _loop_main()
