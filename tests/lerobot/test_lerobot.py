"""LeRobot's own commands, with the vendor's plugin, unmodified, against the emulator.

lerobot-teleoperate, lerobot-record and lerobot-replay run as subprocesses of the LeRobot
environment (`make lerobot-venv`) against one daemon on loopback, on the default settings
(wxai plant, realtime clock: LeRobot paces itself by the wall clock). A `Hand` (the lab's
disturbance op) moves each leader along a known motion once the command has put it in
gravity compensation; every figure is measured on the lab's ground truth, never on LeRobot's
own readings, except where the test is about what LeRobot recorded.

Figures measured on the development machine (2 shared vCPUs) are in docs/lerobot.md.
"""

from __future__ import annotations

import re
import statistics
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from lerobot_harness import (
    MOTION,
    GroundTruth,
    Hand,
    LeRobot,
    Stroke,
    Trace,
    match,
    start_arms,
    tracking,
)

from harness.process import Emulator, shutdown

pytestmark = [pytest.mark.interop, pytest.mark.lerobot]

Arms = Callable[[int], tuple[Emulator, list[str]]]

TELEOP_S = 6.0
"""Seconds of teleoperation: three base strokes, two shoulder strokes."""
RUN_TIMEOUT_S = 120.0
"""A command's start (importing torch, a few s), both arms' 2 s staging on connect and 4 s
going to sleep on disconnect, each, around the seconds it runs."""

SWING_RAD = 0.3
"""The hand swings the base 0.4 rad; less than this and the leader did not really move."""
HAND_RMS_RAD = 0.1
"""The leader against the hand's reference, rms (measured 0.010 to 0.016 rad: the spring's dead
band, friction over stiffness, and its lag behind a 0.63 rad/s stroke; 0.058 once on a host at
load 8, where the hand, the test's own Python thread, stalls). Loose, because the follower is
judged against the leader's true path, not against the reference: this only shows that the
hand's motion, not some other, moved the leader."""
LAG_S = 0.25
"""The follower's delay behind the leader: the plugin's goal time (3 / its 30 Hz loop rate,
0.1 s) plus a loop period or two; measured about 0.1 s."""
TRACK_RMS_RAD = 0.01
"""The follower against the leader once the lag is taken out, rms over the arm joints
(measured 0.002 to 0.004 rad)."""
TRACK_RAD = 0.08
"""The same, worst joint and instant (measured 0.01 to 0.04 rad): one late LeRobot loop
iteration (the machine is shared) holds the follower while the leader moves on at up to
0.63 rad/s, a spike of speed times delay."""
STALL_MS = 100.0
"""The slowest lerobot-teleoperate loop iteration (measured 17 to 64 ms at 60 Hz) above which
the tracking is not judged but skipped with its figures: for that long LeRobot sends the
follower nothing (one run on a loaded machine stalled 616 ms, 0.27 rad behind). At 100 ms and
0.63 rad/s a stall costs 0.06 rad, within TRACK_RAD."""
RECORD_RMS_RAD = 0.005
"""The dataset's leader positions against the ground truth, rms (measured 0.0003 to 0.002 rad):
a 30 Hz frame stamped at its nominal time, read a few ms off it at up to 0.63 rad/s."""
RECORD_RAD = 0.05
"""The same at the worst frame (measured 0.002 to 0.024 rad): one late frame inside a half
second is read tens of ms after its stamp (slips up to 56 ms seen on a loaded host)."""
REPLAY_RMS_RAD = 0.02
"""The replayed follower against the episode's recorded trajectory (its actions: the leader's
positions), each half second placed where it fits (which takes out the follower's lag), rms
(measured 0.002 rad; 0.011 once lerobot-replay's loop stalled on a loaded host)."""
REPLAY_RAD = 0.1
"""The same at the worst frame (measured 0.008 to 0.013 rad; 0.079 across that stall: the
follower holds while the trajectory goes on, and the replay prints no loop times to tell)."""


@dataclass(frozen=True)
class Loop:
    """lerobot-teleoperate's loop as it printed it ("Teleop loop time: 16.67ms (60 Hz)")."""

    loops: int
    rate_hz: float
    """The median rate."""
    slowest_ms: float
    """The slowest iteration: while it lasts the follower is sent nothing."""

    def __str__(self) -> str:
        return f"{self.rate_hz:.0f} Hz loop ({self.loops} loops, slowest {self.slowest_ms:.0f} ms)"


def _loop(output: str) -> Loop:
    loops = [float(ms) for ms in re.findall(r"Teleop loop time: ([0-9.]+)ms", output)]
    assert loops, f"lerobot-teleoperate printed no loop time:\n{output[-2000:]}"
    return Loop(len(loops), 1e3 / statistics.median(loops), max(loops))


def _engaged(*hands: Hand) -> tuple[float, float]:
    """The span every hand was on its leader (engaged after the command connected both arms,
    released when its disconnect took the leader out of gravity compensation)."""
    for hand in hands:
        assert hand.engaged_t is not None, (
            "the hand never engaged: the leader never free, or the follower never staged"
        )
        assert hand.released_t is not None, (
            "the command never took the leader out of external_effort"
        )
    return max(h.engaged_t or 0.0 for h in hands), min(h.released_t or 0.0 for h in hands)


def _check_hand(hand: Hand, leader: Trace) -> str:
    """The leader went along the hand's motion; how closely (for the test's output)."""
    ref = np.array([hand.reference(t) for t in leader.t])
    joints = [s.joint for s in hand.strokes]
    dev = np.abs(leader.q[:, joints] - ref[:, joints])
    rms = float(np.sqrt(np.mean(dev**2)))
    assert leader.swing(0) >= SWING_RAD, f"the leader's base swung {leader.swing(0):.3f} rad"
    assert rms <= HAND_RMS_RAD, f"the leader strayed {rms:.3f} rad rms from the hand's motion"
    return f"leader on the hand's motion within {rms:.3f} rad rms, {dev.max():.3f} at worst"


def _check_follow(leader: Trace, follower: Trace, what: str, loop: Loop) -> None:
    assert follower.swing(0) >= SWING_RAD, (
        f"{what}: the follower's base swung {follower.swing(0):.3f} rad: it did not follow"
    )
    fit = tracking(leader, follower)
    figures = (
        f"lag {fit.lag_s * 1e3:.0f} ms, error {fit.error_rad:.4f} rad after the lag "
        f"(rms {fit.rms_rad:.4f}), {fit.raw_error_rad:.3f} rad at the same instant"
    )
    print(f"{what}: {figures}")
    if loop.slowest_ms > STALL_MS:
        pytest.skip(
            f"{what}: LeRobot's own loop stalled {loop.slowest_ms:.0f} ms (the host is "
            f"loaded), so the tracking is not judged: {figures}"
        )
    assert fit.lag_s <= LAG_S, f"{what}: the follower lags {fit.lag_s:.3f} s"
    assert fit.rms_rad <= TRACK_RMS_RAD, f"{what}: the follower strays {fit.rms_rad:.4f} rad rms"
    assert fit.error_rad <= TRACK_RAD, f"{what}: the follower strays {fit.error_rad:.4f} rad"


def _teleop_args(teleop: dict[str, str], robot: dict[str, str], seconds: float) -> list[str]:
    return [
        *(f"--teleop.{k}={v}" for k, v in teleop.items()),
        *(f"--robot.{k}={v}" for k, v in robot.items()),
        f"--teleop_time_s={seconds:g}",
        "--display_data=false",
    ]


def test_teleoperate(lerobot: LeRobot, arms: Arms) -> None:
    """The hand moves the leader; the follower follows within LAG_S, TRACK_RMS_RAD and
    TRACK_RAD."""
    emu, (leader_ip, follower_ip) = arms(2)
    hand = Hand(leader=0, followers=(1,))
    with GroundTruth(emu, [hand]) as truth:
        out = lerobot.run(
            "lerobot-teleoperate",
            _teleop_args(
                {"type": "widowxai_leader_teleop", "ip_address": leader_ip},
                {"type": "widowxai_follower_robot", "ip_address": follower_ip},
                TELEOP_S,
            ),
            RUN_TIMEOUT_S,
            truth.describe_faults,
        )
    t0, t1 = _engaged(hand)
    leader, follower = truth.trace(0, t0, t1), truth.trace(1, t0 + 0.5, t1)
    loop = _loop(out)
    print(f"teleoperate: {loop}, {_check_hand(hand, leader)}")
    _check_follow(leader, follower, "teleoperate", loop)


# --- record, then replay ---------------------------------------------------------------------

EPISODE_S = 4.0
FPS = 30


@dataclass
class Recording:
    root: Path
    repo_id: str
    episodes: dict[int, dict[str, np.ndarray]]
    leader: Trace
    """The leader's ground truth over the whole command."""


@pytest.fixture(scope="module")
def recording(lerobot_bin: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Recording]:
    """Two 4 s episodes of the hand's teleoperation, recorded by lerobot-record (no cameras,
    stored under the test's temporary directory, pushed nowhere)."""
    home = tmp_path_factory.mktemp("lerobot-record")
    lerobot = LeRobot(lerobot_bin, home)
    root, repo_id = home / "dataset", "local/inerve_hand"
    emu = start_arms(2)
    try:
        leader_ip, follower_ip = (a["ip"] for a in emu.lab("status")["arms"])
        hand = Hand(leader=0, followers=(1,))
        with GroundTruth(emu, [hand]) as truth:
            lerobot.run(
                "lerobot-record",
                [
                    "--teleop.type=widowxai_leader_teleop",
                    f"--teleop.ip_address={leader_ip}",
                    "--robot.type=widowxai_follower_robot",
                    f"--robot.ip_address={follower_ip}",
                    f"--dataset.repo_id={repo_id}",
                    f"--dataset.root={root}",
                    "--dataset.single_task=follow the lab's hand",
                    "--dataset.num_episodes=2",
                    f"--dataset.episode_time_s={EPISODE_S:g}",
                    "--dataset.reset_time_s=1",
                    f"--dataset.fps={FPS}",
                    "--dataset.video=false",
                    "--dataset.push_to_hub=false",
                    "--display_data=false",
                    "--play_sounds=false",
                ],
                RUN_TIMEOUT_S,
                truth.describe_faults,
            )
        _engaged(hand)
        yield Recording(root, repo_id, lerobot.read_dataset(root), truth.trace(0))
    finally:
        shutdown(emu)


def test_record(recording: Recording) -> None:
    """The dataset's two episodes hold the leader's true trajectory (as `action`)."""
    assert sorted(recording.episodes) == [0, 1]
    starts = []
    for index, episode in recording.episodes.items():
        ts, action = episode["timestamp"], episode["action"]
        assert action.shape[1] == 7
        assert np.ptp(action[:, 0]) >= SWING_RAD, f"episode {index}: the leader hardly moved"
        assert len(ts) >= 0.5 * EPISODE_S * FPS, f"episode {index}: {len(ts)} frames"
        fit = match(recording.leader, ts, action)
        print(
            f"record: episode {index}, {len(ts)} frames from t = {fit.start:.2f} s: worst "
            f"{fit.error_rad:.4f} rad, rms {fit.rms_rad:.4f} rad against the truth "
            f"(timestamps slip up to {fit.slip_s * 1e3:.0f} ms)"
        )
        assert fit.rms_rad <= RECORD_RMS_RAD, f"episode {index}: {fit.rms_rad:.4f} rad rms off"
        assert fit.error_rad <= RECORD_RAD, f"episode {index}: {fit.error_rad:.4f} rad off"
        starts.append(fit.start)
    assert starts[1] >= starts[0] + EPISODE_S, "the episodes overlap in time"


def test_replay(recording: Recording, lerobot: LeRobot, arms: Arms) -> None:
    """lerobot-replay of episode 0 on a fresh follower retraces the recorded trajectory."""
    emu, (follower_ip,) = arms(1)
    with GroundTruth(emu) as truth:
        lerobot.run(
            "lerobot-replay",
            [
                "--robot.type=widowxai_follower_robot",
                f"--robot.ip_address={follower_ip}",
                f"--dataset.repo_id={recording.repo_id}",
                f"--dataset.root={recording.root}",
                "--dataset.episode=0",
                "--play_sounds=false",
            ],
            RUN_TIMEOUT_S,
            truth.describe_faults,
        )
    episode = recording.episodes[0]
    ts, action, state = episode["timestamp"], episode["action"], episode["state"]
    replayed = truth.trace(0)
    was = match(replayed, ts, state)
    fit = match(replayed, ts, action)
    print(
        f"replay: episode 0 from t = {fit.start:.2f} s: worst {fit.error_rad:.4f} rad, "
        f"rms {fit.rms_rad:.4f} rad against the recorded trajectory (slip up to "
        f"{fit.slip_s * 1e3:.0f} ms); against the follower as recorded: worst "
        f"{was.error_rad:.4f} rad, rms {was.rms_rad:.4f}"
    )
    swing = np.ptp(replayed.at(fit.start + ts)[:, 0])
    assert swing >= SWING_RAD, f"the replay swung the base {swing:.3f} rad: it did not move"
    assert fit.rms_rad <= REPLAY_RMS_RAD, f"replay: {fit.rms_rad:.4f} rad rms off"
    assert fit.error_rad <= REPLAY_RAD, f"replay: {fit.error_rad:.4f} rad off"


def test_bimanual_teleoperate(lerobot: LeRobot, arms: Arms) -> None:
    """Four arms in one daemon: the two hands move their leaders in opposite directions (so
    a swapped pair cannot pass), and each follower follows its own leader."""
    emu, (left_leader, right_leader, left_follower, right_follower) = arms(4)
    mirrored = tuple(
        Stroke(s.joint, -s.amplitude if s.joint == 0 else s.amplitude, s.period_s) for s in MOTION
    )
    hands = [Hand(leader=0, followers=(2, 3)), Hand(leader=1, followers=(2, 3), strokes=mirrored)]
    with GroundTruth(emu, hands) as truth:
        out = lerobot.run(
            "lerobot-teleoperate",
            _teleop_args(
                {
                    "type": "bi_widowxai_leader_teleop",
                    "left_arm_ip_address": left_leader,
                    "right_arm_ip_address": right_leader,
                },
                {
                    "type": "bi_widowxai_follower_robot",
                    "left_arm_ip_address": left_follower,
                    "right_arm_ip_address": right_follower,
                },
                TELEOP_S,
            ),
            RUN_TIMEOUT_S,
            truth.describe_faults,
        )
    t0, t1 = _engaged(*hands)
    loop = _loop(out)
    print(f"bimanual: {loop}")
    for side, hand, follower in (("left", hands[0], 2), ("right", hands[1], 3)):
        leader = truth.trace(hand.leader, t0, t1)
        print(f"bimanual {side}: {_check_hand(hand, leader)}")
        _check_follow(leader, truth.trace(follower, t0 + 0.5, t1), f"bimanual {side}", loop)
