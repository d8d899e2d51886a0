"""A fixed-rate host loop: observe, compute, command — at 100 Hz by default.

The same loop runs against the realtime emulator (or a real arm), paced by a timerfd, and
against the emulator's virtual clock in lockstep over the lab channel: per host tick it polls
the output, lets the daemon process that poll (`advance(0)` with the datagram barrier), reads
every output that has arrived, hands the newest to the controller, sends the command, and
advances one host period. Both paths cross the real UDP socket.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncGenerator, Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

from hostio.timerfd import TimerFd
from protocol.wire import ErrorState, RobotInput, RobotOutput

from .driver import ArmDriver, ConnectionLost, Reception
from .lab import LabClient
from .tick_phase import TickGrid, tick_grid

if TYPE_CHECKING:
    from .joint_control import CommandFifo
    from .safety import Guard


@dataclass(frozen=True)
class Observation:
    """What the controller knows at a host tick: the newest output and when it was taken."""

    t_s: float
    """Host time of this tick, from the loop's start."""
    q: np.ndarray
    qd: np.ndarray
    effort: np.ndarray
    error_state: ErrorState
    sample_us: int
    """The controller's timestamp of the sample (its clock, µs)."""


class Controller(Protocol):
    def reset(self) -> None: ...

    def __call__(self, obs: Observation) -> RobotInput: ...


@dataclass
class Trace:
    """Every host tick, as arrays: time, state, reference, command, RTT and timing."""

    rate_hz: float
    t: list[float] = field(default_factory=list)
    q: list[np.ndarray] = field(default_factory=list)
    qd: list[np.ndarray] = field(default_factory=list)
    reference: list[np.ndarray] = field(default_factory=list)
    command: list[np.ndarray] = field(default_factory=list)
    rtt_ms: list[float] = field(default_factory=list)
    lateness_ms: list[float] = field(default_factory=list)
    deadline_misses: int = 0
    stale_ticks: int = 0
    error_state: ErrorState = ErrorState.NONE
    stopped: str | None = None
    """Why the safety envelope stopped the run (None: it ran its course)."""
    phase_locked: bool = False
    """Realtime: the host's ticks were put just after the controller's (`tick_phase`)."""

    def __post_init__(self) -> None:
        for watch in list(_trace_watchers):
            watch(self)

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "t": np.array(self.t),
            "q": np.array(self.q),
            "qd": np.array(self.qd),
            "reference": np.array(self.reference),
            "command": np.array(self.command),
            "rtt_ms": np.array(self.rtt_ms),
            "lateness_ms": np.array(self.lateness_ms),
        }

    def __len__(self) -> int:
        return len(self.t)

    def extend(self, trace: Trace, offset_s: float) -> None:
        """Append a later segment's ticks, its times shifted by `offset_s` (one clock)."""
        self.t.extend(t + offset_s for t in trace.t)
        for key in ("q", "qd", "reference", "command", "rtt_ms", "lateness_ms"):
            getattr(self, key).extend(getattr(trace, key))
        self.deadline_misses += trace.deadline_misses
        self.stale_ticks += trace.stale_ticks


_trace_watchers: list[Callable[[Trace], None]] = []


def watch_traces(watch: Callable[[Trace], None]) -> Callable[[], None]:
    """Call `watch(trace)` as each new Trace is made (in the maker's thread, so it must be
    cheap); returns the function that stops it. A trace sink streams runs while they fill."""
    _trace_watchers.append(watch)
    return lambda: _trace_watchers.remove(watch)


def _observation(t_s: float, output: RobotOutput) -> Observation:
    j = output.joints
    return Observation(
        t_s,
        np.array([x.position for x in j]),
        np.array([x.velocity for x in j]),
        np.array([x.effort for x in j]),
        output.error_state,
        output.timestamp_us,
    )


def _command_vector(cmd: RobotInput) -> np.ndarray:
    return np.array([j.values[0] for j in cmd.joints])


async def fixed_rate(
    period_s: float, count: int, start_in_s: float = 0.02, *, start_at: float | None = None
) -> AsyncGenerator[tuple[int, float, int], None]:
    """Host ticks k = 0 … count−1 on absolute deadlines t0 + k·period, paced by a timerfd.

    t0 is `start_at` (monotonic) if given, else `start_in_s` from now. Yields (k, lateness_s,
    missed): a late wake-up skips the deadlines it slept through (k jumps past them, and
    `missed` counts them) rather than running them back to back.
    """
    loop = asyncio.get_running_loop()
    timer = TimerFd()
    woke = asyncio.Event()
    loop.add_reader(timer.fd, woke.set)
    t0 = time.monotonic() + start_in_s if start_at is None else start_at
    timer.arm(t0, period_s)
    try:
        k = 0
        while k < count:
            await woke.wait()
            woke.clear()
            expirations = timer.expirations()
            if expirations == 0:
                continue
            missed = expirations - 1
            k += missed
            yield k, time.monotonic() - (t0 + k * period_s), missed
            k += 1
    finally:
        loop.remove_reader(timer.fd)
        timer.close()


PHASE_PROBES = 32
"""Polls that date the controller's ticks, at least, and until they have seen four of its
ticks: back to back on loopback one lands within a tenth of a millisecond after a tick."""
PHASE_ROUNDS = 2
"""Rounds of probes before a run gives up on the phase (see `HostLoop._probe_grid`)."""
PHASE_LOSSES = 3
"""Unanswered probes a round tolerates (a late reply only ever dates a tick later: the
estimate keeps the earliest)."""
PHASE_LEAD_S = 0.7e-3
"""Where a host tick's poll lands in the controller's 2 ms period. After its tick the
controller needs a moment to publish the new sample (its own wake-up lateness: this VM's p99 is
0.1–0.6 ms); the command, sent once the poll's reply is in (a round trip and the controller's
computation later, 0.2–0.4 ms here), must arrive before the next tick, with the rest of the
period left for the host's own lateness."""


@dataclass
class HostLoop:
    driver: ArmDriver
    controller: Controller
    rate_hz: float = 100.0
    lab: LabClient | None = None
    """Given: lockstep with the emulator's virtual clock. None: realtime."""
    reference: Callable[[float], np.ndarray] | None = None
    """Optional reference signal recorded beside the state (the controller owns its use)."""
    on_tick: Callable[[int, Trace], None] | None = None
    stop_on_error: bool = True
    max_stale_s: float = 0.5
    """No new output for this long: the controller is gone (ConnectionLost, trace attached)."""
    fifo: CommandFifo | None = None
    """Host-side command delay: each command leaves `fifo.ticks` host ticks after it was made."""
    guard: Guard | None = None
    """The safety envelope, checked on every observation before the controller runs."""
    phase_lock: TickGrid | None = field(default=None, init=False)
    """The controller's tick grid the last realtime run started on (None: any phase)."""
    _stale_run: int = field(default=0, init=False, repr=False)

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    async def run(self, steps: int) -> Trace:
        self.controller.reset()
        self._stale_run = 0
        trace = Trace(self.rate_hz)
        if self.lab is not None:
            await self._run_virtual(steps, trace)
        else:
            await self._run_realtime(steps, trace)
        return trace

    def _record(
        self,
        trace: Trace,
        k: int,
        obs: Observation,
        cmd: RobotInput,
        rtt: float | None,
        late: float,
    ) -> None:
        trace.t.append(obs.t_s)
        trace.q.append(obs.q)
        trace.qd.append(obs.qd)
        trace.reference.append(self.reference(obs.t_s) if self.reference else np.zeros_like(obs.q))
        trace.command.append(_command_vector(cmd))
        trace.rtt_ms.append(np.nan if rtt is None else rtt * 1e3)
        trace.lateness_ms.append(late * 1e3)
        if self.on_tick is not None:
            self.on_tick(k, trace)

    @staticmethod
    def _newest(receptions: list[Reception]) -> Reception | None:
        """The last to arrive: the host's freshest view (the link keeps datagrams in order)."""
        return receptions[-1] if receptions else None

    async def _prime(self) -> Reception:
        """Forget outputs of earlier runs and wait for a first one (a delayed path needs time)."""
        driver = self.driver
        driver.drain()
        driver.forget_in_flight()
        for _ in range(1000):
            driver.poll()  # again each period: one lost poll must not stall the start
            if self.lab is not None:
                await self.lab.advance(0.0, expect_inputs=driver.stats.sent)
            else:
                with contextlib.suppress(ConnectionLost):
                    await driver.wait_output(self.period_s)
            newest = self._newest(driver.drain())
            if newest is not None:
                return newest
            if self.lab is not None:
                await self.lab.advance(self.period_s, expect_inputs=driver.stats.sent)
        raise ConnectionLost(f"no output from {driver.host} within 1000 host periods")

    def _step(
        self, k: int, trace: Trace, arrived: list[Reception], last: Reception | None, late: float
    ) -> Reception | None:
        """One host tick on the newest output: command, record. None: stop (error state)."""
        newest = self._newest(arrived) or last
        if newest is None:
            raise RuntimeError("no output from the controller yet")
        if newest is last:
            trace.stale_ticks += 1
            self._stale_run += 1
            if self._stale_run * self.period_s > self.max_stale_s:
                lost = ConnectionLost(
                    f"no output from {self.driver.host} for {self._stale_run} host ticks "
                    f"(from tick {k - self._stale_run + 1})"
                )
                lost.trace = trace  # type: ignore[attr-defined]  # what was recorded stays
                raise lost
        else:
            self._stale_run = 0
        obs = _observation(k * self.period_s, newest.output)
        if self.guard is not None:
            ref = self.reference(obs.t_s) if self.reference else np.zeros_like(obs.q)
            reason = self.guard.check(obs.q, obs.qd, ref)
            if reason is not None:
                trace.stopped = reason  # no command this tick: the caller holds the arm
                return None
        cmd = self.controller(obs)
        self.driver.send(cmd if self.fifo is None else self.fifo(cmd))
        self._record(trace, k, obs, cmd, newest.rtt_s, late)
        if obs.error_state != ErrorState.NONE:
            trace.error_state = obs.error_state
            if self.stop_on_error:
                return None
        return newest

    async def _run_virtual(self, steps: int, trace: Trace) -> None:
        assert self.lab is not None
        driver = self.driver
        last: Reception | None = await self._prime()
        for k in range(steps):
            driver.poll()
            await self.lab.advance(0.0, expect_inputs=driver.stats.sent)
            last = self._step(k, trace, driver.drain(), last, 0.0)
            if last is None:
                return
            await self.lab.advance(self.period_s, expect_inputs=driver.stats.sent)

    async def _first_deadline(self) -> float:
        """When the first realtime tick is due, on the monotonic clock (after priming): 20 ms
        from now, moved to `PHASE_LEAD_S` after one of the controller's ticks when its grid
        can be seen and the host's period is a whole number of its periods (`tick_phase`)."""
        self.phase_lock = None
        grid = await self._probe_grid()
        start = time.monotonic() + 0.02
        if grid is None:
            return start
        ratio = self.period_s / grid.period_s
        if abs(ratio - round(ratio)) > 1e-3:
            return start  # the phase would drift through the run: no point in setting it
        self.phase_lock = grid
        return grid.next_at(start, PHASE_LEAD_S)

    async def _probe_grid(self) -> TickGrid | None:
        """The controller's tick grid, from a round of probes or, when a stall of the host or
        the link spoiled the first, from a second: one bad moment must not leave a whole run
        unlocked. A controller without a grid costs the second round only."""
        for _ in range(PHASE_ROUNDS):
            grid = tick_grid(await self._probe())
            if grid is not None:
                return grid
        return None

    async def _probe(self) -> list[tuple[float, int]]:
        """Polls back to back, each answered before the next: their send times and stamps. A
        poll unanswered within a host period is given up on; after `PHASE_LOSSES` of them the
        link is too lossy or slow to date anything by."""
        driver = self.driver
        probes: list[tuple[float, int]] = []
        lost = 0
        while len(probes) < PHASE_PROBES or len({stamp for _, stamp in probes}) < 4:
            if len(probes) >= 8 * PHASE_PROBES:
                break  # a fast link and a slow controller: what there is will do, or not
            driver.poll()
            try:
                got = await driver.wait_output(self.period_s)
            except ConnectionLost:
                lost += 1
                if lost > PHASE_LOSSES:
                    break  # a lossy or slow link: start at any phase
                continue
            if got.rtt_s is not None:
                probes.append((got.received_s - got.rtt_s, got.output.timestamp_us))
        driver.drain()
        return probes

    async def _run_realtime(self, steps: int, trace: Trace) -> None:
        driver = self.driver
        last: Reception | None = await self._prime()
        ticks = fixed_rate(self.period_s, steps, start_at=await self._first_deadline())
        trace.phase_locked = self.phase_lock is not None
        async with contextlib.aclosing(ticks):
            async for k, late, missed in ticks:
                trace.deadline_misses += missed
                arrived = driver.drain()  # outputs since the last tick still count
                driver.poll()
                with contextlib.suppress(ConnectionLost):
                    # The poll's own reply if the path is short; else the newest that came.
                    await driver.wait_output(0.4 * self.period_s)
                last = self._step(k, trace, arrived + driver.drain(), last, late)
                if last is None:
                    return
