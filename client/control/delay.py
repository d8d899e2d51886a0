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
    (an eigenvalue problem of size ``n + d m`` each).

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
    for d in range(limit + 1):
        if spectral_radius(delayed_closed_loop(a, b, k, d)) >= 1.0:
            return d
    return None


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
