"""`make demo-arm` / `python -m client.arm.demo`: the coupled-arm experiments against a live
emulator — an emulator subprocess (`--plant wxai`, realtime clock, 127.0.0.1, a free lab port),
`arm hover`, `track`, `payload` and `delay` over its sockets, one table each, JSON in
runs/arm-<experiment>.json and rerun recordings (the arm in 3D, one .rrd per run) in
runs/arm-<experiment>/;
then the emulator is stopped. `DEMO_CLOCK=virtual` runs the same in lockstep virtual time.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from hostio.ports import free_port

from ..demo import ARM_IP, start_emulator, stop
from ..experiments.arm import SUBCOMMANDS
from ..experiments.arm import main as arm_main


def main(argv: list[str] | None = None) -> int:
    experiments = list(argv if argv is not None else sys.argv[1:]) or list(SUBCOMMANDS)
    unknown = set(experiments) - set(SUBCOMMANDS)
    if unknown:
        raise SystemExit(f"unknown arm experiments {sorted(unknown)}; known: {SUBCOMMANDS}")
    runs = Path("runs")
    runs.mkdir(exist_ok=True)
    clock = os.environ.get("DEMO_CLOCK", "realtime")
    lab_port = free_port()
    print(f"starting the emulator: wxai plant, {clock} clock, on {ARM_IP}", flush=True)
    proc = start_emulator(
        "--plant", "wxai", "--clock", clock, "--payload-kg", "0.2", lab_port=lab_port
    )
    code = 0
    try:
        for name in experiments:
            print(f"\n== arm {name} ==", flush=True)
            code |= arm_main(
                [
                    name,
                    "--host",
                    ARM_IP,
                    "--lab-port",
                    str(lab_port),
                    "--clock",
                    clock,
                    "--json",
                    str(runs / f"arm-{name}.json"),
                    "--save",
                    str(runs / f"arm-{name}"),
                ]
            )
    finally:
        rc = stop(proc)
        print(f"\nemulator stopped (exit code {rc})")
    return code


if __name__ == "__main__":
    sys.exit(main())
