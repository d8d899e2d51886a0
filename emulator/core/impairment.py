"""One direction of a network path, impaired in user space in tc-netem's vocabulary.

The emulator's own datagrams go through an `ImpairedLink` instead of a kernel qdisc, so a lab
can bend one arm's path without root, per direction, live, and reproducibly. Like the
firmware it is a pure state machine: the I/O shell calls `submit(packet, now)` when a
datagram enters the link and `due(now)` to collect what leaves; time is an argument and every
random draw comes from the `numpy.random.Generator` it is given (same seed and calls ⇒ same
schedule).

What is modelled, and where it departs from netem (`sch_netem.c`, iproute2's tables):

* Delay and jitter: ``delay + jitter·t`` with ``t`` a standardized draw of `distribution`
  (netem's ``tabledist``), never earlier than ``now``. uniform: t ∈ [-1, 1]. normal: N(0, 1).
  pareto: netem's table, t = 4/3·(U^(-1/3) - 1.5), a Pareto of shape 3 shifted to mean 0, so
  delays reach from delay - 2/3·jitter up a heavy right tail. paretonormal: netem's table,
  0.25·normal + 0.75·pareto *of the same quantile* (a sum of quantile functions, not a
  mixture). Every table is clipped to its int16 range, t ∈ [-4, 32767/8192], as netem's is;
  that clip makes pareto's mean delay - 0.033·jitter and its std 0.82·jitter.
* Correlation: netem's ``get_crandom`` rule, next = (1-ρ)·fresh + ρ·last, applied to the
  standardized value t rather than to the uniform that indexes the table, so the mean delay
  is preserved for every distribution (netem's version biases pareto). As in netem the
  spread shrinks, by sqrt((1-ρ)/(1+ρ)) for a uniform or normal t.
* Order: with ``reorder=False`` (a cable, the default) the link is FIFO, release = max(drawn,
  latest release so far), which raises the mean delay when jitter exceeds the packet spacing.
  With ``reorder=True`` packets leave in release-time order, so jitter reorders them (netem's
  tfifo behaviour).
* Loss ``random``: independent, probability loss_pct; correlation_pct does not apply to loss
  (netem's loss correlation distorts the loss rate; use Gilbert-Elliott for bursts).
* Loss ``gilbert_elliott``: netem's ``loss gemodel p r 1-h 1-k`` chain, stepped once per
  packet: the loss is decided by the state the packet found, then the chain moves.
  ge_p_pct = p (good→bad), ge_r_pct = r (bad→good), ge_loss_bad_pct = the *loss* probability in the
  bad state (netem's 1-h), ge_loss_good_pct = the loss probability in the good state (netem's 1-k).
  Stationary loss = (p·h' + r·k') / (p + r) with h', k' those loss probabilities; when only
  the bad state loses, bursts last 1/r packets on average. `loss_pct` is ignored here.
* Duplicate: a surviving packet is copied with probability duplicate_pct; the copy takes its
  own delay draw but no loss draw (netem sends the clone back through the qdisc instead).

A spec with nothing to do takes a fast path that draws no random numbers.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import asdict, dataclass
from statistics import NormalDist
from typing import Generic, TypeVar

import numpy as np

from protocol.lab import DISTRIBUTIONS, LOSS_MODELS, ImpairmentSpec

T = TypeVar("T")

T_MIN = -32768 / 8192
T_MAX = 32767 / 8192
"""netem's distribution tables are int16 scaled by NETEM_DIST_SCALE = 8192."""

_BLOCK = 256
"""Random numbers drawn per refill: scalar Generator calls cost more than the packet logic."""


def standard_draws(distribution: str, rng: np.random.Generator, n: int) -> np.ndarray:
    """`n` standardized jitter values t of `distribution`; a delay is ``delay + jitter·t``."""
    if distribution == "uniform":
        return rng.uniform(-1.0, 1.0, n)
    if distribution == "normal":
        return np.clip(rng.standard_normal(n), T_MIN, T_MAX)
    q = rng.random(n)
    pareto = np.minimum(4.0 / 3.0 * ((1.0 - q) ** (-1.0 / 3.0) - 1.5), T_MAX)
    if distribution == "pareto":
        return pareto
    if distribution == "paretonormal":
        inv = NormalDist().inv_cdf
        normal = np.array([inv(x) for x in np.clip(q, 1e-12, 1.0 - 1e-12)])
        return np.clip(0.25 * np.clip(normal, T_MIN, T_MAX) + 0.75 * pareto, T_MIN, T_MAX)
    raise ValueError(f"distribution: {distribution!r} is not one of {', '.join(DISTRIBUTIONS)}")


@dataclass(frozen=True, slots=True)
class Scheduled(Generic[T]):
    """A packet's passage through the link, as telemetry shows it."""

    packet: T
    sent_s: float
    """When it entered the link."""
    release_s: float
    """When it leaves."""
    duplicate: bool
    """True for the extra copy made by `duplicate_pct`."""

    @property
    def delay_s(self) -> float:
        return self.release_s - self.sent_s


@dataclass
class LinkCounters:
    """What the link did, so every impairment is visible in telemetry.

    `dropped` counts losses and packets discarded in flight by `clear`; `delayed` counts
    scheduled copies whose release is after their submission. In any state,
    ``delivered + dropped + pending == submitted + duplicated``.
    """

    submitted: int = 0
    dropped: int = 0
    duplicated: int = 0
    delayed: int = 0
    delivered: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)

    def passed_through(self) -> None:
        """A packet an idle, clean link would have released at once (it was not queued)."""
        self.submitted += 1
        self.delivered += 1


class ImpairedLink(Generic[T]):
    """A seeded, clock-free model of one direction of a path; see the module docstring."""

    def __init__(self, spec: ImpairmentSpec, rng: np.random.Generator) -> None:
        self._rng = rng
        self.counters = LinkCounters()
        self._queue: list[tuple[float, int, Scheduled[T]]] = []
        self._seq = 0
        self._horizon = -math.inf  # latest release scheduled: the FIFO bound
        self._uniforms: list[float] = []
        self._ts: list[float] = []
        self._last_t: float | None = None
        self._ge_bad = False
        self._spec = ImpairmentSpec()
        self.set_spec(spec)

    @property
    def spec(self) -> ImpairmentSpec:
        return self._spec

    @spec.setter
    def spec(self, spec: ImpairmentSpec) -> None:
        self.set_spec(spec)

    def set_spec(self, spec: ImpairmentSpec) -> None:
        """Impair packets submitted from now on; those in flight keep their release time."""
        if spec.distribution not in DISTRIBUTIONS:
            raise ValueError(f"distribution: {spec.distribution!r} is not one of {DISTRIBUTIONS}")
        if spec.loss_model not in LOSS_MODELS:
            raise ValueError(f"loss_model: {spec.loss_model!r} is not one of {LOSS_MODELS}")
        if spec.distribution != self._spec.distribution:
            self._ts.clear()
        self._spec = spec
        self._delay = spec.delay_ms / 1000.0
        self._jitter = spec.jitter_ms / 1000.0
        self._rho = spec.correlation_pct / 100.0
        self._loss = spec.loss_pct / 100.0
        self._ge = spec.loss_model == "gilbert_elliott"
        self._ge_p = spec.ge_p_pct / 100.0
        self._ge_r = spec.ge_r_pct / 100.0
        self._ge_h = spec.ge_loss_bad_pct / 100.0
        self._ge_k = spec.ge_loss_good_pct / 100.0
        self._dup = spec.duplicate_pct / 100.0
        self._reorder = spec.reorder
        self._refresh()

    def _refresh(self) -> None:
        ge_on = self._ge_bad or self._ge_p > 0 or self._ge_k > 0
        loss_on = ge_on if self._ge else self._loss > 0
        self._clean = not (self._delay or self._jitter or self._dup or loss_on)

    def submit(self, packet: T, now: float) -> list[Scheduled[T]]:
        """Enter `packet` at `now`: [] if lost, else its passage (two if duplicated)."""
        counters = self.counters
        counters.submitted += 1
        if self._clean:
            release = now if self._reorder or now >= self._horizon else self._horizon
            if release > now:
                counters.delayed += 1
            elif now > self._horizon:
                self._horizon = now
            item = Scheduled(packet, now, release, False)
            heapq.heappush(self._queue, (release, self._seq, item))
            self._seq += 1
            return [item]
        if self._lost():
            counters.dropped += 1
            return []
        out = [self._schedule(packet, now, False)]
        if self._dup and self._uniform() < self._dup:
            counters.duplicated += 1
            out.append(self._schedule(packet, now, True))
        return out

    def due(self, now: float) -> list[Scheduled[T]]:
        """Every packet whose release is at or before `now`, in release then submission order."""
        queue = self._queue
        out: list[Scheduled[T]] = []
        while queue and queue[0][0] <= now:
            out.append(heapq.heappop(queue)[2])
        self.counters.delivered += len(out)
        return out

    @property
    def idle(self) -> bool:
        """Clean, with nothing in flight: `submit` then `due` would hand a packet straight on."""
        return self._clean and not self._queue

    @property
    def horizon(self) -> float:
        """The latest release scheduled so far (-inf after `clear`)."""
        return self._horizon

    def next_release(self) -> float | None:
        return self._queue[0][0] if self._queue else None

    def pending(self) -> int:
        return len(self._queue)

    def clear(self) -> None:
        """Reset the path: discard what is in flight (counted as dropped) and the loss state."""
        self.counters.dropped += len(self._queue)
        self._queue.clear()
        self._horizon = -math.inf
        self._last_t = None
        self._ge_bad = False
        self._refresh()

    # --- draws ---------------------------------------------------------------------------

    def _uniform(self) -> float:
        if not self._uniforms:
            self._uniforms = self._rng.random(_BLOCK).tolist()
        return self._uniforms.pop()

    def _draw_t(self) -> float:
        if not self._ts:
            self._ts = standard_draws(self._spec.distribution, self._rng, _BLOCK).tolist()
        t = self._ts.pop()
        if self._rho and self._last_t is not None:
            t = (1.0 - self._rho) * t + self._rho * self._last_t
        self._last_t = t
        return t

    def _lost(self) -> bool:
        if not self._ge:
            return bool(self._loss) and self._uniform() < self._loss
        if self._ge_bad:
            lost = bool(self._ge_h) and self._uniform() < self._ge_h
            if self._uniform() < self._ge_r:
                self._ge_bad = False
                self._refresh()
        else:
            lost = bool(self._ge_k) and self._uniform() < self._ge_k
            if self._ge_p and self._uniform() < self._ge_p:
                self._ge_bad = True
        return lost

    def _schedule(self, packet: T, now: float, duplicate: bool) -> Scheduled[T]:
        delay = self._delay + self._jitter * self._draw_t() if self._jitter else self._delay
        release = now + delay if delay > 0 else now
        if release < self._horizon and not self._reorder:
            release = self._horizon
        if release > self._horizon:
            self._horizon = release
        if release > now:
            self.counters.delayed += 1
        item = Scheduled(packet, now, release, duplicate)
        heapq.heappush(self._queue, (release, self._seq, item))
        self._seq += 1
        return item
