"""The vendor driver on an impaired path and through an injected fault (realtime daemons).

* With 40 ms of delay each way and 2 % loss each way, `configure` and position moves work:
  the driver's trajectory runs against a controller 80 ms away, datagrams are lost both ways.
* A free-spinning elbow (joint 2) while the driver holds a pose: the controller latches
  joint_disabled_unexpectedly, the driver raises with it; clearing the fault and
  `configure(..., clear_error=True)` gives control back.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import pytest
from interop_harness import Arm, Emulator, wait_until

ta = pytest.importorskip(
    "trossen_arm", reason="vendor driver trossen_arm not importable (no wheel for this platform)"
)

pytestmark = pytest.mark.interop

POSE = [0.3, 0.8, 0.8, 0.2, -0.2, 0.3]
OTHER = [-0.2, 1.0, 0.6, -0.1, 0.2, 0.0]
TOLERANCE = 0.03
"""rad: tighter than the controller's position tolerances (0.2–0.4), loose enough for the
steady-state error the position cascade leaves under gravity."""


def errors(arm: Arm, goal: Sequence[float]) -> list[float]:
    q = arm.driver.get_arm_positions()
    return [abs(q[j] - goal[j]) for j in range(len(goal))]


def reach(arm: Arm, goal: Sequence[float], timeout: float = 3.0) -> list[float]:
    wait_until(lambda: max(errors(arm, goal)) < TOLERANCE, timeout, f"the arm at {goal}")
    return errors(arm, goal)


def test_vendor_driver_works_with_40_ms_delay_and_2_percent_loss(
    start_emulator: Callable[..., Emulator], connect: Callable[..., Arm]
) -> None:
    emu = start_emulator("--latency-ms", "40", "--loss-pct", "2")
    t0 = time.monotonic()
    arm = connect(emu)
    configured_s = time.monotonic() - t0
    moves = []
    for goal in (POSE, OTHER):
        t0 = time.monotonic()
        arm.move_to(goal, goal_time=2.0)
        final = reach(arm, goal)
        moves.append((time.monotonic() - t0, max(final)))
    status = emu.status()
    arm.driver.cleanup()
    up, down = status["uplink"], status["downlink"]
    print(
        f"40 ms + 2 % each way: configure {configured_s:.3f} s; moves "
        + ", ".join(f"{s:.2f} s (max |e| {e:.4f} rad)" for s, e in moves)
        + f"; uplink {up['submitted']} in, {up['dropped']} lost "
        f"({up['dropped'] / up['submitted']:.1%})"
        f", downlink {down['submitted']} in, {down['dropped']} lost "
        f"({down['dropped'] / down['submitted']:.1%})"
    )
    assert status["error_state"] == "none"
    assert up["impairment"]["delay_ms"] == down["impairment"]["delay_ms"] == 40.0
    assert up["dropped"] > 0 and down["dropped"] > 0 and up["delayed"] > 0
    assert 0.005 < up["dropped"] / up["submitted"] < 0.05


def test_free_spinning_elbow_makes_the_driver_raise_and_clearing_restores_control(
    emulator: Emulator, connect: Callable[..., Arm]
) -> None:
    arm = connect(emulator)
    arm.move_to(POSE, goal_time=1.5)
    reach(arm, POSE)

    reply = emulator.lab("fault", kind="free_spin", joint=2)
    assert reply["ok"] and reply["faults"]["free_spin"] == [2]
    message = arm.driver_error()
    status = emulator.status()
    print(f"free spin on joint 2: the driver raised {message.splitlines()[0]!r}")
    assert "Joint disabled unexpectedly" in message
    assert "Joint 2 disabled unexpectedly" in message, "the controller's log comes with it"
    assert status["error_state"] == "joint_disabled_unexpectedly"

    def fell_and_settled() -> bool:
        s = emulator.status()
        return max(abs(v) for v in s["velocities"]) < 0.05

    wait_until(fell_and_settled, 5.0, "the idle brakes to stop the fallen arm")
    assert abs(emulator.status()["positions"][2] - POSE[2]) > 0.1, "the elbow fell"

    assert emulator.lab("fault", action="clear", kind="free_spin", joint=2)["ok"]
    arm.recover()  # cleanup() + configure(..., clear_error=True)
    assert arm.driver.get_error_information() == "No error"
    arm.move_to(POSE, goal_time=1.5)
    final = reach(arm, POSE)
    print(f"after clearing: back at the pose, max |e| {max(final):.4f} rad")
    assert emulator.status()["error_state"] == "none"
    arm.driver.cleanup()
