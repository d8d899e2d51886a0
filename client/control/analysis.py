"""Frequency- and pole-domain helpers: delay phase, aliasing, discrete poles."""

from __future__ import annotations

import math
from typing import overload

import numpy as np
from numpy.typing import ArrayLike

from ._validation import ComplexArray, as_matrix, positive_float


def spectral_radius(M: ArrayLike) -> float:
    """Spectral radius ``rho(M) = max_i |lambda_i(M)|``.

    A discrete-time loop ``z_{k+1} = M z_k`` is asymptotically stable iff
    ``rho(M) < 1``.

    Raises
    ------
    ValueError
        If ``M`` is not a square matrix.
    """
    m = as_matrix(M, "M")
    if m.shape[0] != m.shape[1]:
        raise ValueError(f"M must be square, got shape {m.shape}")
    return float(np.max(np.abs(np.linalg.eigvals(m))))


def delay_phase_deg(f_hz: float, tau_s: float) -> float:
    """Phase lag of a pure time delay, in degrees.

    A delay ``tau`` has transfer function ``e^{-s tau}``; at ``s = j 2 pi f`` its phase
    is ``-2 pi f tau`` rad, i.e. a lag of

        phi = 360 * f * tau  degrees

    (2 Hz through 100 ms -> 72 deg; 1 Hz through 250 ms -> 90 deg).

    Parameters
    ----------
    f_hz : float
        Frequency in Hz, >= 0.
    tau_s : float
        Delay in seconds, >= 0.

    Raises
    ------
    ValueError
        If either argument is negative or not finite.
    """
    f = _non_negative(f_hz, "f_hz")
    tau = _non_negative(tau_s, "tau_s")
    return 360.0 * f * tau


def alias_frequency(f_hz: float, fs_hz: float) -> float:
    """Apparent frequency of a sinusoid of frequency ``f`` sampled at ``fs``.

    Sampling cannot distinguish ``f`` from ``|f - k fs|`` for any integer ``k``; the
    observed frequency is the one folded into the baseband ``[0, fs/2]``::

        r = |f| mod fs,   f_alias = min(r, fs - r)

    (18 Hz sampled at 30 Hz appears at 12 Hz.)

    Parameters
    ----------
    f_hz : float
        Signal frequency in Hz (its sign is irrelevant).
    fs_hz : float
        Sampling frequency in Hz, > 0.

    Raises
    ------
    ValueError
        If ``fs_hz`` is not positive or ``f_hz`` is not finite.
    """
    fs = positive_float(fs_hz, "fs_hz")
    f = float(f_hz)
    if not math.isfinite(f):
        raise ValueError(f"f_hz must be finite, got {f_hz!r}")
    r = math.fmod(abs(f), fs)
    return min(r, fs - r)


@overload
def discrete_pole_to_continuous(z: complex, dt: float) -> complex: ...  # type: ignore[overload-overlap]
@overload
def discrete_pole_to_continuous(z: ArrayLike, dt: float) -> ComplexArray: ...
def discrete_pole_to_continuous(z: ArrayLike, dt: float) -> complex | ComplexArray:
    """Map discrete-time poles to their continuous-time equivalents.

    Inverts ``z = e^{s dt}`` on the principal branch::

        s = ln(z) / dt = (ln|z| + j arg z) / dt,   arg z in (-pi, pi]

    so ``|Im s| <= pi / dt`` (the Nyquist band). A scalar gives a complex number, an
    array gives a complex array of the same shape.

    Raises
    ------
    ValueError
        If ``dt <= 0``, any ``z`` is 0 (no finite ``s``), or is not finite.
    """
    step = positive_float(dt, "dt")
    arr = np.asarray(z, dtype=np.complex128)
    if not np.all(np.isfinite(arr)):
        raise ValueError("z must be finite")
    if np.any(arr == 0):
        raise ValueError("z = 0 (a deadbeat pole) has no continuous-time equivalent")
    s: ComplexArray = np.asarray(np.log(arr) / step, dtype=np.complex128)
    if s.ndim == 0:
        return complex(s)
    return s


def natural_frequency_damping(poles: ArrayLike, dt: float) -> tuple[float, float]:
    """Natural frequency and damping ratio of the dominant (slowest) discrete pole pair.

    Each pole is mapped to ``s = ln(z) / dt`` (see :func:`discrete_pole_to_continuous`)
    and read as a second-order pair ``s = -zeta wn +/- j wn sqrt(1 - zeta^2)``::

        wn = |s|,   zeta = -Re(s) / |s|

    (the per-pole convention of python-control's ``damp``). The dominant pole is the
    one with the largest ``|z|``, i.e. the slowest decay ``Re s``; for a real dominant
    pole this gives ``zeta = 1`` (or -1 if unstable), and for a pole at exactly
    ``z = 1`` (``s = 0``) ``wn = 0`` and ``zeta = nan``, as ``damp`` reports.

    Parameters
    ----------
    poles : (p,) array_like of complex
        Discrete-time poles, e.g. ``E`` from :func:`dlqr`.
    dt : float
        Sample period in seconds, > 0.

    Returns
    -------
    wn : float
        Natural frequency in rad/s.
    zeta : float
        Damping ratio.

    Raises
    ------
    ValueError
        If ``poles`` is not a non-empty 1-D array, ``dt <= 0`` or every pole is at 0.
    """
    positive_float(dt, "dt")
    z = np.asarray(poles, dtype=np.complex128)
    if z.ndim == 0:
        z = z.reshape(1)
    if z.ndim != 1 or z.size == 0:
        raise ValueError(f"poles must be a non-empty 1-D array, got shape {z.shape}")
    if not np.all(np.isfinite(z)):
        raise ValueError("poles must be finite")
    dominant = z[int(np.argmax(np.abs(z)))]
    if dominant == 0:
        raise ValueError("all poles are at z = 0 (deadbeat); no continuous equivalent")
    s = discrete_pole_to_continuous(complex(dominant), dt)
    wn = abs(s)
    if wn == 0.0:
        return 0.0, math.nan
    return wn, -s.real / wn


def _non_negative(value: float, name: str) -> float:
    try:
        result = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real number, got {value!r}") from exc
    if not math.isfinite(result) or result < 0.0:
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    return result
