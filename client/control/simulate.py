"""Step responses of the (delayed) state-feedback loop and metrics on recorded traces.

The metrics take explicit sample times, so they apply equally to simulated histories
and to traces recorded over the socket with irregular timestamps.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from ._validation import (
    FloatArray,
    as_vector,
    gain,
    non_negative_int,
    positive_float,
    state_input,
)


def simulate_delayed(
    A: ArrayLike,
    B: ArrayLike,
    K: ArrayLike,
    x0: ArrayLike,
    steps: int,
    d: int = 0,
    buffer0: ArrayLike | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Simulate ``x_{k+1} = A x_k + B u_{k-d}`` under state feedback through a FIFO.

    At every tick ``k = 0..steps-1`` the controller computes ``u_k = -K x_k`` (or
    ``u_k = -K z_k`` on the augmented state ``z_k = (x_k, u_{k-d}, ..., u_{k-1})`` when
    ``K`` has ``n + d m`` columns), pushes it into a FIFO of length ``d`` and the plant
    receives the oldest entry, so ``u_k`` acts ``d`` ticks late. Before the FIFO fills,
    the plant receives ``buffer0`` (default zeros): the applied input at tick ``k`` is
    ``buffer0[k]`` for ``k < d`` and ``u_{k-d}`` afterwards. This is the same model as
    :func:`~client.control.delay.delay_augment`.

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    K : (m, n) or (m, n + d m) array_like
        A 1-D ``K`` is read as one row when ``m == 1``.
    x0 : (n,) array_like
        Initial plant state.
    steps : int
        Number of ticks to simulate, >= 0.
    d : int
        Input delay in ticks, >= 0.
    buffer0 : (d, m) array_like, optional
        Commands already in the FIFO at ``k = 0``, oldest first (a 1-D array of length
        ``d`` when ``m == 1``).

    Returns
    -------
    x : (steps + 1, n) ndarray
        States ``x_0 .. x_steps``.
    u : (steps, m) ndarray
        Commands as computed, ``u_0 .. u_{steps-1}`` (not the delayed applied inputs).

    Raises
    ------
    ValueError
        On mismatched dimensions or negative / non-integer ``steps`` or ``d``.
    """
    a, b, n, m = state_input(A, B)
    ticks = non_negative_int(d, "d")
    n_steps = non_negative_int(steps, "steps")
    k = gain(K, m, (n, n + ticks * m))
    x = as_vector(x0, "x0")
    if x.shape != (n,):
        raise ValueError(f"x0 must have shape ({n},), got {x.shape}")
    fifo = np.zeros((ticks, m))
    if buffer0 is not None:
        buf = _real_array(buffer0, "buffer0")
        if m == 1 and buf.ndim == 1:
            buf = buf.reshape(-1, 1)
        if buf.shape != (ticks, m):
            raise ValueError(f"buffer0 must have shape ({ticks}, {m}), got {buf.shape}")
        fifo = buf.copy()

    width = k.shape[1]
    xs = np.empty((n_steps + 1, n))
    us = np.empty((n_steps, m))
    xs[0] = x
    for step in range(n_steps):
        z = np.concatenate([x, fifo.reshape(-1)])[:width]
        u = -(k @ z)
        if ticks:
            applied = fifo[0].copy()
            fifo[:-1] = fifo[1:]
            fifo[-1] = u
        else:
            applied = u
        x = a @ x + b @ applied
        xs[step + 1] = x
        us[step] = u
    return xs, us


def settling_time(t: ArrayLike, pos: ArrayLike, x0_mag: float, frac: float = 0.01) -> float:
    """Time after which ``|pos|`` stays inside the band ``frac * x0_mag``.

    The client's one settling-time definition (the lesson's tables, the arm's figures and the
    model predictions all use it). It is python-control's ``step_info`` ``SettlingTime``:
    with ``pos`` the deviation from the final value ``y_f`` and ``x0_mag = |y_f - y_0|``, a
    sample is outside when ``|pos| >= frac * x0_mag`` (``step_info``: ``|y/y_f - 1| >=
    SettlingTimeThreshold``, for ``y_0 = 0``), and the settling time is the time of the sample
    after the last one outside. With samples ``(t_i, p_i)`` it is ``t_s - t_0`` where

        t_s = min { t_i : |p_j| < frac * x0_mag for every j >= i }

    i.e. measured from the first sample (the start of the step). Returns ``0.0`` if the
    trace never leaves the band and ``math.inf`` if its last sample is outside it (it never
    settles within the record; ``step_info`` says NaN). Sample times need not be uniform.

    Parameters
    ----------
    t : (N,) array_like
        Sample times in seconds, non-decreasing.
    pos : (N,) array_like
        Position error (deviation from the set-point) at those times.
    x0_mag : float
        Size of the initial error, > 0 (e.g. ``abs(x0[0])``).
    frac : float
        Band as a fraction of ``x0_mag``, > 0 (default 1 %).

    Raises
    ------
    ValueError
        If ``t`` and ``pos`` are not 1-D of equal length, ``t`` decreases, or
        ``x0_mag`` / ``frac`` is not positive.
    """
    times = as_vector(t, "t")
    p = as_vector(pos, "pos")
    if times.shape != p.shape:
        raise ValueError(f"t and pos must have the same length, got {times.size} and {p.size}")
    if np.any(np.diff(times) < 0.0):
        raise ValueError("t must be non-decreasing")
    magnitude = positive_float(x0_mag, "x0_mag")
    fraction = positive_float(frac, "frac")
    outside = np.flatnonzero(np.abs(p) >= fraction * magnitude)
    if outside.size == 0:
        return 0.0
    last = int(outside[-1])
    if last == p.size - 1:
        return math.inf
    return float(times[last + 1] - times[0])


def peak_command(u: ArrayLike) -> float:
    """Largest command magnitude in a history: ``max_{k, j} |u_k[j]|``.

    Parameters
    ----------
    u : (N,) or (N, m) array_like
        Command history (computed or applied), e.g. the ``u`` of
        :func:`simulate_delayed` or a recorded trace.

    Raises
    ------
    ValueError
        If ``u`` is empty, not 1-D/2-D, or not finite.
    """
    arr = _real_array(u, "u")
    if arr.ndim not in (1, 2) or arr.size == 0:
        raise ValueError(f"u must be a non-empty 1-D or 2-D array, got shape {arr.shape}")
    return float(np.max(np.abs(arr)))


def _real_array(value: ArrayLike, name: str) -> FloatArray:
    if np.iscomplexobj(value):
        raise ValueError(f"{name} must be real")
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real numeric array: {exc}") from exc
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite entries")
    return arr
