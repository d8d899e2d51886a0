"""Impairment fidelity: the delay and loss a lab configures, against what a client measures.

One realtime daemon (one wxai arm) that answers at once (`--reply-delay-us 0`: the controller's
own answer time is a constant that every phase's error would carry, and this bench measures the
links); the lab sets the *uplink* impairment (host → controller)
live between phases, so the configured delay is the whole of the extra round trip; one phase
sets both directions and expects twice the delay. Per phase a client sends position commands
at 100 Hz (the lesson's host rate) without waiting for replies (`ArmDriver.send`) and stamps
each send and each reply (monotonic); replies are matched by output id (see `Session`).

The lab's `datagrams` subscription reports the delay the link drew for each uplink datagram
(after its FIFO bound), so each round trip is compared with its own draw:
error = RTT − drawn delay (both directions: − configured delay). The 0 ms phase's error is the
plain round trip (the base); "excess" is a phase's mean error less the base's. With jitter the
pace is below 1/(2·jitter), so the FIFO bound never lifts a draw and the measured RTT − base
must reproduce the configured distribution (mean and standard deviation; delays clipped at 0
as netem clips them).

The datagram records also carry when each datagram reached the daemon (`sent_s`, the
daemon's CLOCK_MONOTONIC, which is this process's too), so the error splits into "up" (host →
daemon: the client's send and the daemon's wake-up) and "dn" (the release time → the reply
at the host: the daemon's release timer or tick, its processing, the client's wake-up).

The daemon delivers a delayed datagram from a release timerfd armed at its release time, not at
the next 2 ms firmware tick; if it did quantise, the error would spread uniformly over the
tick (mean ≈ 1 ms, p99 ≈ 2 ms), which the error columns would show.

Loss: uplink `loss_pct` 1 % and 5 %, 8000 datagrams each (3000 with --quick) in batches of
32 (a batch at a time in flight), measured loss = 1 − replies/sent at the client, beside the
link's own count of what it dropped and any datagram lost outside the link (before the
daemon's socket, or after it); ± is the 95 % binomial interval of the measured rate (8000
datagrams: ± 0.48 % at 5 %).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hostio.ports import free_loopbacks

from . import HostLoad, Options, Row, register
from .procs import connect_holding, daemon, dist, fmt

DELAYS_MS = (0.0, 10.0, 40.0, 100.0)
JITTERS_MS = (0.0, 5.0)
LOSSES_PCT = (1.0, 5.0)
BOTH = (40.0, 0.0)
"""One phase with the delay on both directions (expects twice the configured delay)."""
FAST_HZ = 100.0
"""The lesson's host rate; with jitter the pace is lower still (below 1/(2·jitter))."""
TAIL_S = 0.3
TARGET_MEAN_MS = 0.1
TARGET_P99_MS = 0.5
TARGET_LOSS_PCT = 0.5
LOSS_BATCH = 32
QUIET_S = 0.003
BATCH_TIMEOUT_S = 0.5


def configured_moments(delay_ms: float, jitter_ms: float) -> tuple[float, float]:
    """Mean and std (ms) of netem's uniform delay, delay + jitter·U(−1, 1), clipped at 0."""
    if jitter_ms == 0:
        return delay_ms, 0.0
    t = np.linspace(-1.0, 1.0, 200_001)
    x = np.maximum(0.0, delay_ms + jitter_ms * t)
    return float(x.mean()), float(x.std())


class Session:
    """Every datagram of the delay phases by its number m (0, 1, … from a reference poll): its
    send time, its reply's arrival and the delay the link drew for it.

    A reply is found by its output id (the firmware numbers its replies, one per datagram
    while nothing is lost: id = id_ref + m), a draw by the link's sequence number (one per
    datagram entering the uplink: seq = seq_ref + m), so a reply that comes after its block
    ended, on an overloaded host, is still matched with its own send.
    """

    def __init__(self, lab: Any, driver: Any, hold: Any) -> None:
        self.lab, self.driver, self.hold = lab, driver, hold
        self.sent: list[float] = []
        self.replies: dict[int, float] = {}
        self.drawn: dict[int, float] = {}
        self.arrived: dict[int, float] = {}
        """When the datagram reached the daemon (its clock: the same CLOCK_MONOTONIC)."""
        self.id_ref = self.seq_ref = 0

    async def start(self) -> None:
        """The reference: a poll sent when nothing else is in flight."""
        from client.driver import ConnectionLost

        self.driver.drain()
        self.lab.drain_events()
        self.seq_ref = (await self.lab.status(arm=0))["arms"][0]["uplink"]["submitted"] + 1
        self.sent.append(time.monotonic())
        self.driver.poll()
        for _ in range(10):
            with contextlib.suppress(ConnectionLost):
                self.id_ref = (await self.driver.wait_output(1.0)).output.output_id
                return
        raise RuntimeError("no reply to the reference poll")

    def send(self) -> int:
        m = len(self.sent)
        self.sent.append(time.monotonic())
        self.driver.send(self.hold)
        return m

    def collect(self) -> None:
        for reception in self.driver.drain():
            self.replies.setdefault(reception.output.output_id - self.id_ref, reception.received_s)
        for event in self.lab.drain_events("datagram"):
            if not event.get("duplicate"):
                m = int(event["seq"]) - self.seq_ref
                self.drawn[m] = float(event["delay_s"])
                self.arrived[m] = float(event["sent_s"])


@dataclass
class Phase:
    """One configured delay: the datagrams sent for it, over every round."""

    delay: float
    jitter: float
    direction: str
    numbers: list[int] = field(default_factory=list)

    @property
    def rate_hz(self) -> float:
        return FAST_HZ if self.jitter == 0 else min(FAST_HZ, 1e3 / (2.1 * self.jitter))

    async def block(self, session: Session, seconds: float) -> None:
        """Set this phase's impairment, send at its pace for `seconds`, wait for the tail."""
        lab = session.lab
        await lab.set_impairment({}, "both")
        await lab.set_impairment({"delay_ms": self.delay, "jitter_ms": self.jitter}, self.direction)
        period = 1.0 / self.rate_hz
        t0 = time.monotonic()
        k = 0
        while k < int(self.rate_hz * seconds) + 1 and time.monotonic() - t0 < seconds:
            self.numbers.append(session.send())
            k += 1
            await asyncio.sleep(max(0.0, t0 + k * period - time.monotonic()))
            session.collect()
        await asyncio.sleep(2 * (self.delay + 4 * self.jitter) / 1e3 + TAIL_S)
        session.collect()

    def row(self, session: Session) -> Row:
        both = self.direction == "both"
        rtt, expected, up, down = [], [], [], []
        for m in self.numbers:
            if m in session.replies and (both or m in session.drawn):
                rtt.append(session.replies[m] - session.sent[m])
                expected.append(2 * self.delay / 1e3 if both else session.drawn[m])
            if m in session.replies and m in session.arrived:
                # host → daemon, and the daemon's release → host (less a downlink delay)
                up.append(session.arrived[m] - session.sent[m])
                release = session.arrived[m] + session.drawn[m]
                down.append(session.replies[m] - release - (self.delay / 1e3 if both else 0.0))
        rtt_ms, drawn_ms = np.array(rtt) * 1e3, np.array(expected) * 1e3
        mean, std = configured_moments(self.delay, self.jitter)
        return {
            "name": f"{self.delay:g} ms ± {self.jitter:g} ms" + (" (both ways)" if both else ""),
            "kind": "delay",
            "delay_ms": self.delay,
            "jitter_ms": self.jitter,
            "direction": self.direction,
            "rate_hz": self.rate_hz,
            "sent": len(self.numbers),
            "received": sum(m in session.replies for m in self.numbers),
            "unmatched": len(self.numbers) - rtt_ms.size,
            **dist(rtt_ms - drawn_ms, "err_ms_"),
            "up_ms_p50": float(np.percentile(up, 50) * 1e3) if up else None,
            "up_ms_p99": float(np.percentile(up, 99) * 1e3) if up else None,
            "down_ms_p50": float(np.percentile(down, 50) * 1e3) if down else None,
            "down_ms_p99": float(np.percentile(down, 99) * 1e3) if down else None,
            "rtt_ms_mean": float(rtt_ms.mean()) if rtt_ms.size else None,
            "rtt_ms_std": float(rtt_ms.std()) if rtt_ms.size else None,
            "configured_mean_ms": 2 * mean if both else mean,
            "configured_std_ms": std,
            "drawn_mean_ms": float(drawn_ms.mean()) if drawn_ms.size else None,
        }


async def _loss_phase(lab: Any, driver: Any, hold: Any, loss: float, count: int) -> Row:
    """`count` datagrams in batches of LOSS_BATCH, each waited for (all its replies but the few
    the link may have dropped, then QUIET_S without another; BATCH_TIMEOUT_S at most), so about
    a batch is in flight at a time: no socket buffer overflows when the host stalls the daemon
    or this loop, which would be loss the link did not make."""
    await lab.set_impairment({"loss_pct": loss}, "uplink")
    driver.drain()
    before = (await lab.status(arm=0))["arms"][0]
    received = sent = 0
    deadline = time.monotonic() + max(30.0, count / 200.0)
    # Replies to wait for per batch: all but what the link may drop (99.9 % binomial bound).
    batch_losses = int(LOSS_BATCH * loss / 100 + 3.1 * math.sqrt(LOSS_BATCH * loss / 100)) + 1
    while sent < count and time.monotonic() < deadline:
        batch = min(LOSS_BATCH, count - sent)
        for _ in range(batch):
            driver.send(hold)
        sent += batch
        got_batch = 0
        now = time.monotonic()
        quiet_until, give_up = math.inf, now + BATCH_TIMEOUT_S
        while (now := time.monotonic()) < give_up and now < quiet_until:
            await asyncio.sleep(0.001)
            if got := len(driver.drain()):
                received += got
                got_batch += got
                if got_batch >= batch - batch_losses:
                    quiet_until = time.monotonic() + QUIET_S
    await asyncio.sleep(TAIL_S)
    received += len(driver.drain())
    after = (await lab.status(arm=0))["arms"][0]
    measured = 100.0 * (1.0 - received / sent)
    up0, up1 = before["uplink"], after["uplink"]
    submitted = up1["submitted"] - up0["submitted"]
    dropped = up1["dropped"] - up0["dropped"]
    reached = after["datagrams"]["in"] - before["datagrams"]["in"]
    left = after["datagrams"]["out"] - before["datagrams"]["out"]
    half = 196.0 * math.sqrt(max(measured, 1e-9) / 100 * (1 - measured / 100) / sent)
    return {
        "name": f"loss {loss:g} %",
        "kind": "loss",
        "configured_pct": loss,
        "sent": sent,
        "received": received,
        "measured_pct": measured,
        "ci95_pct": half,
        "link_dropped_pct": 100.0 * dropped / submitted if submitted else None,
        "lost_before_daemon": sent - reached,
        "lost_after_daemon": left - received,
        "error_pct": measured - loss,
        "meets_target": bool(abs(measured - loss) <= TARGET_LOSS_PCT),
    }


async def _measure(opts: Options) -> list[Row]:
    from client.lab import LabClient

    rounds = 3 if opts.quick else 5
    block_s = max(1.5, opts.seconds / 5.0) / rounds
    loss_count = 3000 if opts.quick else 8000
    (ip,) = free_loopbacks(1)
    phases = [Phase(d, j, "uplink") for j in JITTERS_MS for d in DELAYS_MS]
    phases.append(Phase(*BOTH, "both"))
    rows: list[Row] = []
    async with daemon([ip], "wxai", ("--reply-delay-us", "0")) as d:
        lab = await LabClient("127.0.0.1", d.lab_port).connect()
        driver, hold = await connect_holding(ip)
        try:
            await lab.subscribe(1.0, ["datagrams"], arm=0)
            session = Session(lab, driver, hold)
            await session.start()
            for r in range(rounds):
                # each round every phase, in an order rotated round by round
                for phase in phases[r % len(phases) :] + phases[: r % len(phases)]:
                    await phase.block(session, block_s)
            rows += [phase.row(session) for phase in phases]
            await lab.set_impairment({}, "both")
            for loss in LOSSES_PCT:
                rows.append(await _loss_phase(lab, driver, hold, loss, loss_count))
            await lab.set_impairment({}, "both")
            status = (await lab.status(arm=0))["arms"][0]
        finally:
            await driver.close()
            await lab.close()
    base = next(r for r in rows if r["kind"] == "delay" and r["delay_ms"] == r["jitter_ms"] == 0)
    for row in rows:
        if row["kind"] != "delay" or not row.get("err_ms_n"):
            continue
        row["excess_ms_mean"] = row["err_ms_mean"] - base["err_ms_mean"]
        row["excess_ms_p99"] = row["err_ms_p99"] - base["err_ms_p99"]
        row["measured_mean_ms"] = row["rtt_ms_mean"] - base["rtt_ms_mean"]
        row["meets_target"] = bool(
            abs(row["excess_ms_mean"]) <= TARGET_MEAN_MS and row["err_ms_p99"] <= TARGET_P99_MS
        )
    rows.append({"name": "arm", "kind": "info", "error_state": status["error_state"]})
    return rows


def render(rows: list[Row], opts: Options, machine: dict[str, Any]) -> str:
    lines = [
        "impairment fidelity, ms (uplink delay set live through the lab; err = RTT − the delay "
        "the link drew for that datagram; excess = mean err − the 0 ms phase's; delay = mean "
        "RTT − the 0 ms phase's, std = the RTT's, each beside its configured value; up = host → "
        "daemon, dn = the daemon's release → host)",
        f"{'configured':<25}{'n':>6}{'err mean':>9}{'err p50':>9}{'err p99':>9}{'err max':>9}"
        f"{'excess':>8}{'delay':>8}{'(cfg)':>8}{'std':>7}{'(cfg)':>7}{'up p50':>8}{'dn p50':>8}"
        "  target",
    ]
    for row in rows:
        if row["kind"] == "delay":
            if not row.get("err_ms_n"):
                lines.append(f"{row['name']:<25} no replies")
                continue
            ok = "met" if row.get("meets_target") else "NOT met"
            lines.append(
                f"{row['name']:<25}{row['err_ms_n']:>6}{row['err_ms_mean']:9.3f}"
                f"{row['err_ms_p50']:9.3f}{row['err_ms_p99']:9.3f}{row['err_ms_max']:9.3f}"
                f"{row['excess_ms_mean']:8.3f}{row['measured_mean_ms']:8.2f}"
                f"{row['configured_mean_ms']:8.2f}{row['rtt_ms_std']:7.2f}"
                f"{row['configured_std_ms']:7.2f}{fmt(row['up_ms_p50'], '8.3f')}"
                f"{fmt(row['down_ms_p50'], '8.3f')}  {ok}"
                + (f" ({row['unmatched']} unmatched)" if row["unmatched"] else "")
            )
    lines.append(
        f"{'configured loss':<25}{'sent':>6}{'measured':>10}{'± 95 %':>8}{'link':>8}"
        f"{'outside':>9}  target"
    )
    for row in rows:
        if row["kind"] == "loss":
            ok = "met" if row["meets_target"] else "NOT met"
            lines.append(
                f"{row['name']:<25}{row['sent']:>6}{row['measured_pct']:9.2f}%"
                f"{row['ci95_pct']:7.2f}%{fmt(row['link_dropped_pct'], '7.2f', 7)}%"
                f"{row['lost_before_daemon'] + row['lost_after_daemon']:>9}  {ok}"
            )
    info = next((r for r in rows if r["kind"] == "info"), {})
    lines.append(
        f"targets: |excess mean| ≤ {TARGET_MEAN_MS:g} ms and err p99 ≤ {TARGET_P99_MS:g} ms "
        f"(the error includes the base round trip); loss within ± {TARGET_LOSS_PCT:g} %"
        + (
            f"; arm error state {info['error_state']}"
            if info.get("error_state", "none") != "none"
            else ""
        )
    )
    others = next((r for r in rows if r["kind"] == "host"), None)
    if others and others.get("others_cpu_cores") is not None:
        lines.append(
            f"(the rest of the host used {others['others_cpu_cores']:.1f} cores meanwhile)"
        )
    return "\n".join(lines)


@register("impairment", render=render)
def run(opts: Options) -> list[Row]:
    host = HostLoad()
    rows = asyncio.run(_measure(opts))
    rows.append({"name": "host", "kind": "host", "others_cpu_cores": host.others_cores()})
    return rows
