"""The impairment model against netem's definitions, on virtual time with fixed seeds."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import ndtri

from emulator.core.impairment import T_MAX, T_MIN, ImpairedLink, Scheduled
from protocol.lab import DISTRIBUTIONS, ImpairmentSpec

PERIOD = 0.002  # the driver's 500 Hz


def link(seed: int = 1, /, **spec: Any) -> ImpairedLink[int]:
    return ImpairedLink(ImpairmentSpec(**spec), np.random.default_rng(seed))


def run(lnk: ImpairedLink[int], n: int, period: float = PERIOD) -> list[Scheduled[int]]:
    """Submit n packets every `period` and collect what leaves, in leaving order."""
    out: list[Scheduled[int]] = []
    for i in range(n):
        now = i * period
        lnk.submit(i, now)
        out += lnk.due(now)
    out += lnk.due(math.inf)
    return out


def delays_ms(items: list[Scheduled[int]]) -> np.ndarray:
    return np.array([s.delay_s for s in sorted(items, key=lambda s: s.packet)]) * 1000.0


def bursts(lost: np.ndarray) -> np.ndarray:
    """Lengths of the runs of consecutive losses."""
    edges = np.diff(np.concatenate(([0], lost.astype(int), [0])))
    return np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)


def lag1(x: np.ndarray) -> float:
    return float(np.corrcoef(x[:-1], x[1:])[0, 1])


# --- delay and jitter ----------------------------------------------------------------------


def test_uniform_jitter_reordering_link_has_the_drawn_delays() -> None:
    out = run(link(delay_ms=40.0, jitter_ms=5.0, reorder=True), 20_000)
    d = delays_ms(out)
    assert abs(d.mean() - 40.0) < 0.2
    assert d.min() >= 35.0 and d.max() <= 45.0
    assert abs(d.std() - 5.0 / math.sqrt(3.0)) < 0.1
    order = [s.packet for s in out]
    assert order != sorted(order), "jitter larger than the spacing must reorder"
    assert [s.release_s for s in out] == sorted(s.release_s for s in out)


def test_uniform_jitter_fifo_link_keeps_order_and_bounds() -> None:
    out = run(link(delay_ms=40.0, jitter_ms=5.0), 20_000)
    assert [s.packet for s in out] == list(range(20_000))
    d = delays_ms(out)
    assert d.min() >= 35.0 and d.max() <= 45.0 + 1e-9
    # Waiting behind earlier packets only ever adds delay.
    assert d.mean() > 40.0


def test_normal_jitter_has_the_given_std() -> None:
    out = run(link(delay_ms=40.0, jitter_ms=5.0, distribution="normal", reorder=True), 20_000)
    d = delays_ms(out)
    assert abs(d.mean() - 40.0) < 0.2
    assert abs(d.std() - 5.0) < 0.15


def _table_moments(distribution: str) -> tuple[float, float]:
    """Mean and std of netem's table t, by the midpoint rule over its quantile function."""
    q = (np.arange(2_000_000) + 0.5) / 2_000_000
    pareto = np.minimum(4.0 / 3.0 * ((1.0 - q) ** (-1.0 / 3.0) - 1.5), T_MAX)
    t = pareto
    if distribution == "paretonormal":
        t = np.clip(0.25 * np.clip(ndtri(q), T_MIN, T_MAX) + 0.75 * pareto, T_MIN, T_MAX)
    return float(t.mean()), float(t.std())


@pytest.mark.parametrize("distribution", ["pareto", "paretonormal"])
def test_pareto_tables_follow_netem(distribution: str) -> None:
    delay, jitter = 100.0, 10.0
    spec = {"delay_ms": delay, "jitter_ms": jitter, "distribution": distribution}
    d = delays_ms(run(link(**spec, reorder=True), 50_000))
    mean_t, std_t = _table_moments(distribution)
    assert abs(d.mean() - (delay + jitter * mean_t)) < 0.15
    assert abs(d.std() - jitter * std_t) < 0.03 * jitter * std_t
    assert abs(d.mean() - delay) < 0.05 * jitter, "mean ≈ delay"
    skew = float(np.mean((d - d.mean()) ** 3) / d.std() ** 3)
    assert skew > 0.5, "heavy right tail"
    assert d.max() <= delay + jitter * T_MAX + 1e-9
    if distribution == "pareto":
        assert d.min() >= delay - jitter * 2.0 / 3.0 - 1e-9
        assert abs(mean_t + 0.033) < 0.001 and abs(std_t - 0.821) < 0.001  # closed form


def test_delay_never_before_now() -> None:
    out = run(link(delay_ms=1.0, jitter_ms=20.0, distribution="normal", reorder=True), 5_000)
    d = delays_ms(out)
    assert d.min() == 0.0 and (d >= 0.0).all()


def test_correlation_ties_delays_and_keeps_the_mean() -> None:
    rho = 0.75
    d = delays_ms(
        run(link(delay_ms=40.0, jitter_ms=5.0, correlation_pct=75.0, reorder=True), 20_000)
    )
    free = delays_ms(run(link(delay_ms=40.0, jitter_ms=5.0, reorder=True), 20_000))
    assert lag1(d) > 0.6
    assert abs(lag1(free)) < 0.05
    assert abs(d.mean() - 40.0) < 0.2
    expected_std = 5.0 / math.sqrt(3.0) * math.sqrt((1.0 - rho) / (1.0 + rho))
    assert abs(d.std() - expected_std) < 0.1 * expected_std
    assert d.min() >= 35.0 and d.max() <= 45.0


# --- loss and duplication ------------------------------------------------------------------


def test_random_loss_rate() -> None:
    lnk = link(loss_pct=5.0)
    out = run(lnk, 20_000)
    assert abs(lnk.counters.dropped / 20_000 - 0.05) < 0.005
    assert len(out) == 20_000 - lnk.counters.dropped
    lost = np.ones(20_000, bool)
    lost[[s.packet for s in out]] = False
    assert bursts(lost).mean() < 1.2, "independent losses are rarely adjacent"


@pytest.mark.parametrize(
    ("p", "r", "h", "k"),
    [(1.0, 25.0, 100.0, 0.0), (2.0, 10.0, 50.0, 1.0)],
)
def test_gilbert_elliott_loss_is_bursty_at_the_stationary_rate(
    p: float, r: float, h: float, k: float
) -> None:
    n = 200_000
    lnk = link(
        loss_model="gilbert_elliott", ge_p_pct=p, ge_r_pct=r, ge_loss_bad_pct=h, ge_loss_good_pct=k
    )
    lost = np.array([not lnk.submit(i, i * PERIOD) for i in range(n)])
    stationary = (p * h + r * k) / (p + r) / 100.0
    assert abs(lost.mean() - stationary) < 0.1 * stationary
    if k == 0.0 and h == 100.0:
        assert abs(bursts(lost).mean() - 100.0 / r) < 0.1 * 100.0 / r
    else:
        assert bursts(lost).mean() > 1.5
    assert lnk.counters.dropped == lost.sum()


def test_gilbert_elliott_without_transitions_loses_nothing() -> None:
    lnk = link(loss_model="gilbert_elliott", loss_pct=50.0, ge_p_pct=0.0, ge_loss_bad_pct=100.0)
    assert len(run(lnk, 1_000)) == 1_000


def test_duplicate_rate_and_flags() -> None:
    lnk = link(duplicate_pct=10.0, delay_ms=5.0, jitter_ms=1.0)
    out = run(lnk, 20_000)
    c = lnk.counters
    assert abs(c.duplicated / 20_000 - 0.10) < 0.01
    assert len(out) == c.delivered == 20_000 + c.duplicated
    assert sum(s.duplicate for s in out) == c.duplicated
    assert c.delayed == len(out)


# --- the queue -----------------------------------------------------------------------------


def test_clean_link_passes_through_without_drawing() -> None:
    rng = np.random.default_rng(3)
    before = rng.bit_generator.state
    lnk: ImpairedLink[str] = ImpairedLink(ImpairmentSpec(), rng)
    for i in range(100):
        now = 1.0 + i * PERIOD
        (item,) = lnk.submit("x", now)
        assert item.release_s == now and not item.duplicate
        assert lnk.next_release() == now
        assert lnk.due(now) == [item]
    assert rng.bit_generator.state == before
    assert lnk.counters.as_dict() == {
        "submitted": 100,
        "dropped": 0,
        "duplicated": 0,
        "delayed": 0,
        "delivered": 100,
    }


def test_due_respects_release_times() -> None:
    lnk = link(delay_ms=10.0)
    lnk.submit(1, 0.0)
    lnk.submit(2, 0.001)
    assert lnk.pending() == 2 and lnk.next_release() == pytest.approx(0.010)
    assert lnk.due(0.0099) == []
    assert [s.packet for s in lnk.due(0.0105)] == [1]
    assert [s.packet for s in lnk.due(1.0)] == [2]
    assert lnk.next_release() is None and lnk.pending() == 0


def test_ties_leave_in_submission_order() -> None:
    lnk = link(reorder=True)
    for i in range(10):
        lnk.submit(i, 0.5)
    assert [s.packet for s in lnk.due(0.5)] == list(range(10))


def test_set_spec_keeps_in_flight_release_times() -> None:
    for reorder in (False, True):
        lnk = link(delay_ms=100.0, reorder=reorder)
        first = [lnk.submit(i, i * PERIOD)[0] for i in range(5)]
        lnk.spec = ImpairmentSpec(delay_ms=10.0, reorder=reorder)
        later = lnk.submit(5, 0.010)[0]
        out = lnk.due(math.inf)
        assert [s.release_s for s in out if s.packet < 5] == [s.release_s for s in first]
        assert [s.release_s for s in first] == pytest.approx([0.1 + i * PERIOD for i in range(5)])
        if reorder:
            assert later.release_s == pytest.approx(0.020) and out[0].packet == 5
        else:  # behind the slow packets still in flight
            assert later.release_s == first[-1].release_s and out[-1].packet == 5


def test_clear_drops_in_flight_and_resets_fifo_bound() -> None:
    lnk = link(delay_ms=50.0)
    for i in range(5):
        lnk.submit(i, 0.0)
    lnk.clear()
    assert lnk.pending() == 0 and lnk.counters.dropped == 5
    lnk.spec = ImpairmentSpec()
    assert lnk.submit(9, 0.001)[0].release_s == 0.001


def test_same_seed_same_schedule() -> None:
    spec = {
        "delay_ms": 20.0,
        "jitter_ms": 8.0,
        "distribution": "paretonormal",
        "correlation_pct": 30.0,
        "loss_model": "gilbert_elliott",
        "ge_p_pct": 3.0,
        "ge_r_pct": 30.0,
        "ge_loss_bad_pct": 80.0,
        "ge_loss_good_pct": 1.0,
        "duplicate_pct": 5.0,
        "reorder": True,
    }

    def trace(seed: int) -> list[tuple[int, float, float, bool]]:
        return [
            (s.packet, s.sent_s, s.release_s, s.duplicate) for s in run(link(seed, **spec), 3000)
        ]

    assert trace(7) == trace(7)
    assert trace(7) != trace(8)


def test_rejects_unknown_distribution() -> None:
    with pytest.raises(ValueError, match="distribution"):
        link(distribution="exponential")


# --- properties ----------------------------------------------------------------------------

pct = st.floats(0.0, 100.0)
specs = st.builds(
    ImpairmentSpec,
    delay_ms=st.floats(0.0, 50.0),
    jitter_ms=st.floats(0.0, 50.0),
    distribution=st.sampled_from(DISTRIBUTIONS),
    correlation_pct=pct,
    loss_pct=pct,
    loss_model=st.sampled_from(["random", "gilbert_elliott"]),
    ge_p_pct=pct,
    ge_r_pct=pct,
    ge_loss_bad_pct=pct,
    ge_loss_good_pct=pct,
    duplicate_pct=pct,
    reorder=st.booleans(),
)
steps = st.lists(
    st.tuples(st.floats(0.0, 0.02), st.booleans()), min_size=1, max_size=200
)  # (time advance, whether to collect)


@settings(max_examples=300, deadline=None)
@given(spec=specs, steps=steps, seed=st.integers(0, 2**32 - 1))
def test_link_properties(spec: ImpairmentSpec, steps: list[tuple[float, bool]], seed: int) -> None:
    lnk: ImpairedLink[int] = ImpairedLink(spec, np.random.default_rng(seed))
    now = 0.0
    out: list[Scheduled[int]] = []

    def collect(at: float) -> None:
        got = lnk.due(at)
        assert all(s.release_s <= at for s in got)
        assert all(s.release_s >= s.sent_s for s in got)
        out.extend(got)

    for i, (dt, drain) in enumerate(steps):
        now += dt
        for s in lnk.submit(i, now):
            assert s.sent_s == now and s.release_s >= now
        if drain:
            collect(now)
        c = lnk.counters
        assert c.delivered + c.dropped + lnk.pending() == c.submitted + c.duplicated
    collect(math.inf)
    c = lnk.counters
    assert lnk.pending() == 0 and c.delivered == len(out)
    assert c.delivered + c.dropped == c.submitted + c.duplicated
    releases = [s.release_s for s in out]
    assert releases == sorted(releases)
    if not spec.reorder:
        assert [s.packet for s in out] == sorted(s.packet for s in out)
