"""Continuous-to-discrete conversion of state-space models."""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from ._validation import FloatArray, positive_float, state_input


def c2d_zoh(A: ArrayLike, B: ArrayLike, dt: float) -> tuple[FloatArray, FloatArray]:
    """Exact zero-order-hold discretisation of ``dx/dt = A x + B u``.

    With the input held constant over each sample, ``u(t) = u_k`` for
    ``t in [k dt, (k+1) dt)``, the state at the sampling instants obeys exactly

        x_{k+1} = Ad x_k + Bd u_k,   Ad = e^{A dt},   Bd = (integral_0^dt e^{A s} ds) B.

    Both blocks come from one matrix exponential (Van Loan)::

        expm([[A, B], [0, 0]] * dt) = [[Ad, Bd], [0, I]]

    which is also valid for singular ``A`` (e.g. the double integrator). This is the
    ``'zoh'`` method of MATLAB's / python-control's ``c2d``.

    Parameters
    ----------
    A : (n, n) array_like
        Continuous-time state matrix.
    B : (n, m) array_like
        Continuous-time input matrix.
    dt : float
        Sample period in seconds, > 0.

    Returns
    -------
    Ad : (n, n) ndarray
    Bd : (n, m) ndarray

    Raises
    ------
    ValueError
        If ``A`` is not square, ``B`` has the wrong number of rows, or ``dt <= 0``.
    """
    a, b, n, m = state_input(A, B)
    step = positive_float(dt, "dt")
    block = np.zeros((n + m, n + m))
    block[:n, :n] = a
    block[:n, n:] = b
    phi = scipy.linalg.expm(block * step)
    ad: FloatArray = np.ascontiguousarray(phi[:n, :n])
    bd: FloatArray = np.ascontiguousarray(phi[:n, n:])
    return ad, bd


def double_integrator(dt: float | None = None) -> tuple[FloatArray, FloatArray]:
    """State-space model of one joint driven by an acceleration command.

    State ``x = (q, dq/dt)`` (rad, rad/s), input ``u = d^2q/dt^2`` (rad/s^2). The
    continuous model is::

        dx/dt = [[0, 1], [0, 0]] x + [[0], [1]] u

    and its exact ZOH discretisation at sample period ``dt`` is::

        x_{k+1} = [[1, dt], [0, 1]] x_k + [[dt^2/2], [dt]] u_k

    Following python-control's ``dt`` convention for system constructors, ``dt=None``
    (the default) returns the continuous model and a positive ``dt`` returns the
    discrete one, i.e. ``double_integrator(dt) == c2d_zoh(*double_integrator(), dt)``.

    Parameters
    ----------
    dt : float, optional
        Sample period in seconds (> 0). Omit it for the continuous-time model.

    Returns
    -------
    A : (2, 2) ndarray
    B : (2, 1) ndarray

    Raises
    ------
    ValueError
        If ``dt`` is given and is not a finite positive number.
    """
    a = np.array([[0.0, 1.0], [0.0, 0.0]])
    b = np.array([[0.0], [1.0]])
    if dt is None:
        return a, b
    return c2d_zoh(a, b, dt)
