"""The lesson's plant and Bryson design, shared by the experiments that start from them."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ..control import (
    bryson,
    c2d_zoh,
    critical_delay_ticks,
    dlqr,
    double_integrator,
    natural_frequency_damping,
)
from ..control._validation import ComplexArray, FloatArray

LESSON_TOLERANCES = (0.05, 1.0, 8.0)
"""Bryson's tolerances of the lesson: 0.05 rad, 1 rad/s, 8 rad/s²."""


def plant(rate_hz: float) -> tuple[FloatArray, FloatArray]:
    """One joint as the exact ZOH double integrator at the host loop's period."""
    return c2d_zoh(*double_integrator(), 1.0 / rate_hz)


@dataclass(frozen=True)
class Design:
    """An LQR gain on the lesson's plant and what the analysis says about it."""

    Q: FloatArray
    R: FloatArray
    K: FloatArray
    P: FloatArray
    poles: ComplexArray
    wn_rad_s: float
    zeta: float
    critical_delay_ms: float | None
    """Smallest input delay (a whole number of host ticks) at which the loop diverges."""

    @property
    def bandwidth_hz(self) -> float:
        """ωn/2π: the lesson's "2 Hz loop" for the Bryson gain (its crossover, roughly)."""
        return self.wn_rad_s / (2 * math.pi)

    def as_dict(self) -> dict[str, Any]:
        return {
            "Q": self.Q.tolist(),
            "R": self.R.tolist(),
            "K": self.K.ravel().tolist(),
            "poles": [[float(p.real), float(p.imag)] for p in self.poles],
            "wn_rad_s": self.wn_rad_s,
            "zeta": self.zeta,
            "critical_delay_ms_analytic": self.critical_delay_ms,
        }


def lqr_design(Q: FloatArray, R: FloatArray, rate_hz: float) -> Design:
    dt = 1.0 / rate_hz
    A, B = plant(rate_hz)
    K, P, E = dlqr(A, B, Q, R)
    wn, zeta = natural_frequency_damping(E, dt)
    ticks = critical_delay_ticks(A, B, K)
    return Design(Q, R, K, P, E, wn, zeta, None if ticks is None else ticks * dt * 1e3)


def bryson_design(q_tol: float, v_tol: float, u_tol: float, rate_hz: float) -> Design:
    Q, R = bryson([q_tol, v_tol], [u_tol])
    return lqr_design(Q, R, rate_hz)


def finite(value: float) -> float | None:
    """A figure for JSON: inf (never settled) becomes null, which JSON can carry."""
    return value if math.isfinite(value) else None
