"""simulate_delayed, settling_time and peak_command."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from client.control import (
    delayed_closed_loop,
    dlqr,
    double_integrator,
    peak_command,
    settling_time,
    simulate_delayed,
)

DT = 0.01
STEPS = 300
X0 = np.array([0.05, 0.0])
Q_LESSON = np.diag([400.0, 1.0])

# R, published settling time (1 % band, s), published peak command (rad/s^2).
LESSON = [
    (1 / 4, 1.05, 1.9),
    (1 / 64, 0.52, 7.3),
    (1 / 1024, 0.24, 25.2),
]


@pytest.mark.parametrize(("r", "settle", "peak"), LESSON)
def test_lesson_step_responses(r: float, settle: float, peak: float) -> None:
    A, B = double_integrator(DT)
    K, _, _ = dlqr(A, B, Q_LESSON, r)
    X, U = simulate_delayed(A, B, K, X0, STEPS)
    assert X.shape == (STEPS + 1, 2)
    assert U.shape == (STEPS, 1)
    t = np.arange(STEPS + 1) * DT
    assert settling_time(t, X[:, 0], abs(X0[0])) == pytest.approx(settle, abs=1e-9)
    assert round(peak_command(U), 1) == peak
    # The peak is the very first command, -K x0.
    assert peak_command(U) == pytest.approx(abs(K[0, 0] * X0[0]), rel=1e-12)


def test_undelayed_simulation_is_closed_loop_power() -> None:
    A, B = double_integrator(DT)
    K, _, _ = dlqr(A, B, Q_LESSON, 1 / 64)
    X, U = simulate_delayed(A, B, K, X0, 50)
    Acl = A - B @ K
    for k in (0, 1, 17, 50):
        np.testing.assert_allclose(X[k], np.linalg.matrix_power(Acl, k) @ X0, atol=1e-15)
    np.testing.assert_allclose(U, -(X[:-1] @ K.T), atol=1e-14)


@settings(max_examples=30, deadline=None)
@given(
    st.integers(min_value=0, max_value=10),
    arrays(np.float64, (2,), elements=st.floats(-1, 1)),
    st.floats(min_value=1.0, max_value=200.0),
    st.floats(min_value=0.5, max_value=30.0),
)
def test_simulation_matches_augmented_closed_loop(
    d: int, x0: np.ndarray, kp: float, kd: float
) -> None:
    A, B = double_integrator(DT)
    K = np.array([[kp, kd]])
    X, U = simulate_delayed(A, B, K, x0, 40, d=d)
    Acl = delayed_closed_loop(A, B, K, d)
    z = np.concatenate([x0, np.zeros(d)])
    for k in range(40):
        np.testing.assert_allclose(X[k], z[:2], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(U[k], -K @ z[:2], rtol=1e-9, atol=1e-12)
        z = Acl @ z
    np.testing.assert_allclose(X[40], z[:2], rtol=1e-9, atol=1e-12)


def test_buffer0_is_applied_first_oldest_first() -> None:
    A, B = double_integrator(DT)
    zero = np.zeros((1, 2))
    X, U = simulate_delayed(A, B, zero, [0.0, 0.0], 4, d=3, buffer0=[1.0, 2.0, 3.0])
    np.testing.assert_array_equal(U, np.zeros((4, 1)))
    # Velocity integrates the applied accelerations 1, 2, 3, then 0.
    np.testing.assert_allclose(X[:, 1], [0.0, 0.01, 0.03, 0.06, 0.06], atol=1e-15)


def test_delay_postpones_the_response() -> None:
    A, B = double_integrator(DT)
    K, _, _ = dlqr(A, B, Q_LESSON, 1 / 64)
    X, U = simulate_delayed(A, B, K, X0, 5, d=3)
    np.testing.assert_array_equal(X[:4], np.tile(X0, (4, 1)))
    assert X[4, 1] < 0.0
    np.testing.assert_allclose(U[:4], np.tile(-K @ X0, (4, 1)))


def test_settling_time_non_uniform_times() -> None:
    t = np.array([10.0, 10.1, 10.35, 10.4, 11.0, 12.5])
    pos = np.array([1.0, 0.5, 0.009, 0.02, 0.005, -0.001])
    assert settling_time(t, pos, 1.0) == pytest.approx(1.0)  # from t[0] to 11.0
    assert settling_time(t, pos, 1.0, frac=0.05) == pytest.approx(0.35)


def test_settling_time_edge_cases() -> None:
    t = np.arange(5) * 0.1
    assert settling_time(t, [0.0, 0.0, 0.0, 0.0, 0.0], 1.0) == 0.0
    assert settling_time(t, [1.0, 0.0, 0.0, 0.0, 0.5], 1.0) == math.inf
    # Exactly on the band edge counts as outside ("stays below").
    assert settling_time(t, [1.0, 0.01, 0.0, 0.0, 0.0], 1.0) == pytest.approx(0.2)


def test_settling_time_diverging_loop_never_settles() -> None:
    A, B = double_integrator(DT)
    K, _, _ = dlqr(A, B, Q_LESSON, 1 / 64)
    X, _ = simulate_delayed(A, B, K, X0, STEPS, d=8)
    t = np.arange(STEPS + 1) * DT
    assert settling_time(t, X[:, 0], 0.05) == math.inf


def test_peak_command_shapes() -> None:
    assert peak_command([1.0, -3.0, 2.0]) == 3.0
    assert peak_command([[1.0, -4.0], [2.0, 0.5]]) == 4.0


class TestErrors:
    A, B = double_integrator(DT)
    K = np.array([[145.0, 18.5]])

    def test_x0_shape(self) -> None:
        with pytest.raises(ValueError, match=r"x0 must have shape \(2,\)"):
            simulate_delayed(self.A, self.B, self.K, [0.05, 0.0, 0.0], 10)

    def test_k_shape(self) -> None:
        with pytest.raises(ValueError, match="K must have shape"):
            simulate_delayed(self.A, self.B, np.ones((1, 3)), X0, 10, d=2)

    def test_buffer_shape(self) -> None:
        with pytest.raises(ValueError, match=r"buffer0 must have shape \(2, 1\)"):
            simulate_delayed(self.A, self.B, self.K, X0, 10, d=2, buffer0=[1.0])

    def test_bad_steps_and_delay(self) -> None:
        with pytest.raises(ValueError, match="steps"):
            simulate_delayed(self.A, self.B, self.K, X0, -1)
        with pytest.raises(ValueError, match="d must"):
            simulate_delayed(self.A, self.B, self.K, X0, 10, d=-2)

    def test_settling_time_errors(self) -> None:
        with pytest.raises(ValueError, match="same length"):
            settling_time([0.0, 0.1], [1.0, 0.5, 0.1], 1.0)
        with pytest.raises(ValueError, match="non-decreasing"):
            settling_time([0.0, 0.2, 0.1], [1.0, 0.5, 0.1], 1.0)
        with pytest.raises(ValueError, match="x0_mag"):
            settling_time([0.0, 0.1], [1.0, 0.5], 0.0)
        with pytest.raises(ValueError, match="frac"):
            settling_time([0.0, 0.1], [1.0, 0.5], 1.0, frac=-0.1)
        with pytest.raises(ValueError, match="1-D"):
            settling_time(np.zeros((2, 2)), np.zeros((2, 2)), 1.0)

    def test_peak_command_errors(self) -> None:
        with pytest.raises(ValueError, match="non-empty"):
            peak_command([])
        with pytest.raises(ValueError, match="non-finite"):
            peak_command([1.0, np.nan])
