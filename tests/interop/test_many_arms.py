"""Four arms in one daemon, each driven by its own vendor driver process at the same time.

The vendor driver blocks (a blocking move, a daemon thread per driver), so each arm gets a
worker process: it configures its arm (one worker after the other), switches to position
mode, says "ready", waits for "go" on stdin (so the four moves overlap), moves to its own
goal, waits until the arm is there and prints a JSON line. Meanwhile the daemon's tick
statistics are taken over exactly the moving phase (`status` with `reset_timing` at "go",
plain `status` at the end); they are printed, and only their average rate is asserted.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import pytest
from interop_harness import REPO, Emulator

from hostio.ports import free_loopbacks

pytest.importorskip(
    "trossen_arm", reason="vendor driver trossen_arm not importable (no wheel for this platform)"
)

pytestmark = pytest.mark.interop

ARMS = 4
GOALS = [
    [0.3, 0.8, 0.8, 0.2, -0.2, 0.3],
    [-0.3, 1.0, 0.6, -0.2, 0.2, -0.3],
    [0.6, 0.6, 1.0, 0.0, 0.3, 0.5],
    [-0.6, 1.2, 0.9, 0.3, -0.3, -0.5],
]
TOLERANCE = 0.03
WORKER_TIMEOUT_S = 60.0

WORKER = """
import json, sys, time
import trossen_arm as ta

ip, goal = sys.argv[1], json.loads(sys.argv[2])
tolerance = float(sys.argv[3])
driver = ta.TrossenArmDriver()
driver.configure(ta.Model.wxai_v0, ta.StandardEndEffector.wxai_v0_follower, ip, False, 5.0)
driver.set_all_modes(ta.Mode.position)
print("ready", flush=True)
assert sys.stdin.readline().strip() == "go"
t0 = time.monotonic()
driver.set_arm_positions(goal, 2.0, True)
moved = time.monotonic() - t0
deadline = time.monotonic() + 3.0
while True:
    errors = [abs(q - g) for q, g in zip(driver.get_arm_positions(), goal)]
    if max(errors) < tolerance or time.monotonic() > deadline:
        break
    time.sleep(0.01)
result = {"ip": ip, "move_s": moved, "settled_s": time.monotonic() - t0, "errors": errors}
driver.cleanup()
print(json.dumps(result), flush=True)
"""


def worker(ip: str, goal: list[float]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", WORKER, ip, json.dumps(goal), str(TOLERANCE)],
        cwd=REPO,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def expect_line(process: subprocess.Popen[str], what: str) -> str:
    assert process.stdout is not None
    line = process.stdout.readline()  # the worker's own timeouts bound this wait
    if not line:
        process.wait(5.0)
        assert process.stderr is not None
        raise AssertionError(f"worker exited ({process.returncode}) before {what}:\n"
                             f"{process.stderr.read()[-3000:]}")  # fmt: skip
    return line.strip()


def test_four_arms_four_vendor_drivers_at_once(
    start_emulator: Callable[..., Emulator],
) -> None:
    extra = free_loopbacks(ARMS - 1)
    emu = start_emulator(*[a for ip in extra for a in ("--arm-ip", ip)])
    ips = [emu.ip, *extra]
    reply = emu.lab("status")
    assert [a["ip"] for a in reply["arms"]] == ips

    workers: list[subprocess.Popen[str]] = []
    try:
        for ip, goal in zip(ips, GOALS, strict=True):  # configure one after the other
            workers.append(worker(ip, goal))
            assert expect_line(workers[-1], "configuring") == "ready"
        emu.lab("status", reset_timing=True)
        t0 = time.monotonic()
        for w in workers:
            assert w.stdin is not None
            w.stdin.write("go\n")
            w.stdin.flush()
        results: list[dict[str, Any]] = [json.loads(expect_line(w, "reaching")) for w in workers]
        elapsed = time.monotonic() - t0
        status = emu.lab("status")
        for w in workers:
            assert w.wait(WORKER_TIMEOUT_S) == 0
    finally:
        for w in workers:
            if w.poll() is None:
                w.kill()
                w.wait(5.0)

    timing = status["timing"]
    print(
        f"\nfour arms, four vendor drivers, {elapsed:.2f} s of moving: "
        f"{timing['ticks']} ticks in {timing['elapsed_s']:.2f} s, {timing['missed']} missed; "
        f"lateness p50 {timing['lateness_ms_p50']:.3f} p99 {timing['lateness_ms_p99']:.3f} max "
        f"{timing['lateness_ms_max']:.3f} ms; stalls p99 {timing['stall_ms_p99']:.1f} max "
        f"{timing['stall_ms_max']:.1f} ms over {timing['samples']} wake-ups"
    )
    for result, arm in zip(results, status["arms"], strict=True):
        d = arm["datagrams"]
        print(
            f"  {result['ip']}: moved in {result['move_s']:.2f} s, settled at "
            f"{result['settled_s']:.2f} s, max |e| {max(result['errors']):.4f} rad; "
            f"datagrams in {d['in']}, out {d['out']}; firmware ticks {arm['firmware']['ticks']}"
        )
    for result, arm in zip(results, status["arms"], strict=True):
        assert max(result["errors"]) < TOLERANCE, result
        assert arm["error_state"] == "none"
        assert result["ip"] == arm["ip"]
    # Late wake-ups run the ticks they missed, so the physics keeps real time on average
    # (how late is reported above; on a loaded 2-vCPU machine four arms miss many ticks).
    assert timing["ticks"] == pytest.approx(timing["elapsed_s"] * 500, rel=0.05), timing
