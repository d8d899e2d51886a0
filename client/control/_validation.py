"""Shared argument checks for :mod:`client.control`.

Every public function converts its array arguments through these helpers so that a
wrong shape fails *before* any numerics run, with a ``ValueError`` that names the
offending argument and the shape that was expected.
"""

from __future__ import annotations

import operator
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


def as_matrix(value: ArrayLike, name: str) -> FloatArray:
    """Return ``value`` as a finite real 2-D float array (a scalar becomes 1x1)."""
    if np.iscomplexobj(value):
        raise ValueError(f"{name} must be real, got a complex array")
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real numeric array: {exc}") from exc
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array (or a scalar), got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name} must not be empty, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite entries")
    return arr


def as_vector(value: ArrayLike, name: str) -> FloatArray:
    """Return ``value`` as a finite real 1-D float array (a scalar becomes length 1)."""
    if np.iscomplexobj(value):
        raise ValueError(f"{name} must be real, got a complex array")
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real numeric array: {exc}") from exc
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array (or a scalar), got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name} must not be empty")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite entries")
    return arr


def state_input(A: ArrayLike, B: ArrayLike) -> tuple[FloatArray, FloatArray, int, int]:
    """Validate a state/input pair: ``A`` is (n, n), ``B`` is (n, m). Return (A, B, n, m)."""
    a = as_matrix(A, "A")
    b = as_matrix(B, "B")
    n = a.shape[0]
    if a.shape != (n, n):
        raise ValueError(f"A must be square, got shape {a.shape}")
    if b.shape[0] != n:
        raise ValueError(f"B must have {n} rows to match A {a.shape}, got shape {b.shape}")
    return a, b, n, b.shape[1]


def square(value: ArrayLike, name: str, size: int) -> FloatArray:
    """Validate a ``size`` x ``size`` matrix."""
    arr = as_matrix(value, name)
    if arr.shape != (size, size):
        raise ValueError(f"{name} must have shape ({size}, {size}), got {arr.shape}")
    return arr


def symmetric(value: ArrayLike, name: str, size: int) -> FloatArray:
    """Validate a symmetric ``size`` x ``size`` matrix and return its exact symmetric part."""
    arr = square(value, name, size)
    scale = max(1.0, float(np.max(np.abs(arr))))
    if not np.allclose(arr, arr.T, rtol=0.0, atol=1e-10 * scale):
        raise ValueError(f"{name} must be symmetric")
    sym: FloatArray = 0.5 * (arr + arr.T)
    return sym


def positive_semidefinite(value: ArrayLike, name: str, size: int) -> FloatArray:
    """Validate a symmetric positive semi-definite ``size`` x ``size`` matrix."""
    arr = symmetric(value, name, size)
    scale = max(1.0, float(np.max(np.abs(arr))))
    if float(np.min(np.linalg.eigvalsh(arr))) < -1e-10 * scale:
        raise ValueError(f"{name} must be positive semi-definite")
    return arr


def positive_definite(value: ArrayLike, name: str, size: int) -> FloatArray:
    """Validate a symmetric positive definite ``size`` x ``size`` matrix."""
    arr = symmetric(value, name, size)
    try:
        np.linalg.cholesky(arr)
    except np.linalg.LinAlgError as exc:
        raise ValueError(f"{name} must be positive definite") from exc
    return arr


def gain(K: ArrayLike, m: int, widths: tuple[int, ...]) -> FloatArray:
    """Validate a feedback gain with ``m`` rows and one of the allowed column counts.

    A 1-D ``K`` is accepted as a single row when ``m == 1`` (gains are often written
    as ``(k_p, k_d)``).
    """
    if np.iscomplexobj(K):
        raise ValueError("K must be real, got a complex array")
    k = np.array(K, dtype=np.float64)
    if k.ndim == 1 and m == 1:
        k = k.reshape(1, -1)
    k = as_matrix(k, "K")
    allowed = " or ".join(f"({m}, {w})" for w in dict.fromkeys(widths))
    if k.shape[0] != m or k.shape[1] not in widths:
        raise ValueError(f"K must have shape {allowed}, got {k.shape}")
    return k


def non_negative_int(value: Any, name: str) -> int:
    """Validate a non-negative integer (``bool`` and non-integral floats are rejected)."""
    if isinstance(value, bool | np.bool_):
        raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    try:
        result = operator.index(value)
    except TypeError as exc:
        raise ValueError(f"{name} must be a non-negative integer, got {value!r}") from exc
    if result < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {result}")
    return result


def positive_float(value: Any, name: str) -> float:
    """Validate a finite, strictly positive real number."""
    try:
        result = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a positive real number, got {value!r}") from exc
    if not np.isfinite(result) or result <= 0.0:
        raise ValueError(f"{name} must be a finite positive number, got {value!r}")
    return result
