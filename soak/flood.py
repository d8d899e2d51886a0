"""Floods and spoofing while a legitimate host loop regulates the arm (realtime clock).

The legitimate client is the lesson's: `ArmDriver` + `HostLoop` (100 Hz, timerfd) running
`JointStateFeedback(K=[145.1, 18.5], reference=0.05)` on joint 0 of the double-integrator
plant in effort mode; every other joint is commanded zero effort, so on that plant they stay
at exactly 0.0 unless some other input moves them. Each step response starts from rest (lab
`reset`). Its 1 % settling time undisturbed is compared with its settling time while a
subprocess (`soak.flood_sender`) floods the real-time port from a non-handshaken source.

Ground truth, from the lab's counters before and after each attack: datagrams that reached
the firmware from the handshake's endpoint (received − foreign) minus what the legitimate
driver sent = datagrams accepted from a wrong source (must be 0); joints 1–6 must not have
moved; no firmware rejection, no malformed input, no error state.
"""

from __future__ import annotations

import asyncio
import json
import math
import statistics
import sys
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from client.driver import ArmDriver, ConnectionLost
from client.experiments.metrics import settling_time
from client.joint_control import JointStateFeedback
from client.lab import LabClient
from client.loop import HostLoop, Trace
from protocol.wire import ErrorState, Mode

from .daemon import REPO, Emulator, load

K = np.array([145.1, 18.5])
STEP = 0.05
HOST_TICK_S = 0.01
STEPS = 150
"""1.5 s per step response: the lesson's gain settles in about 0.52 s."""


@dataclass
class StepRun:
    settle_s: float
    ticks: int
    stale_ticks: int
    deadline_misses: int
    others_max_abs_q: float
    error_state: str

    @classmethod
    def failed(cls, reason: str) -> StepRun:
        """A run that never started regulating (e.g. its first output never came)."""
        return cls(math.inf, 0, 0, 0, 0.0, reason)

    @classmethod
    def of(cls, trace: Trace) -> StepRun:
        a = trace.arrays()
        return cls(
            settling_time(a["t"], a["q"][:, 0] - STEP, STEP),
            len(trace),
            trace.stale_ticks,
            trace.deadline_misses,
            float(np.abs(a["q"][:, 1:]).max()),
            trace.error_state.name.lower(),
        )


@dataclass
class AttackResult:
    name: str
    runs: list[StepRun] = field(default_factory=list)
    flood: dict[str, Any] | None = None
    foreign_counted: int = 0
    endpoint_datagrams: int = 0
    legit_sent: int = 0
    firmware_rejected: int = 0
    udp_malformed: int = 0
    ticks: int = 0
    missed_ticks: int = 0
    lateness_ms_p99: float | None = None
    error_state: str = "none"
    load: str = ""
    note: str = ""

    @property
    def settle_s(self) -> float | None:
        values = [r.settle_s for r in self.runs if np.isfinite(r.settle_s)]
        return statistics.median(values) if values else None

    @property
    def wrong_source_accepted(self) -> int:
        return max(0, self.endpoint_datagrams - self.legit_sent)

    @property
    def stale_pct(self) -> float:
        """Host ticks with no fresh output (its round trip exceeded 0.4 of a tick), in %.

        Not the driver's RTT figures: `ArmDriver` pairs outputs with sends first-in first-out,
        so after one lost datagram every later RTT is off by a send period (see the report)."""
        ticks = sum(r.ticks for r in self.runs)
        return 100.0 * sum(r.stale_ticks for r in self.runs) / ticks if ticks else 0.0

    @property
    def others_moved(self) -> float:
        return max((r.others_max_abs_q for r in self.runs), default=0.0)

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "settle_s": self.settle_s,
            "runs": [r.__dict__ for r in self.runs],
            "flood": self.flood,
            "foreign_counted": self.foreign_counted,
            "endpoint_datagrams": self.endpoint_datagrams,
            "legit_sent": self.legit_sent,
            "wrong_source_accepted": self.wrong_source_accepted,
            "others_max_abs_q": self.others_moved,
            "firmware_rejected": self.firmware_rejected,
            "udp_malformed": self.udp_malformed,
            "ticks": self.ticks,
            "missed_ticks": self.missed_ticks,
            "lateness_ms_p99": self.lateness_ms_p99,
            "error_state": self.error_state,
            "stale_pct": self.stale_pct,
            "load": self.load,
            "note": self.note,
        }


class LegitClient:
    """The lesson's host loop on one connection, step response after step response."""

    def __init__(self, emu: Emulator, steps: int = STEPS) -> None:
        self.emu = emu
        self.steps = steps
        self.lab = LabClient("127.0.0.1", emu.lab_port)
        self.driver = ArmDriver(emu.ip)

    async def __aenter__(self) -> LegitClient:
        await self.lab.connect()
        await self.driver.connect(clear_error=True)
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.driver.close()
        await self.lab.close()

    async def step(self) -> StepRun:
        await self.lab.reset()
        await self.driver.clear_error()
        await self.driver.set_modes((Mode.EFFORT,) * 7)
        loop = HostLoop(self.driver, JointStateFeedback(K, reference=STEP), 1.0 / HOST_TICK_S)
        try:
            trace = await loop.run(self.steps)
        except ConnectionLost as exc:
            # HostLoop._prime sends one poll and waits 1000 periods for its answer: if that
            # one datagram is lost (a flooded socket queue), the run fails (see the report).
            return StepRun.failed(f"ConnectionLost: {exc}")
        if trace.error_state != ErrorState.NONE:
            await self.driver.clear_error()
        return StepRun.of(trace)

    async def arm_status(self, reset_timing: bool = False) -> dict[str, Any]:
        return await self.lab.status(reset_timing=reset_timing)


async def attack(
    client: LegitClient,
    name: str,
    runs: int,
    sender: list[str] | None = None,
    settle_before_s: float = 0.3,
) -> AttackResult:
    """`runs` step responses while `sender` (flood_sender flags) runs, with the counters."""
    result = AttackResult(name, load=load())
    before = await client.arm_status(reset_timing=True)
    sent0 = client.driver.stats.sent
    proc = None
    if sender is not None:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "soak.flood_sender",
            *sender,
            cwd=REPO,
            stdout=asyncio.subprocess.PIPE,
        )
        await asyncio.sleep(settle_before_s)
    for _ in range(runs):
        result.runs.append(await client.step())
        if proc is not None and proc.returncode is not None:
            break
    if proc is not None:
        out, _ = await asyncio.wait_for(proc.communicate(), 90.0)
        result.flood = json.loads(out.decode().strip().splitlines()[-1])
    after = await client.arm_status()
    a0, a1 = before["arms"][0], after["arms"][0]
    c0, c1 = a0["counters"], a1["counters"]
    result.foreign_counted = c1["udp_foreign"] - c0["udp_foreign"]
    result.endpoint_datagrams = (c1["udp_received"] - c1["udp_foreign"]) - (
        c0["udp_received"] - c0["udp_foreign"]
    )
    result.legit_sent = client.driver.stats.sent - sent0
    result.firmware_rejected = a1["firmware"]["rejected_inputs"] - a0["firmware"]["rejected_inputs"]
    result.udp_malformed = c1["udp_malformed"] - c0["udp_malformed"]
    timing = after["timing"]
    result.ticks, result.missed_ticks = timing["ticks"], timing["missed"]
    result.lateness_ms_p99 = timing.get("lateness_ms_p99")
    result.error_state = a1["error_state"]
    result.load = f"{result.load} → {load()}"
    return result


async def second_client(client: LegitClient) -> dict[str, Any]:
    """A second driver tries to handshake while the first holds the connection."""
    before = (await client.arm_status())["arms"][0]["counters"]["tcp_refused"]
    intruder = ArmDriver(client.emu.ip, timeout_s=2.0)
    try:
        await intruder.connect()
        outcome = "accepted (bug: the controller takes one TCP client at a time)"
    except Exception as exc:
        outcome = f"refused: {type(exc).__name__}: {exc}"
    finally:
        await intruder.close()
    status = (await client.arm_status())["arms"][0]
    run = await client.step()
    return {
        "outcome": outcome,
        "tcp_refused": status["counters"]["tcp_refused"] - before,
        "endpoint_kept": status["endpoint"] is not None,
        "first_client_settle_s": run.settle_s,
    }
