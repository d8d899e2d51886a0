"""`latency`: the round trip the host loop sees, and what it costs the lesson's gains.

A fixed-rate probe polls the controller (`0x01`, output only: nothing is commanded, so it is
safe against a real arm in any mode) and times every reply. In realtime the RTT is wall clock,
from the driver's send and receive timestamps; in virtual time nothing takes time unless the
lab delays it, so the probe advances the emulator's clock in small steps and takes the
virtual time at which each reply arrived. Either way replies are paired with polls in order,
as the driver pairs them (the wire protocol carries no sequence number; with loss, a reply can
be paired with a lost poll's send time, so lossy RTTs are upper bounds).

What the figure implies: a delay τ costs 360·f·τ degrees of phase at frequency f (the lesson's
Bode arithmetic, at the Bryson loop's ~2 Hz crossover), and a gain set tolerates any delay
below its critical delay — so the measured τ picks the most aggressive of the lesson's gain
sets that is still safe. τ is the p99 RTT, not the mean: the loop must survive its common
worst case, and the lesson's own latency budget is a p99.
"""

from __future__ import annotations

import contextlib
import itertools
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..control import bryson, delay_phase_deg
from ..driver import ArmDriver, ConnectionLost, Reception
from ..lab import LabClient
from ..loop import Trace, fixed_rate
from .checks import Check, as_dicts
from .lesson import LESSON_TOLERANCES, bryson_design, lqr_design
from .session import Session
from .sweep import LESSON_R

HISTOGRAM_BINS = 12
BAR_WIDTH = 40


@dataclass(frozen=True)
class LatencySettings:
    seconds: float = 10.0
    rate_hz: float = 100.0
    resolution_ms: float = 1.0
    """Virtual clock only: the step the probe advances time by while replies are in flight."""
    grace_s: float = 1.0
    """How long to wait for the last replies after the last poll, before counting them lost."""


@dataclass
class Probe:
    """What a run of polls gave: one RTT per reply, and the loop's own view per tick."""

    sent: int = 0
    received: int = 0
    rtt_s: list[float] | None = None
    trace: Trace | None = None


def _tick(trace: Trace, k: int, period: float, newest: Reception | None, late: float) -> None:
    trace.t.append(k * period)
    if newest is None:
        zeros = np.zeros(7)
        trace.q.append(zeros)
        trace.qd.append(zeros)
    else:
        trace.q.append(np.array([j.position for j in newest.output.joints]))
        trace.qd.append(np.array([j.velocity for j in newest.output.joints]))
    trace.reference.append(np.zeros(7))
    trace.command.append(np.zeros(7))
    rtt = newest.rtt_s if newest is not None else None
    trace.rtt_ms.append(np.nan if rtt is None else rtt * 1e3)
    trace.lateness_ms.append(late * 1e3)


Tick = Callable[[int], None]


def _nothing(k: int) -> None:
    pass


async def probe_realtime(
    driver: ArmDriver, settings: LatencySettings, ticks: int, on_tick: Tick = _nothing
) -> Probe:
    """Poll on a timerfd; the driver stamps sends and receptions with the monotonic clock."""
    period = 1.0 / settings.rate_hz
    trace = Trace(settings.rate_hz)
    driver.drain()
    sent0, received0 = driver.stats.sent, driver.stats.received
    replies: list[Reception] = []
    newest: Reception | None = None
    async with contextlib.aclosing(fixed_rate(period, ticks)) as clock:
        async for k, late, missed in clock:
            trace.deadline_misses += missed
            arrived = driver.drain()
            replies += arrived
            newest = arrived[-1] if arrived else newest
            driver.poll()
            _tick(trace, k, period, newest, late)
            on_tick(k)
    deadline = time.monotonic() + settings.grace_s
    while driver.stats.received - received0 < driver.stats.sent - sent0:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            break
        with contextlib.suppress(ConnectionLost):
            await driver.wait_output(remaining)
    replies += driver.drain()
    return Probe(
        driver.stats.sent - sent0,
        driver.stats.received - received0,
        [r.rtt_s for r in replies if r.rtt_s is not None],
        trace,
    )


async def probe_virtual(
    driver: ArmDriver,
    lab: LabClient,
    settings: LatencySettings,
    ticks: int,
    on_tick: Tick = _nothing,
) -> Probe:
    """Poll once per host period in lockstep; a reply's RTT is the virtual time it took."""
    period = 1.0 / settings.rate_hz
    step = settings.resolution_ms / 1e3
    substeps = max(1, round(period / step))
    step = period / substeps
    trace = Trace(settings.rate_hz)
    driver.drain()
    now = float((await lab.advance(0.0, expect_inputs=driver.stats.sent))["now_s"])
    driver.drain()
    sent0, received0 = driver.stats.sent, driver.stats.received
    in_flight: deque[float] = deque()
    rtts: list[float] = []
    newest: Reception | None = None

    def collect(at: float) -> None:
        nonlocal newest
        for reception in driver.drain():
            rtt = at - in_flight.popleft() if in_flight else None
            if rtt is not None:
                rtts.append(rtt)
            newest = Reception(reception.output, at, rtt)

    for k in range(ticks):
        driver.poll()
        in_flight.append(now)
        # The barrier first: a reply the daemon sends at once arrives with RTT 0.
        now = float((await lab.advance(0.0, expect_inputs=driver.stats.sent))["now_s"])
        collect(now)
        _tick(trace, k, period, newest, 0.0)
        on_tick(k)
        for _ in range(substeps):
            now = float((await lab.advance(step, expect_inputs=driver.stats.sent))["now_s"])
            collect(now)
    waited = 0.0
    while in_flight and waited < settings.grace_s:
        now = float((await lab.advance(step, expect_inputs=driver.stats.sent))["now_s"])
        collect(now)
        waited += step
    return Probe(driver.stats.sent - sent0, driver.stats.received - received0, rtts, trace)


def histogram(rtt_ms: np.ndarray, bins: int = HISTOGRAM_BINS) -> dict[str, Any]:
    """Counts per RTT bin; a few distinct values (virtual time) get a row each, not bins."""
    values, counts = np.unique(np.round(rtt_ms, 6), return_counts=True)
    if len(values) <= bins:
        return {"values_ms": values.tolist(), "counts": counts.tolist()}
    lo, hi = float(values[0]), float(values[-1])
    if lo > 0 and hi > 10 * float(np.median(rtt_ms)):
        # A long tail (a loaded host): log-spaced bins keep both the bulk and the tail legible.
        edges = np.geomspace(lo, hi, bins + 1)
    else:
        edges = np.linspace(lo, hi, bins + 1)
    binned, edges = np.histogram(rtt_ms, bins=edges)
    return {"edges_ms": edges.tolist(), "counts": binned.tolist()}


def implications(tau_ms: float, rate_hz: float, basis: str) -> dict[str, Any]:
    """Phase lost at the Bryson loop's crossover, and the gain sets that survive τ."""
    bryson_loop = bryson_design(*LESSON_TOLERANCES, rate_hz)
    f_c = bryson_loop.bandwidth_hz
    Q, _ = bryson(LESSON_TOLERANCES[:2], [1.0])
    sets: list[dict[str, Any]] = []
    for r in LESSON_R:
        d = lqr_design(Q, np.array([[r]]), rate_hz)
        crit = d.critical_delay_ms
        sets.append(
            {
                "R": r,
                "K": d.K.ravel().tolist(),
                "critical_delay_ms_analytic": crit,
                "safe": crit is None or crit > tau_ms,
            }
        )
    safe = [s for s in sets if s["safe"]]
    largest = max(safe, key=lambda s: s["K"][0]) if safe else None
    return {
        "tau_ms": tau_ms,
        "tau_basis": basis,
        "crossover_hz": f_c,
        "crossover_basis": "Bryson loop's closed-loop ωn/2π (the lesson's 2 Hz loop)",
        "phase_lost_deg": delay_phase_deg(f_c, tau_ms / 1e3),
        "gain_sets": sets,
        "largest_safe_gain_set": largest,
        "rule": "safe: analytic critical delay > τ",
    }


async def run_latency(
    session: Session,
    settings: LatencySettings,
    on_trace: Callable[[str, Trace], None] | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    ticks = max(1, round(settings.seconds * settings.rate_hz))
    per_second = max(1, round(settings.rate_hz))

    def on_tick(k: int) -> None:
        if progress and k % per_second == 0:
            progress(f"polling: {k // per_second} of {settings.seconds:g} s")

    if session.clock == "virtual":
        assert session.lab is not None  # a virtual clock is the emulator's
        probe = await probe_virtual(session.driver, session.lab, settings, ticks, on_tick)
    else:
        probe = await probe_realtime(session.driver, settings, ticks, on_tick)
    assert probe.trace is not None and probe.rtt_s is not None
    if on_trace:
        on_trace("latency", probe.trace)
    rtt = np.array(probe.rtt_s) * 1e3
    lost = max(0, probe.sent - probe.received)
    result: dict[str, Any] = {
        "experiment": "latency",
        "target": session.target,
        "delay_at": session.delay_at,
        "clock": session.clock,
        "rate_hz": settings.rate_hz,
        "seconds": settings.seconds,
        "rtt_source": (
            "virtual time between a poll and its reply (lab advance steps of "
            f"{settings.resolution_ms:g} ms)"
            if session.clock == "virtual"
            else "wall clock: the driver's send and receive timestamps"
        ),
        "sent": probe.sent,
        "received": probe.received,
        "samples": len(rtt),
        "loss_pct": 100.0 * lost / probe.sent if probe.sent else 0.0,
        "deadline_misses": probe.trace.deadline_misses,
        "lateness_ms_p99": float(np.percentile(probe.trace.lateness_ms, 99)),
        # Nothing to measure without a reply. Not "every poll answered": the lab may be losing
        # or duplicating datagrams on purpose, and the table reports it.
        "checks": as_dicts([Check.at_least("replies received", probe.received, 1)]),
    }
    if len(rtt) == 0:
        result["rtt_ms"] = None
        return result
    result["rtt_ms"] = {
        "mean": float(rtt.mean()),
        "p50": float(np.percentile(rtt, 50)),
        "p99": float(np.percentile(rtt, 99)),
        "max": float(rtt.max()),
        "min": float(rtt.min()),
        "std": float(rtt.std()),
    }
    result["histogram"] = histogram(rtt)
    result["implies"] = implications(result["rtt_ms"]["p99"], settings.rate_hz, "p99")
    return result


def _bar(count: int, most: int) -> str:
    return "█" * max(1 if count else 0, round(BAR_WIDTH * count / most)) if most else ""


def format_table(result: dict[str, Any]) -> str:
    lines = [
        f"latency on the {result.get('target', 'emulator')} ({result['clock']} clock, "
        f"{result['rate_hz']:g} Hz polls "
        f"for {result['seconds']:g} s): {result['sent']} polls, {result['received']} replies, "
        f"loss {result['loss_pct']:.1f} %",
        f"RTT source: {result['rtt_source']}",
    ]
    rtt = result["rtt_ms"]
    if rtt is None:
        lines.append("no replies: nothing to measure")
        return "\n".join(lines)
    lines.append(
        f"RTT ms: mean {rtt['mean']:.3f}  p50 {rtt['p50']:.3f}  p99 {rtt['p99']:.3f}  "
        f"max {rtt['max']:.3f}  ({result['samples']} samples)"
    )
    h = result["histogram"]
    most = max(h["counts"])
    if "values_ms" in h:
        labels = [f"{v:8.3f} ms" + " " * 11 for v in h["values_ms"]]
    else:
        edges = h["edges_ms"]
        labels = [f"{lo:8.3f} – {hi:8.3f} ms" for lo, hi in itertools.pairwise(edges)]
    for label, count in zip(labels, h["counts"], strict=True):
        lines.append(f"  {label}  {_bar(count, most):<{BAR_WIDTH}} {count}")
    imp = result["implies"]
    lines.append(
        f"what it implies (τ = RTT {imp['tau_basis']} = {imp['tau_ms']:.1f} ms: "
        "the loop's worst common delay):"
    )
    lines.append(
        f"  phase lost at the Bryson loop's {imp['crossover_hz']:.1f} Hz crossover: "
        f"360·f·τ = {imp['phase_lost_deg']:.1f}° (a comfortable loop keeps 45–60° of margin)"
    )
    for s in imp["gain_sets"]:
        crit = s["critical_delay_ms_analytic"]
        crit_text = "none" if crit is None else f"{crit:.0f} ms"
        verdict = "safe" if s["safe"] else "unsafe"
        lines.append(
            f"  R = {s['R']:<12.7g} K = ({s['K'][0]:6.1f}, {s['K'][1]:5.1f})  "
            f"critical delay {crit_text:>7}  {verdict}"
        )
    best = imp["largest_safe_gain_set"]
    chosen = (
        "none"
        if best is None
        else f"R = {best['R']:g}, K = ({best['K'][0]:.1f}, {best['K'][1]:.1f})"
    )
    lines.append(f"  largest safe gain set: {chosen}")
    return "\n".join(lines)
