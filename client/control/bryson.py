"""Bryson's rule for choosing LQR weights."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ._validation import FloatArray


def bryson(
    state_tolerances: ArrayLike, input_tolerances: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """LQR weights from the largest acceptable deviation of each state and input.

    Bryson's rule normalises every term of the cost
    ``J = sum_k x_k' Q x_k + u_k' R u_k`` so that a state or input at its tolerance
    contributes 1::

        Q = diag(1 / x_max_i^2),   R = diag(1 / u_max_j^2)

    e.g. tolerances 0.05 rad, 1 rad/s and 8 rad/s^2 give ``Q = diag(400, 1)`` and
    ``R = [[1/64]]``.

    Parameters
    ----------
    state_tolerances : (n,) array_like
        ``x_max``, positive. ``inf`` is allowed and gives weight 0 ("don't care").
    input_tolerances : (m,) array_like or scalar
        ``u_max``, positive and finite (``R`` must stay positive definite).

    Returns
    -------
    Q : (n, n) ndarray
    R : (m, m) ndarray

    Raises
    ------
    ValueError
        If a tolerance array is not 1-D (or scalar), is empty, or holds a value that is
        not positive (or is NaN / an infinite input tolerance).
    """
    x_max = _tolerances(state_tolerances, "state_tolerances", allow_inf=True)
    u_max = _tolerances(input_tolerances, "input_tolerances", allow_inf=False)
    q: FloatArray = np.diag(1.0 / x_max**2)
    r: FloatArray = np.diag(1.0 / u_max**2)
    return q, r


def _tolerances(value: ArrayLike, name: str, *, allow_inf: bool) -> FloatArray:
    if np.iscomplexobj(value):
        raise ValueError(f"{name} must be real")
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a 1-D array of numbers: {exc}") from exc
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D array (or a scalar), got {arr.shape}")
    if np.any(np.isnan(arr)) or np.any(arr <= 0.0):
        raise ValueError(f"{name} must all be positive, got {arr.tolist()}")
    if not allow_inf and np.any(np.isinf(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr
