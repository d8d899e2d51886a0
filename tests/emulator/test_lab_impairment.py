"""Impairment through the daemon: what the lab's datagram records say the links did.

Virtual-clock tests run the real sockets in lockstep (see lockstep.py), so delays are exact
and every figure is reproducible from the seed; one realtime test checks that the timerfd
release path applies the configured delay too.
"""

from __future__ import annotations

import itertools
import statistics
from typing import Any

import numpy as np

from client.driver import ArmDriver
from client.lab import LabClient
from harness.inprocess import address, daemon
from protocol.lab import ImpairmentSpec

VIRTUAL = ("--plant", "double-integrator", "--clock", "virtual")


async def send_spaced(driver: ArmDriver, lab: LabClient, n: int, spacing_s: float) -> None:
    """`n` output requests, one every `spacing_s` of virtual time."""
    for _ in range(n):
        driver.poll()
        await lab.advance(spacing_s, expect_inputs=driver.stats.sent)
        driver.drain()


async def send_bursts(driver: ArmDriver, lab: LabClient, n: int, burst: int = 100) -> None:
    """`n` output requests in bursts of `burst` per tick (bounded: the sockets never overflow)."""
    for start in range(0, n, burst):
        for _ in range(min(burst, n - start)):
            driver.poll()
        await lab.advance(0.002, expect_inputs=driver.stats.sent)
        driver.drain()


def by_seq(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return sorted((r for r in records if not r["duplicate"]), key=lambda r: r["seq"])


async def test_uplink_jitter_has_the_configured_mean_bounds_and_order() -> None:
    """Acceptance: 40 ms ± 5 ms uniform on the uplink (set from the CLI), 2000 datagrams."""
    args = ("--uplink-latency-ms", "40", "--uplink-jitter-ms", "5")
    async with (
        daemon(*VIRTUAL, *args, "--uplink-jitter-distribution", "uniform") as d,
        LabClient(*address(d)) as lab,
    ):
        impairment = await lab.get_impairment()
        assert impairment["uplink"]["delay_ms"] == 40.0
        assert impairment["uplink"]["jitter_ms"] == 5.0
        assert impairment["downlink"] == ImpairmentSpec().to_dict()
        await lab.subscribe(1.0, ["datagrams"])
        driver = ArmDriver(d.arms[0].ip)
        await driver.connect()
        try:
            n = 2000
            await send_spaced(driver, lab, n, 0.01)  # 100 Hz, like the lesson's host loop
            await lab.advance(0.1)
            driver.drain()
            replies = driver.stats.received
        finally:
            await driver.close()
        records = by_seq(lab.drain_events("datagram"))
        status = (await lab.status())["arms"][0]

    assert [r["seq"] for r in records] == list(range(1, n + 1))
    delays_ms = np.array([r["delay_s"] for r in records]) * 1e3
    mean = float(delays_ms.mean())
    print(
        f"uplink 40±5 ms uniform: n={n} mean={mean:.3f} ms std={delays_ms.std():.3f} ms "
        f"min={delays_ms.min():.3f} max={delays_ms.max():.3f}"
    )
    assert abs(mean - 40.0) <= 0.5
    assert delays_ms.min() >= 35.0 - 1e-9 and delays_ms.max() <= 45.0 + 1e-9
    # uniform: std = 5/sqrt(3) = 2.89 ms
    assert abs(delays_ms.std() - 5.0 / np.sqrt(3)) < 0.2
    releases = [r["release_s"] for r in records]
    assert releases == sorted(releases), "the uplink is FIFO (no reorder allowed)"
    assert status["uplink"]["delayed"] == n and status["uplink"]["dropped"] == 0
    assert status["datagrams"]["delayed"] == n
    assert replies == n, "every delayed datagram was answered"


async def test_uplink_loss_five_percent_over_twenty_thousand() -> None:
    """Acceptance: 5 % random loss (set live through the lab) on 20 000 datagrams."""
    async with daemon(*VIRTUAL, "--seed", "3") as d, LabClient(*address(d)) as lab:
        await lab.set_impairment(ImpairmentSpec(loss_pct=5.0), "uplink")
        await lab.subscribe(1.0, ["datagrams"])
        driver = ArmDriver(d.arms[0].ip)
        await driver.connect()
        n = 20_000
        try:
            await send_bursts(driver, lab, n)
        finally:
            await driver.close()
        records = by_seq(lab.drain_events("datagram"))
        status = (await lab.status())["arms"][0]

    seqs = [r["seq"] for r in records]
    assert len(set(seqs)) == len(seqs) and seqs[-1] <= n
    lost = n - len(records)
    lost_pct = 100.0 * lost / n
    print(f"uplink loss 5 %: {lost} of {n} lost = {lost_pct:.2f} % (from the records' seq gaps)")
    assert 4.5 <= lost_pct <= 5.5
    assert status["uplink"]["submitted"] == n
    assert status["uplink"]["dropped"] == lost, "the counters agree with the records"
    assert status["datagrams"]["in"] == n
    assert status["datagrams"]["dropped"] == lost
    assert status["firmware"]["inputs"] == 0, "output requests latch no input"


async def test_duplicates_and_bursts_are_visible_in_records_and_counters() -> None:
    async with daemon(*VIRTUAL, "--seed", "5") as d, LabClient(*address(d)) as lab:
        spec = ImpairmentSpec(
            duplicate_pct=20.0, loss_model="gilbert_elliott", ge_p_pct=1.0, ge_r_pct=25.0
        )
        await lab.set_impairment(spec, "uplink")
        await lab.subscribe(1.0, ["datagrams"])
        driver = ArmDriver(d.arms[0].ip)
        await driver.connect()
        n = 10_000
        try:
            await send_bursts(driver, lab, n)
        finally:
            await driver.close()
        records = lab.drain_events("datagram")
        status = (await lab.status())["arms"][0]

    copies = [r for r in records if r["duplicate"]]
    originals = sorted(r["seq"] for r in records if not r["duplicate"])
    assert status["uplink"]["duplicated"] == len(copies)
    assert 0.17 < len(copies) / len(originals) < 0.23
    # Gilbert–Elliott: losses come in runs of mean length 1/r = 4, at p/(p+r) = 3.8 % overall.
    present = np.zeros(n + 1, dtype=bool)
    present[originals] = True
    gaps = np.flatnonzero(~present[1:])
    runs = np.split(gaps, np.flatnonzero(np.diff(gaps) > 1) + 1) if gaps.size else []
    mean_run = statistics.fmean(len(r) for r in runs)
    print(
        f"GE p=1% r=25%: lost {gaps.size / n:.2%} in {len(runs)} bursts of mean {mean_run:.2f}; "
        f"duplicates {len(copies) / len(originals):.2%}"
    )
    assert status["uplink"]["dropped"] == gaps.size
    assert 2.5 < mean_run < 5.5
    assert 0.02 < gaps.size / n < 0.06


async def test_reorder_only_when_allowed() -> None:
    async with daemon(*VIRTUAL) as d, LabClient(*address(d)) as lab:
        await lab.subscribe(1.0, ["datagrams"])
        driver = ArmDriver(d.arms[0].ip)
        await driver.connect()
        orders = {}
        try:
            for reorder in (False, True):
                spec = ImpairmentSpec(delay_ms=20.0, jitter_ms=10.0, reorder=reorder)
                await lab.set_impairment(spec, "uplink")
                await send_spaced(driver, lab, 300, 0.002)
                await lab.advance(0.1)
                records = by_seq(lab.drain_events("datagram"))
                releases = [r["release_s"] for r in records]
                orders[reorder] = sum(b < a for a, b in itertools.pairwise(releases))
        finally:
            await driver.close()
    assert orders[False] == 0
    assert orders[True] > 30, orders


async def test_impairment_changes_live_for_later_datagrams_only() -> None:
    async with daemon(*VIRTUAL, "--latency-ms", "10") as d, LabClient(*address(d)) as lab:
        both = await lab.get_impairment()
        assert both["uplink"]["delay_ms"] == both["downlink"]["delay_ms"] == 10.0
        await lab.subscribe(1.0, ["datagrams"])
        driver = ArmDriver(d.arms[0].ip)
        await driver.connect()
        try:
            driver.poll()
            await lab.advance(0.0, expect_inputs=1)
            reply = await lab.set_impairment({"delay_ms": 30.0}, "uplink")
            assert reply["uplink"]["delay_ms"] == 30.0 and reply["downlink"]["delay_ms"] == 10
            driver.poll()
            await lab.advance(0.1, expect_inputs=2)
            got = driver.drain()
        finally:
            await driver.close()
        first, second = by_seq(lab.drain_events("datagram"))
    assert first["delay_s"] == 0.010 and second["delay_s"] == 0.030
    assert len(got) == 2


async def test_realtime_clock_applies_the_configured_delay() -> None:
    """The realtime path: a timerfd releases each delayed datagram; the client's RTT is the
    two configured delays plus what the loop adds (the same asyncio loop runs both here)."""
    args = ("--plant", "double-integrator", "--latency-ms", "10")
    async with daemon(*args) as d, LabClient(*address(d)) as lab:
        await lab.subscribe(1.0, ["datagrams"])
        driver = ArmDriver(d.arms[0].ip)
        await driver.connect()
        try:
            for _ in range(40):
                driver.poll()
                await driver.wait_output(1.0)
            rtt_ms = np.array(driver.stats.rtt_s) * 1e3
        finally:
            await driver.close()
        records = lab.drain_events("datagram")
        timing = (await lab.status())["timing"]
    delays = {round(r["delay_s"], 9) for r in records}
    print(
        f"realtime 10+10 ms: rtt p50 {np.median(rtt_ms):.3f} ms, max {rtt_ms.max():.3f} ms; "
        f"tick lateness p99 {timing.get('lateness_ms_p99', float('nan')):.3f} ms"
    )
    assert delays == {0.010}
    assert rtt_ms.min() >= 20.0 - 0.01
    assert np.median(rtt_ms) - 20.0 < 2.0  # loose: this loop also runs the client
