"""Delay augmentation, the delayed loop and the critical delay."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from client.control import (
    augment_cost,
    bryson,
    critical_delay_s,
    critical_delay_ticks,
    delay_augment,
    delay_independent_stable,
    delayed_closed_loop,
    dlqr,
    double_integrator,
    simulate_delayed,
    spectral_radius,
)

DT = 0.01
Q_LESSON = np.diag([400.0, 1.0])

# R, printed gain, published critical delay (s).
LESSON = [
    (1 / 4, (38.2, 8.9), 0.120),
    (1 / 64, (145.1, 18.5), 0.060),
    (1 / 1024, (503.9, 40.5), 0.030),
]


def test_augment_structure_d3() -> None:
    A = np.array([[1.0, 2.0], [3.0, 4.0]])
    B = np.array([[5.0], [6.0]])
    Aa, Ba = delay_augment(A, B, 3)
    expected_A = np.array(
        [
            [1, 2, 5, 0, 0],
            [3, 4, 6, 0, 0],
            [0, 0, 0, 1, 0],
            [0, 0, 0, 0, 1],
            [0, 0, 0, 0, 0],
        ],
        dtype=float,
    )
    np.testing.assert_array_equal(Aa, expected_A)
    np.testing.assert_array_equal(Ba, [[0], [0], [0], [0], [1]])


def test_augment_d0_is_identity_operation() -> None:
    A, B = double_integrator(DT)
    Aa, Ba = delay_augment(A, B, 0)
    np.testing.assert_array_equal(Aa, A)
    np.testing.assert_array_equal(Ba, B)


def test_augment_multi_input_blocks() -> None:
    A = np.eye(2)
    B = np.array([[1.0, 2.0], [3.0, 4.0]])
    Aa, Ba = delay_augment(A, B, 2)
    assert Aa.shape == (6, 6)
    np.testing.assert_array_equal(Aa[:2, 2:4], B)
    np.testing.assert_array_equal(Aa[2:4, 4:6], np.eye(2))
    np.testing.assert_array_equal(Aa[4:6], np.zeros((2, 6)))
    np.testing.assert_array_equal(Ba[4:6], np.eye(2))
    np.testing.assert_array_equal(Ba[:4], np.zeros((4, 2)))


@settings(max_examples=40, deadline=None)
@given(st.integers(min_value=0, max_value=6), st.data())
def test_augmented_model_is_a_fifo(d: int, data: st.DataObject) -> None:
    """Simulating (Aa, Ba) equals applying each command exactly d ticks late."""
    A = data.draw(arrays(np.float64, (2, 2), elements=st.floats(-1, 1)))
    B = data.draw(arrays(np.float64, (2, 1), elements=st.floats(-1, 1)))
    u = data.draw(arrays(np.float64, (20, 1), elements=st.floats(-1, 1)))
    Aa, Ba = delay_augment(A, B, d)
    z = np.zeros(2 + d)
    z[:2] = [0.3, -0.1]
    x = z[:2].copy()
    for k in range(20):
        applied = u[k - d] if k >= d else np.zeros(1)
        x = A @ x + B @ applied
        z = Aa @ z + Ba @ u[k]
        np.testing.assert_allclose(z[:2], x, atol=1e-12)
        # Buffer holds u_{k+1-d} .. u_k after tick k, oldest first.
        expected_buffer = [u[j, 0] if j >= 0 else 0.0 for j in range(k + 1 - d, k + 1)]
        np.testing.assert_allclose(z[2:], expected_buffer, atol=0)


def test_augment_cost() -> None:
    Qa, R = augment_cost(Q_LESSON, 1 / 64, 3)
    assert Qa.shape == (5, 5)
    np.testing.assert_array_equal(Qa[:2, :2], Q_LESSON)
    Qa[:2, :2] = 0.0
    np.testing.assert_array_equal(Qa, np.zeros((5, 5)))
    np.testing.assert_array_equal(R, [[1 / 64]])
    Qa2, R2 = augment_cost(np.eye(2), np.eye(2), 2)
    assert Qa2.shape == (6, 6)
    assert R2.shape == (2, 2)
    Qa0, _ = augment_cost(Q_LESSON, 1.0, 0)
    np.testing.assert_array_equal(Qa0, Q_LESSON)


@pytest.mark.parametrize(("r", "printed", "critical_s"), LESSON)
def test_lesson_critical_delays(r: float, printed: tuple[float, float], critical_s: float) -> None:
    A, B = double_integrator(DT)
    K, _, _ = dlqr(A, B, Q_LESSON, r)
    assert tuple(np.round(K[0], 1)) == printed
    ticks = critical_delay_ticks(A, B, K)
    assert ticks == round(critical_s / DT)
    assert critical_delay_s(A, B, K, DT) == pytest.approx(critical_s, abs=1e-12)
    # The defining property: stable at ticks - 1, diverging at ticks.
    assert spectral_radius(delayed_closed_loop(A, B, K, ticks - 1)) < 1.0
    assert spectral_radius(delayed_closed_loop(A, B, K, ticks)) >= 1.0
    # Every shorter delay is stable.
    for d in range(ticks):
        assert spectral_radius(delayed_closed_loop(A, B, K, d)) < 1.0


def test_spectral_radius_is_not_monotonic_in_delay() -> None:
    # Why critical_delay_ticks scans every d rather than bisecting.
    A, B = double_integrator(DT)
    K, _, _ = dlqr(A, B, Q_LESSON, 1 / 4)
    rho = [spectral_radius(delayed_closed_loop(A, B, K, d)) for d in range(8)]
    assert rho[5] < rho[4]
    assert rho[6] > rho[5]


def test_delayed_closed_loop_d0_is_a_minus_bk() -> None:
    A, B = double_integrator(DT)
    K, _, _ = dlqr(A, B, Q_LESSON, 1 / 64)
    np.testing.assert_allclose(delayed_closed_loop(A, B, K, 0), A - B @ K)
    np.testing.assert_allclose(delayed_closed_loop(A, B, K[0], 0), A - B @ K)  # 1-D K


def test_critical_delay_unstable_gain_and_never_unstable() -> None:
    A, B = double_integrator(DT)
    assert critical_delay_ticks(A, B, [[0.0, 0.0]]) == 0  # marginal double integrator
    assert critical_delay_ticks(A, B, [[-1.0, 0.0]]) == 0  # positive feedback
    # A stable plant with a weak gain never goes unstable (small-gain theorem).
    A_stable = np.array([[0.5]])
    assert critical_delay_ticks(A_stable, [[1.0]], [[0.1]], max_ticks=50) is None
    assert critical_delay_s(A_stable, [[1.0]], [[0.1]], DT, max_ticks=50) == math.inf


def test_delay_independent_certificate_scalar_examples() -> None:
    # L(z) = k / (z - 0.5) peaks at z = 1 with |L| = 2k.
    assert delay_independent_stable([[0.5]], [[1.0]], [[0.4]])
    assert not delay_independent_stable([[0.5]], [[1.0]], [[0.55]])
    assert critical_delay_ticks([[0.5]], [[1.0]], [[0.55]]) == 8
    assert critical_delay_ticks([[0.5]], [[1.0]], [[0.9]]) == 2
    # Marginal plants are never certified.
    A, B = double_integrator(DT)
    assert not delay_independent_stable(A, B, [[1e-6, 1e-6]])


def test_certified_loop_returns_none_without_scanning() -> None:
    # With the default max_ticks=1000 a full scan would take many minutes.
    assert critical_delay_ticks([[0.5]], [[1.0]], [[0.1]]) is None
    assert critical_delay_s([[0.5]], [[1.0]], [[0.1]], DT) == math.inf


@st.composite
def stable_loops(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = draw(st.integers(min_value=1, max_value=3))
    m = draw(st.integers(min_value=1, max_value=2))
    # Entries of a physical loop, not the floats' edge: subnormal entries make rho tiny and
    # the rescaling below overflow to inf (found by hypothesis: a generator bug, not the code's).
    A = draw(arrays(np.float64, (n, n), elements=st.floats(-1, 1, allow_subnormal=False)))
    rho = spectral_radius(A)
    if rho > 1e-6:
        A = A * draw(st.floats(min_value=0.05, max_value=0.98)) / rho
    B = draw(arrays(np.float64, (n, m), elements=st.floats(-1, 1)))
    K = draw(arrays(np.float64, (m, n), elements=st.floats(-1.5, 1.5)))
    return A, B, K


@example((np.array([[0.5, 1e-311], [1e-311, 1e-311]]), np.zeros((2, 1)), np.zeros((1, 2)))).via(
    "no loop: K = 0, B = 0, subnormal A (found by hypothesis)"
)
@settings(max_examples=150, deadline=None)
@given(stable_loops())
def test_certificate_agrees_with_frequency_sweep(loop: tuple[np.ndarray, ...]) -> None:
    A, B, K = loop
    n = A.shape[0]
    theta = np.linspace(0.0, np.pi, 2001)
    resolvent = np.exp(1j * theta)[:, None, None] * np.eye(n) - A
    L = K @ np.linalg.solve(resolvent, np.broadcast_to(B, (theta.size, *B.shape)))
    hinf = float(np.max(np.linalg.svd(L, compute_uv=False)))
    certified = delay_independent_stable(A, B, K)
    if certified:
        assert hinf < 1.0 + 1e-9
        # Small gain: every delay is stable.
        for d in (0, 1, 2, 5, 13, 40):
            assert spectral_radius(delayed_closed_loop(A, B, K, d)) < 1.0
    elif hinf < 1.0 - 1e-3:
        pytest.fail(f"||L||_inf = {hinf} < 1 but not certified")


def _lesson_design(d: int) -> tuple[np.ndarray, ...]:
    A, B = double_integrator(DT)
    Q, R = bryson([0.05, 1.0], [8.0])
    K, P, E = dlqr(A, B, Q, R)
    Aa, Ba = delay_augment(A, B, d)
    Qa, Ra = augment_cost(Q, R, d)
    Ka, Pa, Ea = dlqr(Aa, Ba, Qa, Ra)
    return A, B, Q, K, P, E, Ka, Pa, Ea


def test_augmented_lqr_stabilises_d8_where_naive_gain_diverges() -> None:
    d = 8
    A, B, _, K, _, _, Ka, _, Ea = _lesson_design(d)
    naive = spectral_radius(delayed_closed_loop(A, B, K, d))
    designed = spectral_radius(delayed_closed_loop(A, B, Ka, d))
    assert naive == pytest.approx(1.0344, abs=1e-4)
    assert naive > 1.0
    assert designed < 1.0
    assert designed == pytest.approx(max(np.abs(Ea)), rel=1e-9)


def test_augmented_lqr_is_the_predictor_gain() -> None:
    """K_a = K [A^d, A^(d-1) B, ..., A B, B]: the undelayed gain on the predicted x_{k+d}."""
    d = 8
    A, B, _, K, _, E, Ka, _, Ea = _lesson_design(d)
    predictor = np.hstack(
        [K @ np.linalg.matrix_power(A, d)]
        + [K @ np.linalg.matrix_power(A, d - 1 - i) @ B for i in range(d)]
    )
    np.testing.assert_allclose(Ka, predictor, rtol=1e-9, atol=1e-9)
    # Closed-loop spectrum: the undelayed LQR poles plus d poles at z = 0. The zero
    # eigenvalue is a d x d Jordan block, so eig() scatters it to ~eps**(1/d) ~ 1e-2.
    big = Ea[np.abs(Ea) > 0.5]
    np.testing.assert_allclose(np.sort_complex(big), np.sort_complex(E), rtol=1e-9)
    small = Ea[np.abs(Ea) <= 0.5]
    assert small.size == d
    assert np.max(np.abs(small)) < 0.05
    assert np.max(np.abs(np.poly(small))[1:]) < 1e-9  # characteristic poly ~ z^d


def test_augmented_response_is_the_undelayed_response_shifted_by_d() -> None:
    d, steps = 8, 300
    A, B, Q, K, P, _, Ka, Pa, _ = _lesson_design(d)
    x0 = np.array([0.05, 0.0])
    X, U = simulate_delayed(A, B, K, x0, steps)
    Xd, Ud = simulate_delayed(A, B, Ka, x0, steps + d, d=d)
    # Plant state: held at x0 for d ticks (zero buffer, zero velocity), then the
    # undelayed LQR trajectory exactly, d ticks late.
    np.testing.assert_allclose(Xd[: d + 1], np.tile(x0, (d + 1, 1)), atol=1e-15)
    np.testing.assert_allclose(Xd[d:], X, rtol=0, atol=1e-13)
    # Computed commands are the undelayed ones *unshifted* (they act d ticks later).
    np.testing.assert_allclose(Ud[:steps], U, rtol=0, atol=1e-11)
    # Optimal cost: d ticks of uncontrollable Q-cost, then the undelayed optimum.
    z0 = np.concatenate([x0, np.zeros(d)])
    assert z0 @ Pa @ z0 == pytest.approx(d * (x0 @ Q @ x0) + x0 @ P @ x0, rel=1e-9)


def test_shift_holds_from_the_predicted_state_when_moving() -> None:
    """With nonzero initial velocity the shifted response starts from A^d x0, not x0."""
    d, steps = 8, 200
    A, B, _, K, _, _, Ka, _, _ = _lesson_design(d)
    x0 = np.array([0.05, 0.3])
    Xd, _ = simulate_delayed(A, B, Ka, x0, steps + d, d=d)
    X_pred, _ = simulate_delayed(A, B, K, np.linalg.matrix_power(A, d) @ x0, steps)
    X_naive, _ = simulate_delayed(A, B, K, x0, steps)
    np.testing.assert_allclose(Xd[d:], X_pred, atol=1e-13)
    assert np.max(np.abs(Xd[d:] - X_naive)) > 0.1


@pytest.mark.parametrize("d", [1, 3, 8, 12])
def test_predictor_identity_holds_for_other_delays(d: int) -> None:
    A, B, _, K, _, _, Ka, _, _ = _lesson_design(d)
    predictor = np.hstack(
        [K @ np.linalg.matrix_power(A, d)]
        + [K @ np.linalg.matrix_power(A, d - 1 - i) @ B for i in range(d)]
    )
    np.testing.assert_allclose(Ka, predictor, rtol=1e-8, atol=1e-8)


class TestErrors:
    A, B = double_integrator(DT)

    @pytest.mark.parametrize("d", [-1, 1.5, "2", True, None])
    def test_bad_delay(self, d: object) -> None:
        with pytest.raises(ValueError, match="d must be a non-negative integer"):
            delay_augment(self.A, self.B, d)  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="d must be a non-negative integer"):
            augment_cost(np.eye(2), 1.0, d)  # type: ignore[arg-type]

    def test_numpy_integer_delay_accepted(self) -> None:
        Aa, _ = delay_augment(self.A, self.B, np.int64(2))  # type: ignore[arg-type]
        assert Aa.shape == (4, 4)

    def test_augment_dimension_errors(self) -> None:
        with pytest.raises(ValueError, match="B must have 2 rows"):
            delay_augment(self.A, np.ones((3, 1)), 2)
        with pytest.raises(ValueError, match="Q must be square"):
            augment_cost(np.ones((2, 3)), 1.0, 2)
        with pytest.raises(ValueError, match="R must be square"):
            augment_cost(np.eye(2), np.ones((1, 2)), 2)

    def test_gain_shape(self) -> None:
        with pytest.raises(ValueError, match=r"K must have shape \(1, 2\) or \(1, 5\)"):
            delayed_closed_loop(self.A, self.B, np.ones((1, 3)), 3)
        with pytest.raises(ValueError, match=r"K must have shape \(1, 2\)"):
            critical_delay_ticks(self.A, self.B, np.ones((1, 5)))
        with pytest.raises(ValueError, match="K must have shape"):
            critical_delay_ticks(self.A, self.B, np.ones((2, 2)))

    def test_bad_max_ticks_and_dt(self) -> None:
        K = [[145.0, 18.5]]
        with pytest.raises(ValueError, match="max_ticks"):
            critical_delay_ticks(self.A, self.B, K, max_ticks=-1)
        with pytest.raises(ValueError, match="dt"):
            critical_delay_s(self.A, self.B, K, 0.0)
