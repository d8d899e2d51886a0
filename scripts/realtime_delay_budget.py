"""Where the realtime loop's delay goes: the uplink delay the lab sets, plus what the host adds.

    .venv/bin/python -m emulator --plant double-integrator --arm-ip 127.0.0.9 --lab-port 50409
    .venv/bin/python scripts/realtime_delay_budget.py --host 127.0.0.9 --lab-port 50409 \\
        --R 0.25 --delays 100 110 120

The analytic critical delay (and the virtual clock, which reproduces it) assumes the command
computed from the sample at t_k starts acting at exactly t_k + D. A realtime controller cannot
do that: the sample it publishes at a firmware tick can only shape the input latched at a
later tick, and the host's own poll, reply and computation take time. This script runs the
sweep's step response through the same `HostLoop` and, for every host tick, follows the sample
the controller used to the firmware tick that latched the resulting command:

    effective delay = latch tick − sample time,   extra = effective − D

Sample times come from the outputs' controller timestamps, put on the host's monotonic clock
with the firmware's tick grid (a lab `joints` message carries a tick's nominal time). Each
delay's extra is then fed to a fractional-delay model of the loop (modified z-transform of
the ZOH double integrator) to give the spectral radius the loop really has.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # run from a checkout without installing

from client.control import bryson, double_integrator, spectral_radius  # noqa: E402
from client.driver import ArmDriver, ConnectionLost, Reception  # noqa: E402
from client.experiments.lesson import LESSON_TOLERANCES, lqr_design  # noqa: E402
from client.experiments.metrics import diverged  # noqa: E402
from client.experiments.session import Session  # noqa: E402
from client.joint_control import JointStateFeedback  # noqa: E402
from client.lab import LabClient  # noqa: E402
from client.loop import HostLoop, Observation  # noqa: E402
from hostio.timerfd import TimerFd  # noqa: E402
from protocol.lab import ImpairmentSpec  # noqa: E402
from protocol.wire import Mode, RobotInput  # noqa: E402


@dataclass
class Tap:
    """A controller that records when it ran and which sample it saw; a driver send tap."""

    inner: JointStateFeedback
    driver: ArmDriver
    used: list[tuple[float, int, float]] = field(default_factory=list)
    """(monotonic time of the call, sample timestamp µs, the reception's arrival time)."""
    sent: list[float] = field(default_factory=list)

    def reset(self) -> None:
        self.inner.reset()
        self.used.clear()
        self.sent.clear()

    def __call__(self, obs: Observation) -> RobotInput:
        latest = self.driver.latest
        arrived = latest.received_s if latest is not None else math.nan
        self.used.append((time.monotonic(), obs.sample_us, arrived))
        return self.inner(obs)


async def grid_phase(driver: ArmDriver, firmware_period: float, polls: int = 10) -> float:
    """When a poll sent on the host's clock is answered with a sample just published.

    Works from outputs alone (a real arm too). Polls step through one firmware period (a
    timerfd at period·(1 + 1/polls): asyncio's sleeps round to whole milliseconds). A poll
    sent at s is answered one uplink trip later with the newest sample, taken at the last
    tick; so the smallest s − sample time over the train is the send time, on the firmware's
    grid, whose poll arrives just as a tick publishes. Returns one such send time.
    """
    loop = asyncio.get_running_loop()
    timer = TimerFd()
    woke = asyncio.Event()
    loop.add_reader(timer.fd, woke.set)
    driver.drain()
    replies: list[Reception] = []
    sent: list[float] = []
    try:
        timer.arm(time.monotonic() + 0.001, firmware_period * (1 + 1 / polls))
        for _ in range(polls):
            await woke.wait()
            woke.clear()
            timer.expirations()
            sent.append(time.monotonic())
            driver.poll()
        deadline = time.monotonic() + 2.0
        while len(replies) < polls and time.monotonic() < deadline:
            with contextlib.suppress(ConnectionLost):
                await driver.wait_output(max(0.0, deadline - time.monotonic()))
            replies += driver.drain()
    finally:
        loop.remove_reader(timer.fd)
        timer.close()
    offset = min(
        s - r.output.timestamp_us / 1e6 for s, r in zip(sent, replies, strict=False)
    )  # in order: nothing is lost on the way during the train
    return offset + replies[0].output.timestamp_us / 1e6


@dataclass
class PhaseLockedLoop(HostLoop):
    """The proposed `HostLoop._run_realtime` change: host ticks just after firmware ticks.

    `client.loop.HostLoop` with its first deadline chosen (after priming) so each poll
    reaches the controller `margin_s` after a firmware tick: the poll finds a sample
    just published, and the command it leads to arrives well before the next tick latches —
    one firmware tick of extra delay on every host tick, never two.
    """

    firmware_period_s: float = 0.002
    margin_s: float = 0.0001

    async def _first_deadline(self) -> float:
        grid = await grid_phase(self.driver, self.firmware_period_s)
        start = time.monotonic() + 0.02
        period = self.firmware_period_s
        return grid + math.ceil((start - grid) / period) * period + self.margin_s


def fractional_rho(K: np.ndarray, delay_s: float, dt: float) -> float:
    """Spectral radius of u_k = −K x_k reaching the ZOH double integrator `delay_s` late.

    With delay = (d + f)·dt, the command u_{k−d−1} acts for the first f·dt of each period and
    u_{k−d} for the rest: x_{k+1} = A x_k + B1 u_{k−d−1} + B0 u_{k−d}.
    """
    Ac, Bc = double_integrator()
    d = math.floor(delay_s / dt + 1e-9)
    f = delay_s / dt - d

    def integral(t: float) -> np.ndarray:
        m = np.zeros((3, 3))
        m[:2, :2], m[:2, 2:] = Ac, Bc
        return scipy.linalg.expm(m * t)[:2, 2:]

    A = scipy.linalg.expm(Ac * dt)
    B1 = scipy.linalg.expm(Ac * (1 - f) * dt) @ integral(f * dt)
    B0 = integral((1 - f) * dt)
    n = 2 + d + 1  # x, then the commands u_{k−d−1} … u_{k−1}
    M = np.zeros((n, n))
    M[:2, :2] = A
    M[:2, 2:3] += B1
    if d == 0:
        M[:2, :2] -= B0 @ K.reshape(1, -1)
    else:
        M[:2, 3:4] += B0
    for i in range(d):
        M[2 + i, 3 + i] = 1.0
    M[n - 1, :2] = -K.ravel()
    return spectral_radius(M)


async def tick_grid(lab_host: str, lab_port: int, token: str | None) -> float:
    """The nominal time (monotonic) of one firmware tick: every tick is on its 2 ms grid."""
    async with LabClient(lab_host, lab_port, token=token) as lab:
        await lab.subscribe(1.0, ["joints"])
        while (event := await asyncio.wait_for(lab.events.get(), 5.0)).get("type") != "joints":
            pass
        return float(event["t"])


def budget(tap: Tap, grid_t: float, period: float, delay_s: float, dt: float) -> dict[str, Any]:
    """Per-tick delay figures, after the start-up ticks.

    For the first D/dt + 1 ticks no reply to the run's own polls has come back yet, so the
    loop reuses its first sample; the arm is at rest until the first command lands, so that
    sample is still true and those ticks say nothing about the loop's steady delay.
    """
    warmup = math.ceil(delay_s / dt) + 1
    used = np.array(tap.used)[warmup:]
    sent = np.array(tap.sent[: len(tap.used)])[warmup:]
    sample_s = used[:, 1] / 1e6
    # Controller clock → monotonic: the reply that came soonest after its sample carries a
    # sample on the grid point just before its arrival.
    soonest = int(np.argmin(used[:, 2] - sample_s))
    grid_point = grid_t + math.floor((used[soonest, 2] - grid_t) / period) * period
    origin = grid_point - sample_s[soonest]
    sample_t = origin + sample_s
    arrival = sent + delay_s  # the emulator's release timer is precise to ~0.1 ms
    latch = grid_t + np.ceil((arrival - grid_t) / period - 1e-6) * period
    effective = latch - sample_t
    extra_ms = (effective - delay_s) * 1e3
    ticks = np.round(extra_ms / (period * 1e3))  # in firmware ticks
    buckets = {
        "1": int(np.sum(ticks <= 1)),
        "2": int(np.sum(ticks == 2)),
        "3-5": int(np.sum((ticks >= 3) & (ticks <= 5))),
        ">5": int(np.sum(ticks > 5)),
    }
    return {
        "ticks": len(used),
        "extra_ms_mean": float(extra_ms.mean()),
        "extra_ms_p99": float(np.percentile(extra_ms, 99)),
        "extra_firmware_ticks": buckets,
        "sample_age_at_use_ms_p50": float(np.percentile((used[:, 0] - sample_t) * 1e3, 50)),
        "compute_to_send_ms_p50": float(np.percentile((sent - used[:, 0]) * 1e3, 50)),
    }


async def main_async(args: argparse.Namespace) -> None:
    dt = 1.0 / args.rate_hz
    firmware_period = 1.0 / args.firmware_hz
    session = await Session.open(
        args.host, args.lab_host, args.lab_port, "realtime", args.rate_hz, args.lab_token
    )
    driver = session.driver
    plain_send = driver.send
    grid_t = await tick_grid(args.lab_host, args.lab_port, args.lab_token)
    which = "phase-locked loop (proposed)" if args.phase_lock else "client.loop.HostLoop"
    print(f"R = {args.R:g} on {args.host}, {which}")
    print("D: the lab's uplink delay; extra = latch tick − sample time − D")
    print(
        f"{'D':>6}  {'extra mean':>10}  {'p99':>6}  {'extra in fw ticks: count':<28}  "
        f"{'age p50':>7}  {'ρ at D':>7}  {'ρ at D+extra':>12}  {'misses':>6}  result"
    )
    Q, _ = bryson(LESSON_TOLERANCES[:2], [1.0])
    K = lqr_design(Q, np.array([[args.R]]), args.rate_hz).K.ravel()
    try:
        for delay_ms in args.delays:
            await session.lab.set_impairment(ImpairmentSpec(delay_ms=delay_ms), "uplink")
            await session.lab.reset()
            await driver.clear_error()
            await driver.set_modes((Mode.EFFORT,) * 7)
            tap = Tap(JointStateFeedback(K, reference=args.step), driver)

            def send(cmd: RobotInput, tap: Tap = tap) -> None:
                tap.sent.append(time.monotonic())
                plain_send(cmd)

            driver.send = send  # type: ignore[method-assign,assignment]
            loop_class = PhaseLockedLoop if args.phase_lock else HostLoop
            trace = await loop_class(driver, tap, args.rate_hz).run(
                round(args.seconds * args.rate_hz)
            )
            driver.send = plain_send  # type: ignore[method-assign]
            b = budget(tap, grid_t, firmware_period, delay_ms / 1e3, dt)
            rho_d = fractional_rho(K, delay_ms / 1e3, dt)
            rho_eff = fractional_rho(K, delay_ms / 1e3 + b["extra_ms_mean"] / 1e3, dt)
            counts = " ".join(f"{k}:{v}" for k, v in b["extra_firmware_ticks"].items())
            result = "diverged" if diverged(trace, args.step) else "holds"
            print(
                f"{delay_ms:4.0f}ms  {b['extra_ms_mean']:8.2f}ms  {b['extra_ms_p99']:5.1f}  "
                f"{counts:<28}  {b['sample_age_at_use_ms_p50']:6.2f}  {rho_d:7.4f}  "
                f"{rho_eff:12.4f}  {trace.deadline_misses:6d}  {result}",
                flush=True,
            )
    finally:
        await session.fresh_start(0.0)
        await session.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--lab-host", default="127.0.0.1")
    p.add_argument("--lab-port", type=int, default=50010)
    p.add_argument("--lab-token")
    p.add_argument("--R", type=float, default=0.25)
    p.add_argument("--delays", type=float, nargs="+", default=[100.0, 110.0, 120.0])
    p.add_argument("--seconds", type=float, default=8.0)
    p.add_argument("--step", type=float, default=0.05)
    p.add_argument("--rate-hz", type=float, default=100.0)
    p.add_argument("--firmware-hz", type=float, default=500.0)
    p.add_argument(
        "--phase-lock",
        action="store_true",
        help="run the proposed loop: host ticks just after the controller's ticks",
    )
    asyncio.run(main_async(p.parse_args(argv)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
