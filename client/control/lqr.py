"""Discrete-time linear-quadratic regulators (infinite, finite and time-varying horizon)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from ._validation import (
    ComplexArray,
    FloatArray,
    as_matrix,
    non_negative_int,
    positive_definite,
    positive_semidefinite,
    state_input,
)


def _riccati_step(
    a: FloatArray, b: FloatArray, q: FloatArray, r: FloatArray, p_next: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """One backward Riccati step: return ``(K_k, P_k)`` from ``P_{k+1}``."""
    bt_p = b.T @ p_next
    k: FloatArray = np.asarray(np.linalg.solve(r + bt_p @ b, bt_p @ a), dtype=np.float64)
    p = q + a.T @ p_next @ (a - b @ k)
    p_sym: FloatArray = np.asarray(0.5 * (p + p.T), dtype=np.float64)
    return k, p_sym


def dlqr(
    A: ArrayLike,
    B: ArrayLike,
    Q: ArrayLike,
    R: ArrayLike,
    N: ArrayLike | None = None,
) -> tuple[FloatArray, FloatArray, ComplexArray]:
    """Infinite-horizon discrete-time LQR, python-control / MATLAB ``dlqr`` convention.

    For ``x_{k+1} = A x_k + B u_k`` the state feedback ``u_k = -K x_k`` minimises

        J = sum_{k>=0} x_k' Q x_k + u_k' R u_k + 2 x_k' N u_k

    where ``P`` is the stabilising solution of the discrete algebraic Riccati equation

        A' P A - P - (A' P B + N) (R + B' P B)^{-1} (B' P A + N') + Q = 0,

    ``K = (R + B' P B)^{-1} (B' P A + N')`` and ``E = eig(A - B K)``. ``P`` comes from
    ``scipy.linalg.solve_discrete_are``; the optimal cost from ``x_0`` is ``x_0' P x_0``.
    Scaling ``Q``, ``R`` (and ``N``) by the same factor scales ``P`` and leaves ``K``
    unchanged.

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    Q : (n, n) array_like
        State weight, symmetric positive semi-definite.
    R : (m, m) array_like or scalar
        Input weight, symmetric positive definite. A scalar is accepted when ``m == 1``.
    N : (n, m) array_like, optional
        State/input cross weight (default zero).

    Returns
    -------
    K : (m, n) ndarray
        Optimal gain, ``u = -K x``.
    P : (n, n) ndarray
        DARE solution.
    E : (n,) complex ndarray
        Closed-loop eigenvalues, ``eig(A - B K)``.

    Raises
    ------
    ValueError
        On mismatched dimensions, non-symmetric ``Q``/``R``, ``Q`` not PSD or ``R`` not
        PD. ``numpy.linalg.LinAlgError`` (itself a ``ValueError``) if the DARE has no
        stabilising solution (``(A, B)`` not stabilisable, or an unobservable mode of
        ``(Q, A)`` on the unit circle).
    """
    a, b, n, m = state_input(A, B)
    q = positive_semidefinite(Q, "Q", n)
    r = positive_definite(R, "R", m)
    s: FloatArray | None = None
    if N is not None:
        s = as_matrix(N, "N")
        if s.shape != (n, m):
            raise ValueError(f"N must have shape ({n}, {m}), got {s.shape}")
    try:
        p = scipy.linalg.solve_discrete_are(a, b, q, r, s=s)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise np.linalg.LinAlgError(
            f"dlqr: no stabilising DARE solution ({exc}); is (A, B) stabilisable and "
            "(Q, A) free of unobservable modes on the unit circle?"
        ) from exc
    p = 0.5 * (p + p.T)
    cross = b.T @ p @ a if s is None else b.T @ p @ a + s.T
    k: FloatArray = np.linalg.solve(r + b.T @ p @ b, cross)
    e: ComplexArray = np.linalg.eigvals(a - b @ k).astype(np.complex128)
    return k, p, e


def tvlqr(
    As: ArrayLike,
    Bs: ArrayLike,
    Qs: ArrayLike,
    Rs: ArrayLike,
    Qf: ArrayLike,
) -> tuple[list[FloatArray], list[FloatArray]]:
    """Finite-horizon, time-varying discrete LQR by backward Riccati recursion.

    For ``x_{k+1} = A_k x_k + B_k u_k``, ``k = 0..N-1`` (e.g. a linearisation along a
    nominal trajectory, with ``x`` and ``u`` the deviations from it), the time-varying
    feedback ``u_k = -K_k x_k`` minimises

        J = x_N' Qf x_N + sum_{k=0}^{N-1} x_k' Q_k x_k + u_k' R_k u_k.

    Starting from ``P_N = Qf`` the recursion, for ``k = N-1, ..., 0``, is

        K_k = (R_k + B_k' P_{k+1} B_k)^{-1} B_k' P_{k+1} A_k
        P_k = Q_k + A_k' P_{k+1} (A_k - B_k K_k)

    and the optimal cost-to-go from ``x_k`` is ``x_k' P_k x_k``.

    Parameters
    ----------
    As : sequence of N (n, n) array_like
        A list/tuple of matrices or an (N, n, n) array; N plain numbers are read as
        1x1 matrices (a scalar system).
    Bs : sequence of N (n, m) array_like
        Same forms as ``As``.
    Qs : sequence of N (n, n) array_like, or one (n, n) matrix used at every step
        Symmetric positive semi-definite stage weights.
    Rs : sequence of N (m, m) array_like, or one (m, m) matrix or scalar used at every
        step. Symmetric positive definite; a 1-D sequence of N numbers means per-step
        scalar weights.
    Qf : (n, n) array_like
        Terminal weight, symmetric positive semi-definite.

    Returns
    -------
    Ks : list of N (m, n) ndarrays
        ``[K_0, ..., K_{N-1}]``.
    Ps : list of N+1 (n, n) ndarrays
        ``[P_0, ..., P_N]`` with ``P_N = Qf``.

    Raises
    ------
    ValueError
        If the sequences differ in length, any matrix has the wrong shape, or a weight
        is not symmetric / (semi-)definite as required.
    """
    a_seq = _per_step(As, "As")
    horizon = len(a_seq)
    b_seq = _per_step(Bs, "Bs")
    if len(b_seq) != horizon:
        raise ValueError(f"As and Bs must have the same length, got {horizon} and {len(b_seq)}")
    if horizon == 0:
        raise ValueError("As must contain at least one matrix (use N >= 1)")
    _, _, n, m = state_input(a_seq[0], b_seq[0])
    checked_a: list[FloatArray] = []
    checked_b: list[FloatArray] = []
    for k, (a_k, b_k) in enumerate(zip(a_seq, b_seq, strict=True)):
        a_m = as_matrix(a_k, f"As[{k}]")
        b_m = as_matrix(b_k, f"Bs[{k}]")
        if a_m.shape != (n, n):
            raise ValueError(f"As[{k}] must have shape ({n}, {n}), got {a_m.shape}")
        if b_m.shape != (n, m):
            raise ValueError(f"Bs[{k}] must have shape ({n}, {m}), got {b_m.shape}")
        checked_a.append(a_m)
        checked_b.append(b_m)
    q_seq = _weights(Qs, "Qs", horizon, n, positive_semidefinite)
    r_seq = _weights(Rs, "Rs", horizon, m, positive_definite)
    p = positive_semidefinite(Qf, "Qf", n)

    gains: list[FloatArray] = []
    costs: list[FloatArray] = [p]
    for k in range(horizon - 1, -1, -1):
        k_k, p = _riccati_step(checked_a[k], checked_b[k], q_seq[k], r_seq[k], p)
        gains.append(k_k)
        costs.append(p)
    gains.reverse()
    costs.reverse()
    return gains, costs


def finite_horizon_lqr(
    A: ArrayLike,
    B: ArrayLike,
    Q: ArrayLike,
    R: ArrayLike,
    N: int,
    Qf: ArrayLike | None = None,
) -> tuple[list[FloatArray], list[FloatArray]]:
    """Finite-horizon discrete LQR for a time-invariant system.

    Minimises

        J = x_N' Qf x_N + sum_{k=0}^{N-1} x_k' Q x_k + u_k' R u_k

    subject to ``x_{k+1} = A x_k + B u_k``; the optimum is ``u_k = -K_k x_k`` with the
    backward Riccati recursion of :func:`tvlqr` (``P_N = Qf``). As ``N -> inf``, ``K_0``
    and ``P_0`` converge to the :func:`dlqr` gain and DARE solution.

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    Q : (n, n) array_like
        Symmetric positive semi-definite.
    R : (m, m) array_like or scalar
        Symmetric positive definite.
    N : int
        Horizon (number of control steps), >= 1.
    Qf : (n, n) array_like, optional
        Terminal weight; defaults to ``Q``.

    Returns
    -------
    Ks : list of N (m, n) ndarrays
        ``[K_0, ..., K_{N-1}]``.
    Ps : list of N+1 (n, n) ndarrays
        ``[P_0, ..., P_N]``.

    Raises
    ------
    ValueError
        On mismatched dimensions, invalid weights or ``N < 1``.
    """
    a, b, n, m = state_input(A, B)
    horizon = non_negative_int(N, "N")
    if horizon < 1:
        raise ValueError(f"N must be >= 1, got {horizon}")
    q = positive_semidefinite(Q, "Q", n)
    r = positive_definite(R, "R", m)
    qf = q if Qf is None else positive_semidefinite(Qf, "Qf", n)
    return tvlqr([a] * horizon, [b] * horizon, q, r, qf)


def _stack(value: ArrayLike, name: str) -> FloatArray:
    """Convert a matrix, or a sequence of equally shaped matrices, to one float array."""
    if np.iscomplexobj(value):
        raise ValueError(f"{name} must be real, got a complex array")
    try:
        return np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"{name} must be a sequence of equally shaped real matrices: {exc}"
        ) from exc


def _per_step(value: ArrayLike, name: str) -> list[FloatArray]:
    """Split a per-step sequence into matrices: 3-D -> slices, 1-D -> 1x1 scalars."""
    arr = _stack(value, name)
    if arr.ndim == 3:
        return list(arr)
    if arr.ndim == 1:
        return [item.reshape(1, 1) for item in arr]
    raise ValueError(
        f"{name} must be a sequence of 2-D matrices (or of scalars), got shape {arr.shape}"
    )


def _weights(
    value: ArrayLike,
    name: str,
    horizon: int,
    size: int,
    validate: Callable[[ArrayLike, str, int], FloatArray],
) -> list[FloatArray]:
    """A weight given once (scalar or 2-D, reused at every step) or per step (length N)."""
    arr = _stack(value, name)
    if arr.ndim in (0, 2):
        return [validate(arr, name, size)] * horizon
    items = _per_step(arr, name)
    if len(items) != horizon:
        raise ValueError(f"{name} must have {horizon} entries (one per step), got {len(items)}")
    return [validate(item, f"{name}[{k}]", size) for k, item in enumerate(items)]
