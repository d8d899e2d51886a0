"""The vendor demos on `--firmware-version 1.10` with the 1.10 driver (`.venv-driver-1.10`).

The same replays as test_vendor_demos.py, run by demos_run.py in the 1.10 driver's own
interpreter (one environment holds one trossen_arm); the test answers each checkpoint after
reading the lab, then applies the same checks. A subset that keeps this under a minute:
discovery, the configuration demos whose calls 1.10 has, and two motion demos: simple_move
(gripper external effort, joint moves) and mixed_interpolation_space (Cartesian moves).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from interop_harness import Emulator, older_driver_python

pytest.importorskip(
    "trossen_arm", reason="vendor driver trossen_arm not importable (no wheel for this platform)"
)

import demos_checks as chk
from test_vendor_demos import start_two

pytestmark = pytest.mark.interop

PYTHON = older_driver_python("1.10")
SCRIPT = str(Path(__file__).with_name("demos_run.py"))
FIRMWARE = "1.10.0"


def _check(name: str, obs: dict[str, Any], watch: chk.Watch, ips: list[str]) -> None:
    if name == "arm_discovery":
        chk.check_arm_discovery(obs, ips[0], FIRMWARE)
    elif name in ("set_factory_reset_flag", "set_joint_limits"):
        getattr(chk, f"check_{name}")(obs)
    else:
        getattr(chk, f"check_{name}")(obs, watch)


DEMOS = [
    "arm_discovery",
    "configure_cleanup",
    "set_factory_reset_flag",
    "set_joint_limits",
    "set_mode",
    "joint_characteristics_finetune",
    "simple_move",
    "mixed_interpolation_space",
]


@pytest.mark.parametrize("name", DEMOS)
def test_demo_with_the_1_10_driver(start_emulator: Callable[..., Emulator], name: str) -> None:
    if not PYTHON.exists():
        pytest.skip(f"{PYTHON.parent.parent.name} not built (make driver-venvs; x86_64 only)")
    flags = ("--firmware-version", "1.10")
    if name == "configure_cleanup":
        emu = start_two(start_emulator, *flags)
    else:
        emu = start_emulator("--plant", "wxai", *flags)
    ips = chk.ips_of(emu)
    watch = chk.Watch(emu)
    obs = chk.run_in_venv(str(PYTHON), name, ips, watch, SCRIPT)
    _check(name, obs, watch, ips)
