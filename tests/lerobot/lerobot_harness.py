"""The LeRobot suite's harness: the lab's ground truth, a hand on the leader, LeRobot's commands.

LeRobot and the vendor's plugin live in their own environment (`.venv-lerobot`, Python 3.12,
built by `make lerobot-venv`); its console commands run as subprocesses, each with a timeout,
against an emulator this suite starts on loopback. What the arms really did is read from the
lab's `joints` stream (the plant's true state, in the daemon's clock), never from LeRobot.

The plugin leaves the leader in external_effort mode with zero effort: gravity compensation,
so that a hand can move it. `Hand` is that hand: a spring-damper the lab applies to the leader's
joints (its `disturbance` op, which the firmware never sees) pulling them along a known
reference motion. It engages once every leader is free and every follower stands at the
plugin's staged pose (whichever the command connects first), and lets go when a leader leaves
external_effort (the plugin's disconnect).
"""

from __future__ import annotations

import json
import math
import os
import select
import socket
import subprocess
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from emulator.lab import LabConnection
from harness.process import Emulator, launch
from hostio.ports import free_loopbacks

EXTERNAL_EFFORT = 3
POSITION = 1
JOINTS = 7
STAGED = (0.0, math.pi / 3, math.pi / 6, math.pi / 5, 0.0, 0.0, 0.0)
"""The plugin's default staged pose (rad; m for the gripper): where both arms teleoperate from."""

STIFFNESS = 20.0
"""N·m/rad. The joints' residual dry friction (a few tenths of a N·m on the base and shoulder)
then leaves a dead band of about 0.02 rad; with a base inertia near 0.1 kg·m² the hand's own
frequency is about 14 rad/s, far below what the 100 Hz stream and its few-ms delay can carry."""
DAMPING = 1.5
"""N·m·s/rad: about half of critical damping on the base, so the hand does not ring. It damps
the arm's velocity relative to the hand's (a hand moving along the path, holding the arm by a
spring), so the spring does not lag the motion by the damping force over its stiffness."""
GRIP_NM = 2.0
"""The most the hand pushes (N·m): several times what the motion needs (under 1 N·m), and a
bound on what a stalled hand can do, since a disturbance is held until changed."""
STREAM_HZ = 100.0


@dataclass(frozen=True)
class Stroke:
    """One joint's part of the hand's motion: from where the joint stood, out by `amplitude`
    and back, as (1 - cos) so it starts and ends at rest, `period_s` a cycle."""

    joint: int
    amplitude: float
    period_s: float

    def offset(self, s: float) -> float:
        return self.amplitude * (1.0 - math.cos(2.0 * math.pi * s / self.period_s)) / 2.0

    def rate(self, s: float) -> float:
        w = 2.0 * math.pi / self.period_s
        return self.amplitude * w * math.sin(w * s) / 2.0


MOTION = (Stroke(0, 0.4, 2.0), Stroke(1, 0.2, 3.0))
"""The known motion: the base swings 0.4 rad out and back every 2 s (peak 0.63 rad/s), the
shoulder 0.2 rad every 3 s, so the two are never in phase."""


@dataclass
class Hand:
    """A hand on `leader` (a lab arm index), waiting on `followers` to stand staged."""

    leader: int
    followers: tuple[int, ...]
    strokes: tuple[Stroke, ...] = MOTION
    engaged_t: float | None = None
    released_t: float | None = None
    q0: list[float] = field(default_factory=list)

    def reference(self, t: float) -> list[float]:
        ref = list(self.q0)
        for stroke in self.strokes:
            ref[stroke.joint] += stroke.offset(t - (self.engaged_t or t))
        return ref

    def push(self, t: float, latest: dict[int, dict[str, Any]]) -> list[float] | None:
        """The efforts to apply now on the leader, or None to leave the disturbance as is."""
        if self.released_t is not None:
            return None
        me = latest[self.leader]
        free = all(m == EXTERNAL_EFFORT for m in me["modes"])
        if self.engaged_t is None:
            if free and all(_staged(latest.get(f)) for f in self.followers):
                self.engaged_t, self.q0 = t, list(me["q"])
            else:
                return None
        if not free:
            self.released_t = t
            return [0.0] * JOINTS
        ref, s = self.reference(t), t - self.engaged_t
        efforts = [0.0] * JOINTS
        for stroke in self.strokes:
            j = stroke.joint
            spring = STIFFNESS * (ref[j] - me["q"][j]) + DAMPING * (stroke.rate(s) - me["qd"][j])
            efforts[j] = max(-GRIP_NM, min(GRIP_NM, spring))
        return efforts


def _recv(sock: socket.socket, block: bool) -> bytes:
    """The bytes waiting (blocking for some if `block`, up to the socket's timeout; b"" if
    none wait). EOF raises. (A socket with a timeout waits even with MSG_DONTWAIT.)"""
    if not block and not select.select([sock], [], [], 0.0)[0]:
        return b""
    chunk = sock.recv(65536)
    if not chunk:
        raise ConnectionError("the lab closed the stream")
    return chunk


def _staged(sample: dict[str, Any] | None) -> bool:
    if sample is None or not all(m == POSITION for m in sample["modes"]):
        return False
    return (
        max(abs(q - s) for q, s in zip(sample["q"], STAGED, strict=True)) < 0.01
        and max(abs(v) for v in sample["qd"]) < 0.01
    )


class GroundTruth:
    """Every arm's true joints at STREAM_HZ, kept as (t, q) per arm, with the hands driven
    from the same samples (one lab connection streams, another carries the pushes)."""

    def __init__(self, emu: Emulator, hands: Sequence[Hand] = ()) -> None:
        self.hands = list(hands)
        self.samples: dict[int, list[tuple[float, list[float]]]] = {}
        self.latest: dict[int, dict[str, Any]] = {}
        self.faults: dict[int, dict[str, Any]] = {}
        """Each arm's first sample in an error state."""
        self.error: BaseException | None = None
        self._stream = LabConnection("127.0.0.1", emu.lab_port, None, timeout_s=5.0)
        self._push = LabConnection("127.0.0.1", emu.lab_port, None, timeout_s=5.0)
        self._stop = threading.Event()
        self._stream.call("subscribe", rate_hz=STREAM_HZ, topics=["joints"])
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        sock, unpacker = self._stream.sock, self._stream.unpacker
        try:
            while not self._stop.is_set():
                # Take everything that has arrived, then push once on the freshest sample:
                # on a loaded machine samples queue up, and a spring acting on old states
                # is a spring with a delay, which rings.
                unpacker.feed(_recv(sock, block=True))
                while chunk := _recv(sock, block=False):
                    unpacker.feed(chunk)
                fresh: set[int] = set()
                for message in unpacker:
                    if not isinstance(message, dict) or message.get("type") != "joints":
                        continue
                    arm, t = int(message["arm"]), float(message["t"])
                    self.latest[arm] = message
                    self.samples.setdefault(arm, []).append((t, list(message["q"])))
                    if message.get("error_state") and arm not in self.faults:
                        self.faults[arm] = message
                    fresh.add(arm)
                for hand in self.hands:
                    if hand.leader not in fresh:
                        continue
                    t = float(self.latest[hand.leader]["t"])
                    if (efforts := hand.push(t, self.latest)) is not None:
                        self._push.call("disturbance", efforts=efforts, arm=hand.leader)
        except BaseException as exc:  # surfaced by close(): a dead stream fails the test
            if not self._stop.is_set():
                self.error = exc

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        for hand in self.hands:
            self._push.call("disturbance", efforts=[0.0] * JOINTS, arm=hand.leader)
        self._stream.close()
        self._push.close()
        if self.error is not None:
            raise AssertionError(f"the lab's ground-truth stream failed: {self.error!r}")

    def __enter__(self) -> GroundTruth:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def describe_faults(self) -> str:
        """The arms that latched an error, where and how fast they were: a failure's context."""
        return "\n".join(
            f"lab: arm {arm} latched error {m['error_state']} at t = {m['t']:.3f} s, "
            f"q = {np.round(m['q'], 3).tolist()}, qd = {np.round(m['qd'], 3).tolist()}"
            for arm, m in sorted(self.faults.items())
        )

    def trace(self, arm: int, t0: float = -math.inf, t1: float = math.inf) -> Trace:
        rows = [(t, q) for t, q in self.samples.get(arm, []) if t0 <= t <= t1]
        return Trace(np.array([t for t, _ in rows]), np.array([q for _, q in rows]))


@dataclass
class Trace:
    """Joint positions `q` (n x 7) at times `t` (n)."""

    t: np.ndarray
    q: np.ndarray

    def at(self, t: np.ndarray) -> np.ndarray:
        """Linear interpolation at the times `t` (within the trace's span)."""
        return np.stack([np.interp(t, self.t, self.q[:, j]) for j in range(JOINTS)], axis=1)

    def swing(self, joint: int) -> float:
        return float(np.ptp(self.q[:, joint])) if len(self.t) else 0.0


@dataclass(frozen=True)
class Tracking:
    """How `follower` followed `leader`: the delay that best explains it and the errors."""

    lag_s: float
    error_rad: float
    """Worst joint error once the lag is taken out."""
    raw_error_rad: float
    """Worst joint error at the same instant (what the lag costs at the motion's speed)."""
    rms_rad: float


def tracking(leader: Trace, follower: Trace, max_lag_s: float = 0.5) -> Tracking:
    """Search the lag (5 ms steps) minimising the RMS of follower(t) - leader(t - lag) over
    the six arm joints; the follower's samples within the leader's span are used."""
    best: tuple[float, float] | None = None
    for lag in np.arange(0.0, max_lag_s, 0.005):
        keep = (follower.t - lag >= leader.t[0]) & (follower.t <= leader.t[-1])
        diff = follower.q[keep, :6] - leader.at(follower.t[keep] - lag)[:, :6]
        rms = float(np.sqrt(np.mean(diff**2)))
        if best is None or rms < best[1]:
            best = (float(lag), rms)
    assert best is not None
    lag = best[0]
    keep = (follower.t - lag >= leader.t[0]) & (follower.t <= leader.t[-1])
    shifted = np.abs(follower.q[keep, :6] - leader.at(follower.t[keep] - lag)[:, :6])
    keep0 = (follower.t >= leader.t[0]) & (follower.t <= leader.t[-1])
    raw = np.abs(follower.q[keep0, :6] - leader.at(follower.t[keep0])[:, :6])
    return Tracking(lag, float(shifted.max()), float(raw.max()), best[1])


def best_offset(
    trace: Trace,
    t: np.ndarray,
    q: np.ndarray,
    within: tuple[float, float] | None = None,
    step_s: float = 0.002,
) -> float:
    """The start time `t0` (searched `within` a span, by default the whole trace) for which
    `trace` at `t0 + t` best matches `q` (RMS): where in the ground truth a recording made
    with its own clock lies."""
    lo, hi = within or (trace.t[0], trace.t[-1])
    starts = np.arange(max(lo, trace.t[0] - t[0]), min(hi, trace.t[-1] - t[-1]), step_s)
    assert len(starts), "the ground truth does not span the recording"
    rms = [float(np.sqrt(np.mean((trace.at(t0 + t)[:, :6] - q[:, :6]) ** 2))) for t0 in starts]
    return float(starts[int(np.argmin(rms))])


@dataclass(frozen=True)
class Match:
    """A recording (frames stamped frame_index / fps) against the ground truth."""

    start: float
    """Where the recording's first frame lies in the ground truth (daemon time)."""
    error_rad: float
    """Worst arm-joint error, each SEGMENT of frames placed where it fits best."""
    rms_rad: float
    slip_s: float
    """How far the best placement of a segment strays from its nominal time: what the
    recording loop's missed deadlines cost (its frames keep their nominal stamps)."""


SEGMENT = 15
"""Frames fitted at a time: half a second at 30 fps, long enough to hold a distinctive piece
of the motion, short enough that a few late frames before it do not count against it."""


def match(trace: Trace, t: np.ndarray, q: np.ndarray, slack_s: float = 0.3) -> Match:
    """Place the recording in the ground truth as a whole, then each segment of it within
    `slack_s` of where the one before it fits; the errors of the segments at their places."""
    start = best_offset(trace, t, q)
    errors, slips = [], []
    placed = start
    for i in range(0, len(t), SEGMENT):
        ts, qs = t[i : i + SEGMENT], q[i : i + SEGMENT]
        # Searched around the previous segment's place: a stall delays every later frame.
        placed = best_offset(trace, ts, qs, (placed - slack_s, placed + slack_s))
        errors.append(np.abs(trace.at(placed + ts)[:, :6] - qs[:, :6]))
        slips.append(abs(placed - start))
    err = np.concatenate(errors)
    return Match(start, float(err.max()), float(np.sqrt(np.mean(err**2))), max(slips))


def start_arms(count: int) -> Emulator:
    """One daemon serving `count` arms on the default settings (wxai plant, no payload
    override, realtime clock); lab arm i is the i-th address. If another run takes an
    address between the probe and the bind, try fresh ones."""
    for attempt in range(3):
        extra = [a for ip in free_loopbacks(count - 1) for a in ("--arm-ip", ip)]
        try:
            return launch("--plant", "wxai", *extra)
        except AssertionError:
            if attempt == 2:
                raise
    raise AssertionError("unreachable")


# --- LeRobot's commands --------------------------------------------------------------------------


@dataclass(frozen=True)
class LeRobot:
    """The LeRobot environment: its bin directory and a scratch home for the Hugging Face
    caches, so nothing is read from or written to the user's (and nothing goes online)."""

    bin: Path
    home: Path

    def env(self) -> dict[str, str]:
        return {
            **os.environ,
            "HF_HOME": str(self.home / "hf"),
            "HF_HUB_OFFLINE": "1",
            "HF_DATASETS_OFFLINE": "1",
            "HF_HUB_DISABLE_TELEMETRY": "1",
            "PYTHONUNBUFFERED": "1",
        }

    def run(
        self,
        command: str,
        args: Sequence[str],
        timeout_s: float,
        context: Callable[[], str] = str,
    ) -> str:
        """Run `command` (lerobot-teleoperate, ...) to completion; its output. A failure or a
        timeout fails the test with the output's tail and `context()` (the lab's view)."""
        try:
            done = subprocess.run(
                [str(self.bin / command), *args],
                stdin=subprocess.DEVNULL,
                capture_output=True,
                text=True,
                timeout=timeout_s,
                env=self.env(),
                cwd=self.home,
            )
        except subprocess.TimeoutExpired as exc:
            out = "".join(
                x if isinstance(x, str) else x.decode("utf-8", "replace")
                for x in (exc.stdout or "", exc.stderr or "")
            )
            raise AssertionError(
                f"{command} did not finish in {timeout_s:g} s:\n{out[-3000:]}\n{context()}"
            ) from None
        out = done.stdout + done.stderr
        assert done.returncode == 0, (
            f"{command} exited {done.returncode}:\n{_quiet(out)[-3000:]}\n{context()}"
        )
        return out

    def read_dataset(self, root: Path) -> dict[int, dict[str, np.ndarray]]:
        """The dataset's frames per episode: timestamp, action (the leader), observation.state
        (the follower), read by the environment's own pandas."""
        script = Path(__file__).with_name("read_dataset.py")
        done = subprocess.run(
            [str(self.bin / "python"), str(script), str(root)],
            capture_output=True,
            text=True,
            timeout=60.0,
            env=self.env(),
            check=True,
        )
        episodes = json.loads(done.stdout)
        return {
            int(k): {name: np.array(v, dtype=float) for name, v in cols.items()}
            for k, cols in episodes.items()
        }


def _quiet(output: str) -> str:
    """The output without lerobot-teleoperate's per-loop timing lines."""
    return "\n".join(line for line in output.splitlines() if "Teleop loop time" not in line)
