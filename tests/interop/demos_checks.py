"""What each vendor demo promises, as assertions on its replay (any driver version).

A replay (demos_config / demos_motion) returns what the driver read; `Watch` records the
emulator's ground truth (the lab's `status` of every arm) at each of the demo's checkpoints.
The checks here use both: the driver's account and the plant's.
"""

from __future__ import annotations

import math
import struct
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from interop_harness import Emulator

from protocol.description import standard_wxai_v0

LIMITS = standard_wxai_v0().joint_limits
GRIPPER_MAX = LIMITS[6].position_max
"""0.04 m: the gripper's travel."""
OPEN = 0.9 * GRIPPER_MAX
CLOSED = 0.1 * GRIPPER_MAX
JOINT_TOL = 0.01
"""rad: an arm joint 'at' its goal after a blocking move (the moves end within ~1 mrad)."""
CARTESIAN_TOL = 0.003
"""m: the end effector 'at' a Cartesian goal after a blocking move (observed ≤ 1 mm)."""
HOME = [0.0, math.pi / 2, math.pi / 2, 0.0, 0.0, 0.0]
MODE = {"idle": 0, "position": 1, "velocity": 2, "external_effort": 3, "effort": 4}


def f32(x: float) -> float:
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


def arms(emu: Emulator) -> list[dict[str, Any]]:
    reply = emu.lab("status")
    assert reply["ok"], reply
    return list(reply["arms"])


def ips_of(emu: Emulator) -> list[str]:
    return [a["ip"] for a in arms(emu)]


@dataclass
class Watch:
    """The `mark` callback of a replay: the lab's view of every arm at each checkpoint, then
    the hook registered for that label (if any)."""

    emu: Emulator
    hooks: dict[str, Callable[[], None]] = field(default_factory=dict)
    marks: dict[str, list[dict[str, Any]]] = field(default_factory=dict)

    def __call__(self, label: str) -> None:
        self.marks[label] = arms(self.emu)
        hook = self.hooks.get(label)
        if hook is not None:
            hook()

    def q(self, label: str, arm: int = 0) -> list[float]:
        return list(self.marks[label][arm]["positions"])


class Sampler:
    """A background thread reading every arm's positions and velocities from the lab as
    fast as it answers (a few ms a call): ground truth between checkpoints."""

    def __init__(self, emu: Emulator) -> None:
        self.emu = emu
        self.samples: list[tuple[float, list[list[float]], list[list[float]]]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            a = arms(self.emu)
            self.samples.append(
                (time.monotonic(), [x["positions"] for x in a], [x["velocities"] for x in a])
            )
            self._stop.wait(0.002)

    def __enter__(self) -> Sampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def between(
        self, t0: float, t1: float
    ) -> list[tuple[float, list[list[float]], list[list[float]]]]:
        return [s for s in self.samples if t0 <= s[0] <= t1]


def near(got: Sequence[float], want: Sequence[float], tol: float, what: str) -> None:
    err = max(abs(g - w) for g, w in zip(got, want, strict=True))
    assert err <= tol, f"{what}: |got - want| = {err:.4g} > {tol:g}; got {got}, want {want}"


def run_in_venv(
    python: str, demo: str, ips: Sequence[str], watch: Watch, script: str, timeout: float = 90.0
) -> dict[str, Any]:
    """Run one replay with another driver's interpreter (demos_run.py --marks), answering its
    checkpoints after the lab has been read; the replay's result."""
    import json

    proc = subprocess.Popen(
        [python, script, "--marks", demo, *ips],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    timer = threading.Timer(timeout, proc.kill)
    timer.start()
    result: dict[str, Any] | None = None
    try:
        assert proc.stdout is not None and proc.stdin is not None
        for line in proc.stdout:
            if line.startswith("mark "):
                watch(line[5:].strip())
                proc.stdin.write("\n")
                proc.stdin.flush()
            elif line.startswith("result "):
                result = json.loads(line[7:])
        code = proc.wait(10.0)
    finally:
        timer.cancel()
        if proc.poll() is None:
            proc.kill()
    stderr = proc.stderr.read() if proc.stderr else ""
    assert code == 0 and result is not None, f"{demo} exited {code}:\n{stderr[-3000:]}"
    return result


# --- the promises, per demo ---------------------------------------------------------------------


def check_arm_discovery(obs: dict[str, Any], ip: str, firmware: str) -> None:
    """The scan finds the arm: its address, model, firmware and error state."""
    print(f"discovery: found after {obs['scans']} scan(s)")
    assert obs["found"] == [
        {"ip": ip, "model": "wxai_v0", "firmware": firmware, "error_state": "No error"}
    ]


def check_configure_cleanup(obs: dict[str, Any], watch: Watch) -> None:
    """One driver object, two sessions: the first reads the first arm with the leader end
    effector, the second (after cleanup) the second arm with the follower's."""
    first, second = obs["first"], obs["second"]
    leader, follower = obs["palm_masses"]  # this driver version's standard end effectors
    assert leader != follower
    assert first["end_effector"][0] == f32(leader), "the first session has the leader's"
    assert second["end_effector"][0] == f32(follower), "the second the follower's"
    for states in (first, second):
        assert states["num_joints"] == 7
        assert states["error_information"] == "No error"
        assert states["modes"] == [0] * 7
    cleaned, reconfigured = watch.marks["cleaned_up"], watch.marks["reconfigured"]
    assert cleaned[0]["tcp_peer"] is None, "cleanup() closed the first session"
    assert reconfigured[1]["tcp_peer"] is not None, "the second session is on the second arm"
    assert reconfigured[0]["tcp_peer"] is None


def check_set_factory_reset_flag(obs: dict[str, Any]) -> None:
    """Set → reads true; the reboot applies the factory defaults and clears it."""
    assert (obs["current"], obs["set_to"], obs["after_reboot"]) == (False, True, False)


def check_set_joint_limits(obs: dict[str, Any]) -> None:
    """Arm joints' velocity_max × 1.2; the gripper's velocity tolerance 20 % of its max; the
    rest untouched."""
    before, after = obs["before"], obs["after"]
    for j in range(6):
        assert after[j][3] == f32(before[j][3] * 1.2)
        assert after[j][:3] + after[j][4:] == before[j][:3] + before[j][4:]
    assert after[6][4] == f32(before[6][3] * 0.2) and after[6][4] > 0
    assert after[6][:4] + after[6][5:] == before[6][:4] + before[6][5:]


def check_set_mode(obs: dict[str, Any], watch: Watch) -> None:
    """Gripper position, then every joint position, then every joint idle: on the driver and
    in the controller."""
    p, i = MODE["position"], MODE["idle"]
    assert obs["gripper_position"] == [i] * 6 + [p]
    assert obs["arm_position"] == [p] * 7
    assert obs["all_idle"] == [i] * 7
    assert watch.marks["gripper_position"][0]["modes"] == ["idle"] * 6 + ["position"]
    assert watch.marks["arm_position"][0]["modes"] == ["position"] * 7
    assert watch.marks["all_idle"][0]["effective_modes"] == ["idle"] * 7


def check_joint_characteristics_finetune(obs: dict[str, Any], watch: Watch) -> None:
    """Joint 0 in external effort, the rest idle; each increment lands on joint 0's friction
    constant term."""
    assert watch.marks["modes_set"][0]["modes"] == ["external_effort"] + ["idle"] * 6
    seen, increments = obs["friction_constant_term"], obs["increments"]
    for k, inc in enumerate(increments):
        assert seen[k + 1] == f32(seen[k] + inc), (k, seen)
    assert obs["modes"] == [MODE["external_effort"]] + [MODE["idle"]] * 6


def check_simple_move(obs: dict[str, Any], watch: Watch) -> None:
    """The gripper opens, the arm goes home, the gripper closes, the arm goes to zeros."""
    assert watch.q("opened")[6] >= OPEN
    near(watch.q("home")[:6], HOME, JOINT_TOL, "home")
    assert watch.q("closed")[6] <= CLOSED
    near(watch.q("zeros")[:6], [0.0] * 6, JOINT_TOL, "zeros")
    near(obs["home"][:6], HOME, JOINT_TOL, "the driver's home")


def check_gripper_torque(obs: dict[str, Any], watch: Watch) -> None:
    """+20 N opens the gripper, +100 N pushes harder (more effort, still open), -20 N closes
    it, -100 N squeezes harder."""
    assert watch.q("open")[6] >= OPEN
    assert watch.q("open_harder")[6] >= OPEN
    assert obs["open_harder"]["external_effort"] > obs["open"]["external_effort"] + 20
    assert watch.q("close")[6] <= CLOSED
    assert watch.q("close_harder")[6] <= CLOSED
    assert obs["close_harder"]["external_effort"] < obs["close"]["external_effort"] - 20


def check_mixed_interpolation_space(obs: dict[str, Any], watch: Watch) -> None:
    """Up 0.1 m (Cartesian), zeros (joint), forward 0.1 m and up 0.2 m (Cartesian), gripper
    open, back (joint-interpolated Cartesian goal), gripper closed."""
    near(obs["up"][:3], obs["up_goal"][:3], CARTESIAN_TOL, "up 0.1 m")
    assert obs["up"][2] - obs["start"][2] == pytest_approx(0.1, CARTESIAN_TOL)
    near(obs["zeros"][:6], [0.0] * 6, JOINT_TOL, "zeros")
    near(obs["raised"][:3], obs["raised_goal"][:3], CARTESIAN_TOL, "forward 0.1, up 0.2")
    near(obs["back"][:3], obs["back_goal"][:3], CARTESIAN_TOL, "back")
    assert watch.q("gripper_opened")[6] >= OPEN
    assert watch.q("gripper_closed")[6] <= CLOSED


def pytest_approx(value: float, tol: float) -> Any:
    import pytest

    return pytest.approx(value, abs=tol)
