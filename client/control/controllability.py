"""Controllability (Kalman rank test)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ._validation import FloatArray, state_input


def ctrb(A: ArrayLike, B: ArrayLike) -> FloatArray:
    """Controllability matrix ``C = [B, A B, A^2 B, ..., A^(n-1) B]``.

    Same layout as MATLAB's / python-control's ``ctrb``: shape ``(n, n m)``, block
    ``k`` (columns ``k m : (k+1) m``) is ``A^k B``.

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like

    Returns
    -------
    C : (n, n*m) ndarray

    Raises
    ------
    ValueError
        If ``A`` is not square or ``B`` does not have ``n`` rows.
    """
    a, b, n, _ = state_input(A, B)
    blocks = [b]
    for _ in range(n - 1):
        blocks.append(a @ blocks[-1])
    result: FloatArray = np.hstack(blocks)
    return result


def is_controllable(A: ArrayLike, B: ArrayLike, tol: float | None = None) -> bool:
    """Kalman rank test: ``(A, B)`` is controllable iff ``rank(ctrb(A, B)) == n``.

    The rank is numerical (``numpy.linalg.matrix_rank``): singular values of
    ``ctrb(A, B)`` at or below ``tol`` count as zero. With ``tol=None`` numpy's default
    ``sigma_max * max(n, n m) * eps`` is used, which is relative and so insensitive to
    the overall scaling of ``B`` (a 10 ms double integrator has ``det[B, AB] = -1e-6``
    and is still reported controllable).

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    tol : float, optional
        Absolute singular-value threshold (>= 0).

    Returns
    -------
    bool

    Raises
    ------
    ValueError
        On mismatched dimensions or a negative ``tol``.
    """
    if tol is not None and not (np.isfinite(tol) and tol >= 0.0):
        raise ValueError(f"tol must be a finite non-negative number, got {tol!r}")
    c = ctrb(A, B)
    return bool(np.linalg.matrix_rank(c, tol=tol) == c.shape[0])
