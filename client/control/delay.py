"""Input (transport) delay: state augmentation, delayed loops and the critical delay.

Delay model used throughout: commands enter a FIFO of length ``d`` and reach the plant
``d`` ticks late. The command ``u_k`` computed at tick ``k`` is applied over
``[k+d, k+d+1)``::

    x_{k+1} = A x_k + B u_{k-d}

``d = 0`` is the ordinary ZOH model (the command computed from ``x_k`` acts at once).
The augmented state holds the FIFO, oldest entry first::

    z_k = (x_k, u_{k-d}, u_{k-d+1}, ..., u_{k-1})        (n + d m entries)
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from ._validation import (
    FloatArray,
    as_matrix,
    gain,
    non_negative_int,
    positive_float,
    state_input,
)
from .analysis import spectral_radius


def delay_augment(A: ArrayLike, B: ArrayLike, d: int) -> tuple[FloatArray, FloatArray]:
    """Augment ``x_{k+1} = A x_k + B u_{k-d}`` into a delay-free system in ``z``.

    With ``z_k = (x_k, u_{k-d}, ..., u_{k-1})`` the plant rows use the oldest buffered
    command, the buffer shifts by one slot and the new command enters the last slot::

        z_{k+1} = Aa z_k + Ba u_k

             [ A  B  0 ... 0 ]        [ 0 ]
             [ 0  0  I ... 0 ]        [ 0 ]
        Aa = [ .        .    ],  Ba = [ . ]
             [ 0  0  0 ... I ]        [ 0 ]
             [ 0  0  0 ... 0 ]        [ I ]

    For ``d = 0`` this is just ``(A, B)``.

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    d : int
        Delay in ticks, >= 0.

    Returns
    -------
    Aa : (n + d m, n + d m) ndarray
    Ba : (n + d m, m) ndarray

    Raises
    ------
    ValueError
        On mismatched dimensions or a negative / non-integer ``d``.
    """
    a, b, n, m = state_input(A, B)
    ticks = non_negative_int(d, "d")
    if ticks == 0:
        return a, b
    size = n + ticks * m
    aa = np.zeros((size, size))
    ba = np.zeros((size, m))
    aa[:n, :n] = a
    aa[:n, n : n + m] = b
    aa[n : size - m, n + m :] = np.eye((ticks - 1) * m)
    ba[size - m :, :] = np.eye(m)
    return aa, ba


def augment_cost(Q: ArrayLike, R: ArrayLike, d: int) -> tuple[FloatArray, FloatArray]:
    """Weights for LQR on the delay-augmented state ``z = (x, u_{k-d}, ..., u_{k-1})``.

    The cost is unchanged, ``J = sum_k x_k' Q x_k + u_k' R u_k``: only the plant-state
    block of ``z`` is weighted, so ``Qa = blkdiag(Q, 0_{d m})`` and ``R`` is returned
    as is (as a 2-D array).

    Parameters
    ----------
    Q : (n, n) array_like
    R : (m, m) array_like or scalar
    d : int
        Delay in ticks, >= 0.

    Returns
    -------
    Qa : (n + d m, n + d m) ndarray
    R : (m, m) ndarray

    Raises
    ------
    ValueError
        If ``Q`` or ``R`` is not square, or ``d`` is negative / non-integer.
    """
    q = as_matrix(Q, "Q")
    r = as_matrix(R, "R")
    if q.shape[0] != q.shape[1]:
        raise ValueError(f"Q must be square, got shape {q.shape}")
    if r.shape[0] != r.shape[1]:
        raise ValueError(f"R must be square, got shape {r.shape}")
    ticks = non_negative_int(d, "d")
    n, m = q.shape[0], r.shape[0]
    qa = np.zeros((n + ticks * m, n + ticks * m))
    qa[:n, :n] = q
    return qa, r


def delayed_closed_loop(A: ArrayLike, B: ArrayLike, K: ArrayLike, d: int) -> FloatArray:
    """Closed-loop matrix of the ``d``-tick delayed loop under state feedback.

    With ``K`` of shape ``(m, n)`` the command is ``u_k = -K x_k``, a gain that ignores
    the delay (buffer entries get zero gain)::

        z_{k+1} = (Aa - Ba [K, 0]) z_k

    A gain of shape ``(m, n + d m)`` is used as full feedback on the augmented state,
    ``u_k = -K z_k`` (e.g. the LQR gain of :func:`delay_augment`), giving
    ``Aa - Ba K``. The loop is stable iff the spectral radius of the result is < 1.

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    K : (m, n) or (m, n + d m) array_like
        A 1-D ``K`` is read as one row when ``m == 1``.
    d : int
        Delay in ticks, >= 0.

    Returns
    -------
    Acl : (n + d m, n + d m) ndarray

    Raises
    ------
    ValueError
        On mismatched dimensions or a negative / non-integer ``d``.
    """
    _, _, n, m = state_input(A, B)
    ticks = non_negative_int(d, "d")
    k = gain(K, m, (n, n + ticks * m))
    aa, ba = delay_augment(A, B, ticks)
    ka = np.zeros((m, n + ticks * m))
    ka[:, : k.shape[1]] = k
    acl: FloatArray = aa - ba @ ka
    return acl


def critical_delay_ticks(
    A: ArrayLike, B: ArrayLike, K: ArrayLike, max_ticks: int = 1000
) -> int | None:
    """Smallest input delay, in ticks, at which the loop ``u_k = -K x_k`` diverges.

    Returns the smallest ``d`` in ``0..max_ticks`` with

        rho(delayed_closed_loop(A, B, K, d)) >= 1

    where commands enter a FIFO of length ``d`` and reach the plant ``d`` ticks late
    (``d = 0``: applied at once). So ``d - 1`` is the largest delay that is still stable
    (if ``d >= 1``); ``0`` means ``K`` does not stabilise even the undelayed loop. The
    spectral radius need not be monotonic in ``d``, so every delay is checked in order
    (an eigenvalue problem of size ``n + d m`` each, so the cost grows like ``d^4``).
    Loops that :func:`delay_independent_stable` certifies stable for every delay return
    ``None`` without scanning.

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    K : (m, n) array_like
        Gain on the plant state only (a 1-D ``K`` is one row when ``m == 1``).
    max_ticks : int
        Largest delay tried, >= 0.

    Returns
    -------
    int or None
        The critical delay, or ``None`` if the loop is stable for every
        ``d <= max_ticks``.

    Raises
    ------
    ValueError
        On mismatched dimensions or a negative / non-integer ``max_ticks``.
    """
    a, b, n, m = state_input(A, B)
    k = gain(K, m, (n,))
    limit = non_negative_int(max_ticks, "max_ticks")
    if delay_independent_stable(a, b, k):
        return None
    for d in range(limit + 1):
        if spectral_radius(delayed_closed_loop(a, b, k, d)) >= 1.0:
            return d
    return None


def delay_independent_stable(A: ArrayLike, B: ArrayLike, K: ArrayLike) -> bool:
    """Small-gain certificate that ``u_k = -K x_k`` is stable for *every* input delay.

    If ``A`` is Schur stable (``rho(A) < 1``) and the loop gain
    ``L(z) = K (zI - A)^{-1} B`` satisfies ``||L||_inf < 1``, the small-gain theorem
    (the delay ``z^{-d}`` has gain 1) makes every delayed loop stable. ``||L||_inf < 1``
    is decided exactly, without a frequency grid: a singular value of ``L(e^{jw})``
    equals 1 iff ``z = e^{jw}`` is a generalised eigenvalue of the symplectic pencil

        [[A, B B'], [0, I]] v = z [[I, 0], [K' K, A']] v,

    so the norm is below 1 iff the pencil has no eigenvalue on the unit circle and
    ``sigma_max(L(1)) < 1``. ``False`` means "not certified", not "unstable" (e.g. any
    marginally stable plant such as the double integrator).

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    K : (m, n) array_like

    Raises
    ------
    ValueError
        On mismatched dimensions.
    """
    a, b, n, m = state_input(A, B)
    k = gain(K, m, (n,))
    if spectral_radius(a) >= 1.0 - 1e-9:
        return False
    if not np.any(k) or not np.any(b):
        # No loop at all: the pencil is degenerate (NaN eigenvalues), the plant A is stable.
        return True
    dc_gain = k @ np.linalg.solve(np.eye(n) - a, b)
    if np.linalg.norm(dc_gain, 2) >= 1.0:
        return False
    left = np.block([[a, b @ b.T], [np.zeros((n, n)), np.eye(n)]])
    right = np.block([[np.eye(n), np.zeros((n, n))], [k.T @ k, a.T]])
    z = scipy.linalg.eigvals(left, right)
    if np.any(np.isnan(z)):
        return False
    finite = z[np.isfinite(z)]
    return not bool(np.any(np.abs(np.abs(finite) - 1.0) < 1e-6))


def critical_delay_s(
    A: ArrayLike, B: ArrayLike, K: ArrayLike, dt: float, max_ticks: int = 1000
) -> float:
    """Critical input delay in seconds: ``critical_delay_ticks(A, B, K) * dt``.

    Same FIFO convention as :func:`critical_delay_ticks`; returns ``math.inf`` if the
    loop stays stable for every delay up to ``max_ticks``.

    Raises
    ------
    ValueError
        On mismatched dimensions, ``dt <= 0`` or an invalid ``max_ticks``.
    """
    step = positive_float(dt, "dt")
    ticks = critical_delay_ticks(A, B, K, max_ticks)
    return math.inf if ticks is None else ticks * step
