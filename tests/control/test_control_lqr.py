"""dlqr, finite_horizon_lqr and tvlqr."""

from __future__ import annotations

import control
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from client.control import bryson, ctrb, dlqr, double_integrator, finite_horizon_lqr, tvlqr

DT = 0.01
Q_LESSON = np.diag([400.0, 1.0])

# (R, printed K) from the lesson, Q = diag(400, 1), dt = 10 ms.
LESSON_GAINS = [
    (1 / 4, (38.2, 8.9)),
    (1 / 64, (145.1, 18.5)),
    (1 / 1024, (503.9, 40.5)),
]


@pytest.mark.parametrize(("r", "printed"), LESSON_GAINS)
def test_lesson_gains_to_printed_digits(r: float, printed: tuple[float, float]) -> None:
    A, B = double_integrator(DT)
    K, P, E = dlqr(A, B, Q_LESSON, r)
    assert K.shape == (1, 2)
    assert P.shape == (2, 2)
    assert E.shape == (2,)
    assert tuple(np.round(K[0], 1)) == printed
    assert np.all(np.abs(E) < 1.0)


def test_bryson_weights_give_lesson_gain() -> None:
    A, B = double_integrator(DT)
    Q, R = bryson([0.05, 1.0], [8.0])
    K, _, _ = dlqr(A, B, Q, R)
    np.testing.assert_allclose(K, [[145.07293771, 18.51381291]], rtol=1e-9)


@pytest.mark.parametrize(("r", "printed"), LESSON_GAINS)
def test_lesson_matches_python_control(r: float, printed: tuple[float, float]) -> None:
    A, B = double_integrator(DT)
    K, P, E = dlqr(A, B, Q_LESSON, r)
    Kc, Pc, Ec = control.dlqr(A, B, Q_LESSON, r)
    np.testing.assert_allclose(K, Kc, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(P, Pc, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.sort_complex(E), np.sort_complex(Ec), rtol=1e-9, atol=1e-9)


def test_scalar_and_matrix_r_agree() -> None:
    A, B = double_integrator(DT)
    K1, P1, _ = dlqr(A, B, Q_LESSON, 1 / 64)
    K2, P2, _ = dlqr(A, B, Q_LESSON, np.array([[1 / 64]]))
    np.testing.assert_array_equal(K1, K2)
    np.testing.assert_array_equal(P1, P2)


def test_dare_residual_and_gain_formula() -> None:
    A, B = double_integrator(DT)
    R = np.array([[1 / 64]])
    K, P, E = dlqr(A, B, Q_LESSON, R)
    residual = A.T @ P @ A - P - A.T @ P @ B @ np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    residual += Q_LESSON
    assert np.max(np.abs(residual)) < 1e-8 * np.max(np.abs(P))
    np.testing.assert_allclose(K, np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A), rtol=1e-12)
    np.testing.assert_allclose(
        np.sort_complex(E), np.sort_complex(np.linalg.eigvals(A - B @ K)), rtol=1e-12
    )
    np.testing.assert_allclose(P, P.T, rtol=0, atol=0)


@pytest.mark.parametrize("scale", [10.0, 0.1, 1e3])
def test_scaling_q_and_r_leaves_k_unchanged(scale: float) -> None:
    A, B = double_integrator(DT)
    K, P, E = dlqr(A, B, Q_LESSON, 1 / 64)
    Ks, Ps, Es = dlqr(A, B, scale * Q_LESSON, scale / 64)
    np.testing.assert_allclose(Ks, K, rtol=1e-9)
    np.testing.assert_allclose(Ps, scale * P, rtol=1e-9)
    np.testing.assert_allclose(np.sort_complex(Es), np.sort_complex(E), rtol=1e-9)


@st.composite
def stabilisable_problems(
    draw: st.DrawFn,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Random controllable (A, B) with positive-definite Q and R."""
    n = draw(st.integers(min_value=1, max_value=4))
    m = draw(st.integers(min_value=1, max_value=2))
    A = draw(arrays(np.float64, (n, n), elements=st.floats(-1.5, 1.5)))
    B = draw(arrays(np.float64, (n, m), elements=st.floats(-1.0, 1.0)))
    C = ctrb(A, B)
    s = np.linalg.svd(C, compute_uv=False)
    assume(s[-1] > 1e-3 * max(1.0, s[0]))
    Lq = draw(arrays(np.float64, (n, n), elements=st.floats(-1.0, 1.0)))
    Lr = draw(arrays(np.float64, (m, m), elements=st.floats(-1.0, 1.0)))
    return A, B, Lq @ Lq.T + 0.1 * np.eye(n), Lr @ Lr.T + 0.5 * np.eye(m)


@settings(max_examples=80, deadline=None)
@given(stabilisable_problems())
def test_random_systems_match_python_control(
    problem: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
) -> None:
    A, B, Q, R = problem
    K, P, E = dlqr(A, B, Q, R)
    Kc, Pc, Ec = control.dlqr(A, B, Q, R)
    tol = 1e-9 * max(1.0, float(np.max(np.abs(Pc))))
    np.testing.assert_allclose(K, Kc, rtol=1e-9, atol=tol)
    np.testing.assert_allclose(P, Pc, rtol=1e-9, atol=tol)
    np.testing.assert_allclose(np.sort_complex(E), np.sort_complex(Ec), rtol=1e-9, atol=1e-9)
    assert np.max(np.abs(E)) < 1.0


@settings(max_examples=40, deadline=None)
@given(stabilisable_problems(), st.floats(min_value=1e-3, max_value=1e3))
def test_random_scaling_invariance(
    problem: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], scale: float
) -> None:
    A, B, Q, R = problem
    K, P, _ = dlqr(A, B, Q, R)
    Ks, Ps, _ = dlqr(A, B, scale * Q, scale * R)
    np.testing.assert_allclose(Ks, K, rtol=1e-7, atol=1e-7 * max(1.0, float(np.max(np.abs(K)))))
    np.testing.assert_allclose(Ps, scale * P, rtol=1e-7, atol=1e-7 * scale * np.max(np.abs(P)))


def test_cross_weight_matches_python_control() -> None:
    A, B = double_integrator(DT)
    N = np.array([[0.5], [0.1]])
    K, P, E = dlqr(A, B, Q_LESSON, 1 / 64, N)
    Kc, Pc, Ec = control.dlqr(A, B, Q_LESSON, 1 / 64, N)
    np.testing.assert_allclose(K, Kc, rtol=1e-9)
    np.testing.assert_allclose(P, Pc, rtol=1e-9)
    np.testing.assert_allclose(np.sort_complex(E), np.sort_complex(Ec), rtol=1e-9)


def test_unstabilisable_system_raises_linalg_error() -> None:
    # Mode at 2 is unstable and not reachable from the input.
    A = np.diag([0.5, 2.0])
    B = np.array([[1.0], [0.0]])
    with pytest.raises(np.linalg.LinAlgError, match="stabilisable"):
        dlqr(A, B, np.eye(2), 1.0)


def test_finite_horizon_converges_to_dlqr() -> None:
    A, B = double_integrator(DT)
    K, P, _ = dlqr(A, B, Q_LESSON, 1 / 64)
    Ks, Ps = finite_horizon_lqr(A, B, Q_LESSON, 1 / 64, 2000)
    assert len(Ks) == 2000
    assert len(Ps) == 2001
    np.testing.assert_allclose(Ks[0], K, rtol=1e-9)
    np.testing.assert_allclose(Ps[0], P, rtol=1e-9)
    np.testing.assert_array_equal(Ps[-1], Q_LESSON)  # default Qf = Q
    # Far from the horizon the gain is already the stationary one; near it, not.
    assert np.max(np.abs(Ks[1000] - K)) < 1e-9 * np.max(np.abs(K))
    assert np.max(np.abs(Ks[-1] - K)) > 1.0


@settings(max_examples=30, deadline=None)
@given(stabilisable_problems())
def test_random_finite_horizon_converges(
    problem: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
) -> None:
    A, B, Q, R = problem
    K, P, _ = dlqr(A, B, Q, R)
    Ks, Ps = finite_horizon_lqr(A, B, Q, R, 3000, Qf=np.zeros_like(Q))
    scale = max(1.0, float(np.max(np.abs(P))))
    np.testing.assert_allclose(Ps[0], P, rtol=1e-6, atol=1e-6 * scale)
    np.testing.assert_allclose(Ks[0], K, rtol=1e-6, atol=1e-6 * max(1.0, float(np.max(abs(K)))))


def _batch_optimum(
    As: list[np.ndarray],
    Bs: list[np.ndarray],
    Qs: list[np.ndarray],
    Rs: list[np.ndarray],
    Qf: np.ndarray,
    x0: np.ndarray,
) -> np.ndarray:
    """Solve the finite-horizon LQ problem as one least-squares problem in U.

    Independent of the Riccati recursion: stack X = Sx x0 + Su U (x_0 .. x_N) and
    minimise ||W (Sx x0 + Su U)||^2 + ||V U||^2 with W' W = blkdiag(Q_k, Qf) and
    V' V = blkdiag(R_k) by QR-based least squares.
    """
    N = len(As)
    n, m = Bs[0].shape
    Sx = np.zeros(((N + 1) * n, n))
    Su = np.zeros(((N + 1) * n, N * m))
    Sx[:n] = np.eye(n)
    for k in range(N):
        rows, prev = slice((k + 1) * n, (k + 2) * n), slice(k * n, (k + 1) * n)
        Sx[rows] = As[k] @ Sx[prev]
        Su[rows] = As[k] @ Su[prev]
        Su[rows, k * m : (k + 1) * m] += Bs[k]
    W = np.zeros(((N + 1) * n, (N + 1) * n))
    for k, Qk in enumerate([*Qs, Qf]):
        W[k * n : (k + 1) * n, k * n : (k + 1) * n] = _sqrt_psd(Qk)
    V = np.zeros((N * m, N * m))
    for k in range(N):
        V[k * m : (k + 1) * m, k * m : (k + 1) * m] = _sqrt_psd(Rs[k])
    lhs = np.vstack([W @ Su, V])
    rhs = -np.concatenate([W @ Sx @ x0, np.zeros(N * m)])
    U = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
    return U.reshape(N, m)


def _sqrt_psd(M: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eigh(M)
    return (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T


def _cost(
    As: list[np.ndarray],
    Bs: list[np.ndarray],
    Qs: list[np.ndarray],
    Rs: list[np.ndarray],
    Qf: np.ndarray,
    x0: np.ndarray,
    U: np.ndarray,
) -> float:
    """J = x_N' Qf x_N + sum_k x_k' Q_k x_k + u_k' R_k u_k for an open-loop sequence U."""
    x, J = x0, 0.0
    for k in range(len(As)):
        J += float(x @ Qs[k] @ x + U[k] @ Rs[k] @ U[k])
        x = As[k] @ x + Bs[k] @ U[k]
    return J + float(x @ Qf @ x)


def _policy_inputs(
    As: list[np.ndarray], Bs: list[np.ndarray], Ks: list[np.ndarray], x0: np.ndarray
) -> np.ndarray:
    x, us = x0, []
    for k in range(len(As)):
        u = -Ks[k] @ x
        us.append(u)
        x = As[k] @ x + Bs[k] @ u
    return np.array(us)


def test_tvlqr_along_a_pendulum_swing_matches_batch_optimum() -> None:
    # Linearisation of a pendulum (theta'' = -(g/l) sin theta + u) along a swing.
    dt, N = 0.02, 40
    thetas = np.linspace(0.3, 2.5, N)
    As = [np.array([[1.0, dt], [-9.81 * np.cos(th) * dt, 1.0]]) for th in thetas]
    Bs = [np.array([[0.0], [dt]]) for _ in thetas]
    Qs = [np.diag([10.0 + k, 1.0]) for k in range(N)]
    Rs = [np.array([[0.1 + 0.01 * k]]) for k in range(N)]
    Qf = np.diag([100.0, 10.0])
    x0 = np.array([0.1, -0.2])

    Ks, Ps = tvlqr(As, Bs, Qs, Rs, Qf)
    assert len(Ks) == N
    assert len(Ps) == N + 1
    np.testing.assert_array_equal(Ps[N], Qf)

    U_star = _batch_optimum(As, Bs, Qs, Rs, Qf, x0)
    U_policy = _policy_inputs(As, Bs, Ks, x0)
    np.testing.assert_allclose(U_policy, U_star, rtol=1e-8, atol=1e-10)
    J_star = _cost(As, Bs, Qs, Rs, Qf, x0, U_star)
    assert x0 @ Ps[0] @ x0 == pytest.approx(J_star, rel=1e-10)


@settings(max_examples=40, deadline=None)
@given(stabilisable_problems(), st.integers(min_value=1, max_value=12), st.data())
def test_random_time_varying_matches_batch_optimum(
    problem: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    N: int,
    data: st.DataObject,
) -> None:
    A, B, Q, R = problem
    n = B.shape[0]
    jitter = data.draw(arrays(np.float64, (N, n, n), elements=st.floats(-0.3, 0.3)))
    As = [A + jitter[k] for k in range(N)]
    Bs = [B * (1.0 + 0.1 * k) for k in range(N)]
    x0 = data.draw(arrays(np.float64, (n,), elements=st.floats(-1.0, 1.0)))
    Qs, Rs, Qf = [Q] * N, [R] * N, 2.0 * Q
    Ks, Ps = tvlqr(As, Bs, Qs, R, Qf)
    J_policy = _cost(As, Bs, Qs, Rs, Qf, x0, _policy_inputs(As, Bs, Ks, x0))
    J_batch = _cost(As, Bs, Qs, Rs, Qf, x0, _batch_optimum(As, Bs, Qs, Rs, Qf, x0))
    scale = max(1.0, J_batch)
    # x0' P0 x0 is the cost the gains actually achieve ...
    assert x0 @ Ps[0] @ x0 == pytest.approx(J_policy, rel=1e-9, abs=1e-12)
    # ... and no open-loop sequence found by least squares does better.
    assert J_policy <= J_batch + 1e-9 * scale
    assert J_policy == pytest.approx(J_batch, rel=1e-6, abs=1e-12)
    for P in Ps:
        np.testing.assert_array_equal(P, P.T)
        assert np.min(np.linalg.eigvalsh(P)) > -1e-9 * max(1.0, float(np.max(np.abs(P))))


def test_tvlqr_with_constant_sequences_equals_finite_horizon() -> None:
    A, B = double_integrator(DT)
    Qf = np.diag([1000.0, 5.0])
    Ks, Ps = finite_horizon_lqr(A, B, Q_LESSON, 1 / 64, 25, Qf=Qf)
    Kt, Pt = tvlqr(np.stack([A] * 25), [B] * 25, [Q_LESSON] * 25, [1 / 64] * 25, Qf)
    for a, b in zip(Ks, Kt, strict=True):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(Ps, Pt, strict=True):
        np.testing.assert_array_equal(a, b)


def test_scalar_system_sequences() -> None:
    Ks, Ps = tvlqr([1.1, 1.0], [0.5, 0.5], [1.0, 1.0], [0.2, 0.2], 3.0)
    p2 = 3.0
    k1 = 0.5 * p2 * 1.0 / (0.2 + 0.25 * p2)
    p1 = 1.0 + 1.0 * p2 * (1.0 - 0.5 * k1)
    k0 = 0.5 * p1 * 1.1 / (0.2 + 0.25 * p1)
    p0 = 1.0 + 1.1 * p1 * (1.1 - 0.5 * k0)
    np.testing.assert_allclose([K.item() for K in Ks], [k0, k1], rtol=1e-14)
    np.testing.assert_allclose([P.item() for P in Ps], [p0, p1, p2], rtol=1e-14)


class TestDimensionErrors:
    A, B = double_integrator(DT)

    def test_dlqr_q_wrong_shape(self) -> None:
        with pytest.raises(ValueError, match=r"Q must have shape \(2, 2\)"):
            dlqr(self.A, self.B, np.eye(3), 1.0)

    def test_dlqr_r_wrong_shape(self) -> None:
        with pytest.raises(ValueError, match=r"R must have shape \(1, 1\)"):
            dlqr(self.A, self.B, np.eye(2), np.eye(2))

    def test_dlqr_b_wrong_rows(self) -> None:
        with pytest.raises(ValueError, match="B must have 2 rows"):
            dlqr(self.A, np.ones((3, 1)), np.eye(2), 1.0)

    def test_dlqr_n_wrong_shape(self) -> None:
        with pytest.raises(ValueError, match=r"N must have shape \(2, 1\)"):
            dlqr(self.A, self.B, np.eye(2), 1.0, np.ones((1, 2)))

    def test_dlqr_weights_checked(self) -> None:
        with pytest.raises(ValueError, match="symmetric"):
            dlqr(self.A, self.B, np.array([[1.0, 1.0], [0.0, 1.0]]), 1.0)
        with pytest.raises(ValueError, match="positive semi-definite"):
            dlqr(self.A, self.B, np.diag([1.0, -1.0]), 1.0)
        with pytest.raises(ValueError, match="positive definite"):
            dlqr(self.A, self.B, np.eye(2), 0.0)

    def test_finite_horizon_bad_n(self) -> None:
        for bad in (0, -1, 2.5, True):
            with pytest.raises(ValueError, match="N"):
                finite_horizon_lqr(self.A, self.B, np.eye(2), 1.0, bad)  # type: ignore[arg-type]

    def test_finite_horizon_bad_qf(self) -> None:
        with pytest.raises(ValueError, match="Qf"):
            finite_horizon_lqr(self.A, self.B, np.eye(2), 1.0, 5, Qf=np.eye(3))

    def test_tvlqr_length_mismatch(self) -> None:
        with pytest.raises(ValueError, match="same length"):
            tvlqr([self.A] * 3, [self.B] * 2, np.eye(2), 1.0, np.eye(2))
        with pytest.raises(ValueError, match="3 entries"):
            tvlqr([self.A] * 3, [self.B] * 3, [np.eye(2)] * 2, 1.0, np.eye(2))

    def test_tvlqr_inconsistent_shapes(self) -> None:
        with pytest.raises(ValueError):
            tvlqr([self.A, np.eye(3)], [self.B, self.B], np.eye(2), 1.0, np.eye(2))

    def test_tvlqr_empty(self) -> None:
        with pytest.raises(ValueError):
            tvlqr([], [], np.eye(2), 1.0, np.eye(2))
