"""`python demos_run.py [--marks] DEMO IP [IP ...]`: one vendor-demo replay, one JSON result.

The interop tests run this with an older driver's interpreter (`.venv-driver-1.10`), which
holds its own trossen_arm. Output on stdout: `mark LABEL` at each checkpoint (with `--marks`
the replay then waits for a line on stdin, so the caller can read the emulator's lab first),
and last `result {json}`. Scratch files (the YAML, the log) go to a temporary directory.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import demos_config as config
import demos_motion as motion

DEMOS: dict[str, Callable[..., dict[str, Any]]] = {
    "arm_discovery": config.arm_discovery,
    "configuration_in_yaml": config.configuration_in_yaml,
    "configure_cleanup": config.configure_cleanup,
    "joint_characteristics_finetune": config.joint_characteristics_finetune,
    "set_factory_reset_flag": config.set_factory_reset_flag,
    "set_ip_method": config.set_ip_method,
    "set_joint_characteristics": config.set_joint_characteristics,
    "set_joint_limits": config.set_joint_limits,
    "set_joints": config.set_joints,
    "set_links": config.set_links,
    "set_manual_ip": config.set_manual_ip,
    "set_mode": config.set_mode,
    "set_motor_parameters": config.set_motor_parameters,
    "cartesian_external_effort": motion.cartesian_external_effort,
    "cartesian_position": motion.cartesian_position,
    "cartesian_velocity": motion.cartesian_velocity,
    "error_recovery_and_logging": motion.error_recovery_and_logging,
    "gravity_compensation": motion.gravity_compensation,
    "gravity_compensation_partial": motion.gravity_compensation_partial,
    "gripper_torque": motion.gripper_torque,
    "mixed_interpolation_space": motion.mixed_interpolation_space,
    "move": motion.move,
    "move_two": motion.move_two,
    "simple_move": motion.simple_move,
    "teleoperation": motion.teleoperation,
}
SCRATCH = {"configuration_in_yaml": ("yaml", "configurations.yaml")}
SCRATCH["error_recovery_and_logging"] = ("log", "error_recovery_and_logging.log")


def run(name: str, ips: list[str], mark: Callable[[str], None], workdir: Path) -> dict[str, Any]:
    """One replay; `workdir` receives the scratch file a demo writes in its directory."""
    kwargs: dict[str, Any] = {}
    if name in SCRATCH:
        key, filename = SCRATCH[name]
        kwargs[key] = str(workdir / filename)
    return DEMOS[name](ips, mark, **kwargs)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--marks", action="store_true", help="wait for a stdin line at each mark")
    p.add_argument("demo", choices=sorted(DEMOS))
    p.add_argument("ips", nargs="+")
    args = p.parse_args()

    def mark(label: str) -> None:
        print(f"mark {label}", flush=True)
        if args.marks:
            sys.stdin.readline()

    with tempfile.TemporaryDirectory(prefix="demo-") as tmp:
        result = run(args.demo, args.ips, mark, Path(tmp))
    print("result " + json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
