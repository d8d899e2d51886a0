"""The lesson's sweep table, reproduced over UDP in virtual time and asserted from its JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest

from client.__main__ import main as client_main
from client.control import dlqr
from client.experiments.joint_model import ARM_JOINT_STEP
from client.experiments.sweep import DOUBLE_INTEGRATOR_STEP, SweepSettings, resolved

LESSON = {  # R: (K, settle_s, peak_u, critical_delay_ms), as printed in the lesson
    0.25: ((38.2, 8.9), 1.05, 1.9, 120),
    0.015625: ((145.1, 18.5), 0.52, 7.3, 60),
    0.0009765625: ((503.9, 40.5), 0.24, 25.2, 30),
}


@pytest.mark.slow
async def test_sweep_reproduces_the_lesson_table(emulator, tmp_path) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "sweep.json"
    rrd = tmp_path / "sweep"
    async with emulator("--plant", "double-integrator", "--clock", "virtual") as daemon:
        host, (lab_host, lab_port) = daemon.arms[0].ip, daemon.lab_address
        # The CLI owns its event loop; run it in a thread so this loop keeps serving the daemon.
        import asyncio

        await asyncio.to_thread(
            client_main,
            [
                "sweep",
                "--host",
                host,
                "--lab-host",
                lab_host,
                "--lab-port",
                str(lab_port),
                "--json",
                str(out),
                "--save",
                str(rrd),
            ],
        )
    result = json.loads(out.read_text())
    rows = {row["R"]: row for row in result["rows"]}
    for r, (K, settle, peak, critical) in LESSON.items():
        row = rows[r]
        assert tuple(round(k, 1) for k in row["K"]) == K
        assert round(row["settle_s"], 2) == settle
        assert round(row["peak_u"], 1) == peak
        assert row["critical_delay_ms"] == critical
        assert row["critical_delay_ms_analytic"] == critical
    bryson = rows[0.015625]
    assert round(bryson["wn_rad_s"], 1) == 12.6
    assert round(bryson["zeta"], 2) == 0.77
    assert all(f.stat().st_size > 0 for f in rrd.glob("*.rrd")) and any(rrd.glob("*.rrd"))


def test_gains_agree_with_python_control() -> None:
    control = pytest.importorskip("control")
    A = np.array([[1.0, 0.01], [0.0, 1.0]])
    B = np.array([[5e-5], [0.01]])
    Q = np.diag([400.0, 1.0])
    for r in LESSON:
        K, P, _ = dlqr(A, B, Q, np.array([[r]]))
        K2, P2, _ = control.dlqr(A, B, Q, np.array([[r]]))
        np.testing.assert_allclose(K, K2, rtol=0, atol=1e-9)
        np.testing.assert_allclose(P, P2, rtol=1e-9)


def test_without_arm_joint_an_arm_sweeps_its_base_yaw_and_the_double_integrator_joint_0() -> None:
    """An arm's joint is not a double integrator: on the wxai plant or a real arm the sweep
    runs --arm-joint 0 (and its step), so `inerve-emulator & inerve-client sweep` works; on
    hardware nothing says, and a lab-less double integrator must still run the lesson."""
    plain = SweepSettings()
    di = resolved(plain, "double-integrator")
    assert (di.arm_joint, di.step) == (None, DOUBLE_INTEGRATOR_STEP)
    arm = resolved(plain, "wxai")
    assert (arm.arm_joint, arm.step) == (0, ARM_JOINT_STEP)
    assert resolved(plain, None).arm_joint is None
    asked = resolved(SweepSettings(arm_joint=1, step=0.1), "wxai")
    assert (asked.arm_joint, asked.step) == (1, 0.1)
