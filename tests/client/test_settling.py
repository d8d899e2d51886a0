"""One settling time for the whole client, the same as python-control's `step_info`."""

from __future__ import annotations

import numpy as np
import pytest

from client.arm.metrics import settling_time as arm_settling_time
from client.control import c2d_zoh, double_integrator, settling_time, simulate_delayed
from client.experiments.lesson import bryson_design
from client.experiments.metrics import settling_time as step_settling_time

STEP = 0.05


def lesson_step(K: np.ndarray, steps: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """(t, q) of the lesson's 0.05 rad step, simulated on the exact ZOH double integrator."""
    A, B = c2d_zoh(*double_integrator(), 0.01)
    X, _ = simulate_delayed(A, B, K, np.array([-STEP, 0.0]), steps)
    return 0.01 * np.arange(steps + 1), X[:, 0] + STEP


@pytest.mark.parametrize("r", [0.25, 0.015625, 0.0009765625])
def test_the_definitions_agree_with_python_control(r: float) -> None:
    control = pytest.importorskip("control")
    from client.experiments.lesson import lqr_design

    Q = np.diag([400.0, 1.0])
    K = lqr_design(Q, np.array([[r]]), 100.0).K
    t, q = lesson_step(K)
    info = control.step_info(q, T=t, yfinal=STEP, SettlingTimeThreshold=0.01)
    ours = settling_time(t, q - STEP, STEP)
    assert ours == pytest.approx(info["SettlingTime"], abs=1e-12)
    assert step_settling_time(t, q - STEP, STEP) == ours
    # The arm's form: about the final value, an absolute band (1 % of the step), per joint.
    arm = arm_settling_time(t, (q - STEP)[:, None], 0.0, t[-1] + 0.01, band=0.01 * STEP)
    assert arm == pytest.approx(ours, abs=1e-12)


def test_the_lesson_figure_is_kept() -> None:
    t, q = lesson_step(bryson_design(0.05, 1.0, 8.0, 100.0).K)
    assert round(settling_time(t, q - STEP, STEP), 2) == 0.52
