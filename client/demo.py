"""`make demo`: an emulator (double integrator, realtime clock), the lesson's sweep over the
socket, the table, and the traces in runs/demo/ (one .rrd per run) — then the emulator is
stopped."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

ARM_IP = "127.0.0.1"
LAB_PORT = 50010


def start_emulator(*args: str, lab_port: int = LAB_PORT) -> subprocess.Popen[str]:
    """The emulator as a child process; returns once it logs its start event."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "emulator", "--arm-ip", ARM_IP, "--lab-port", str(lab_port), *args],
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stderr is not None
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stderr], [], [], 0.5)
        if ready:
            line = proc.stderr.readline()
            if '"event": "start"' in line:
                return proc
            if not line and proc.poll() is not None:
                break
    proc.kill()
    raise SystemExit(f"the emulator did not start (exit code {proc.poll()})")


def stop(proc: subprocess.Popen[str]) -> int:
    proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=5.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        return -9


def main() -> int:
    runs = Path("runs")
    runs.mkdir(exist_ok=True)
    clock = os.environ.get("DEMO_CLOCK", "realtime")
    print(f"starting the emulator: double-integrator plant, {clock} clock, on {ARM_IP}", flush=True)
    proc = start_emulator("--plant", "double-integrator", "--clock", clock)
    try:
        from client.__main__ import main as client_main

        code = client_main(
            [
                "sweep",
                "--host",
                ARM_IP,
                "--lab-port",
                str(LAB_PORT),
                "--clock",
                clock,
                "--json",
                str(runs / "demo.json"),
                "--save",
                str(runs / "demo"),
            ]
        )
    finally:
        rc = stop(proc)
        print(f"emulator stopped (exit code {rc})")
    result = json.loads((runs / "demo.json").read_text())
    print(f"JSON: {runs / 'demo.json'}; {len(result['rows'])} rows")
    return code


if __name__ == "__main__":
    sys.exit(main())
