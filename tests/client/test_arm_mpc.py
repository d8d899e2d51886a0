"""`arm mpc` over UDP in virtual time: the 6×12 LQR against MPC on a 1.5 rad shoulder move.

The LQR asks 2.5× effort_max; clipped, it overspeeds the shoulder and the controller latches a
joint-limit error. MPC on the same model, within the effort and velocity limits, completes it.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from client.experiments.arm import main as arm_main

Emulator = Callable[..., Any]


async def test_mpc_completes_the_move_the_clipped_lqr_cannot(
    emulator: Emulator, tmp_path: Path
) -> None:
    out = tmp_path / "arm-mpc.json"
    async with emulator("--plant", "wxai", "--clock", "virtual", "--payload-kg", "0.2") as daemon:
        host, (lab_host, lab_port) = daemon.arms[0].ip, daemon.lab_address
        argv = ["mpc", "--host", host, "--lab-host", lab_host, "--lab-port", str(lab_port)]
        await asyncio.to_thread(arm_main, [*argv, "--json", str(out)])
    result = json.loads(out.read_text())
    assert result["lqr_asks_effort_ratio"] > 2.0
    rows = {row["controller"]: row for row in result["rows"]}
    lqr, mpc = rows["lqr"], rows["mpc"]
    v_max = result["velocity_max"][1]
    # The clipped LQR: at effort_max, then past velocity_max, and the controller stops it.
    assert lqr["ticks_at_effort_max"] > 0
    assert lqr["limits"]["error_state"] == "joint_limit_exceeded"
    assert 1 in lqr["limits"]["velocity_over"]
    assert lqr["settle_s"] is None
    # MPC uses the whole effort budget, never beyond it, stays under velocity_max, and settles.
    assert mpc["ticks_at_effort_max"] > 0 and mpc["peak_effort_ratio"] <= 1.0 + 1e-6
    assert mpc["limits"]["error_state"] == "none" and not mpc["limits"]["velocity_over"]
    assert max(mpc["peak_velocity_rad_s"]) < v_max
    assert mpc["settle_s"] is not None and mpc["settle_s"] < 2.0
    assert mpc["solve_ms"]["p50"] > 0
