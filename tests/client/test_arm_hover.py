"""`arm hover` over UDP in virtual time: the 6×12 LQR and six PD loops against a shoulder step.

The hover result, as measured (docs/arm-control.md explains it with these numbers): the
LQR holds the shoulder at least as tightly, but its peak error on the *other* joints is not
lower — its cost spends the wrist pitch's tolerance to help the shoulder, a static choice the
linear model predicts, while the PD loops' coupling kick is transient and the plant's friction
swallows it.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from client.arm.meshes import mesh_folder
from client.experiments.arm import main as arm_main

rerun_chunk = pytest.importorskip("rerun.chunk")

Emulator = Callable[..., Any]
"""The conftest fixture: `async with emulator(*argv) as daemon`."""


async def test_hover_against_a_shoulder_step(emulator: Emulator, tmp_path: Path) -> None:
    out, rrd = tmp_path / "hover.json", tmp_path / "hover"
    async with emulator("--plant", "wxai", "--clock", "virtual", "--payload-kg", "0.2") as daemon:
        host, (lab_host, lab_port) = daemon.arms[0].ip, daemon.lab_address
        argv = ["hover", "--host", host, "--lab-host", lab_host, "--lab-port", str(lab_port)]
        argv += ["--json", str(out), "--save", str(rrd)]
        code = await asyncio.to_thread(arm_main, argv)
    result = json.loads(out.read_text())
    assert code == 0, [c for c in result["checks"] if not c["passed"]]  # its own checks held
    rows = {row["controller"]: row for row in result["rows"]}
    assert set(rows) == {"lqr", "pd", "vendor"}
    assert result["design"]["controllable"]
    assert result["design"]["lqr"]["coupling_ratio"] > 0.2
    assert result["disturbance"]["injected"].startswith("lab disturbance op")
    for row in rows.values():
        assert not row["limit_hit"], row["limits"]
        assert row["settle_s"] is not None and row["settle_s"] < 1.0
        assert row["peak_effort_ratio"] < 0.5
    lqr, pd = rows["lqr"], rows["pd"]
    shoulder = result["disturbance"]["joint"]
    # The step moved the shoulder (1 N·m against about 0.45 N·m of dry friction) ...
    assert 0.003 < lqr["peak_deviation_rad"][shoulder] < 0.02
    # ... and the LQR holds it at least as tightly as the PD loops.
    assert lqr["peak_deviation_rad"][shoulder] <= pd["peak_deviation_rad"][shoulder]
    # The other joints: the LQR's gain moves the wrist pitch (joint 3) on purpose: its static
    # response to the step, on the model, is a few mrad there; the PD loops' is not.
    assert lqr["peak_deviation_other_joint"] == 3
    assert lqr["predicted_static_rad"][3] > 0.003
    assert abs(pd["predicted_static_rad"][3]) < 0.0015
    assert 0.5 < lqr["peak_deviation_rad"][3] / lqr["predicted_static_rad"][3] < 1.5
    # So the LQR's peak on the other joints is the larger one (documented, not hidden).
    assert lqr["peak_deviation_other_rad"] > pd["peak_deviation_other_rad"]
    # The elbow's dry friction (about 1.1 N·m at this load) holds it for every controller.
    for row in rows.values():
        assert row["peak_deviation_rad"][2] < 0.001
    # Every run is a recording with the arm in 3D (a transform per link, per tick).
    files = sorted(rrd.glob("*.rrd"))
    assert len(files) == 3
    for path in files:
        reader = rerun_chunk.RrdReader(str(path))
        (store,) = reader.recordings()
        entities = {c.entity_path for c in reader.stream(store=store).to_chunks()}
        if mesh_folder() is None:  # the stick figure
            assert "/arm/base_link/link_1/link_2/link_3/link_4/link_5/link_6" in entities
            assert "/arm_ref/base_link/link_1" in entities
        else:  # the model in its meshes, both arms posed per tick
            assert "/arm_mesh/wxai_v0/visual_geometries/link_6/geom_0" in entities
            assert "/arm_ref_mesh/joint_transforms/joint_5" in entities
        assert "/signals/effort" in entities
