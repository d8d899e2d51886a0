"""A quintic, time-parameterised joint move: the reference every tracking controller gets.

q(t) = q0 + (q1 − q0) s(τ),  τ = (t − t0)/T ∈ [0, 1],  s = 10τ³ − 15τ⁴ + 6τ⁵,

the minimum-jerk blend with zero velocity and acceleration at both ends (the vendor driver's
own interpolation for goals longer than 0.2 s). Peak speed 1.875 |Δq|/T at τ = ½, peak
acceleration 5.774 |Δq|/T² at τ = ½ ∓ √3/6.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ..control._validation import FloatArray

PEAK_VELOCITY = 1.875
PEAK_ACCELERATION = 10.0 / np.sqrt(3.0)


@dataclass(frozen=True)
class Trajectory:
    q0: FloatArray
    q1: FloatArray
    duration_s: float
    t0: float = 0.0

    @classmethod
    def quintic(
        cls, q0: ArrayLike, q1: ArrayLike, duration_s: float, t0: float = 0.0
    ) -> Trajectory:
        if duration_s <= 0:
            raise ValueError(f"duration_s must be positive, got {duration_s}")
        a, b = np.asarray(q0, dtype=float), np.asarray(q1, dtype=float)
        if a.shape != b.shape:
            raise ValueError(f"q0 and q1 differ in shape: {a.shape} and {b.shape}")
        return cls(a, b, float(duration_s), float(t0))

    @property
    def t1(self) -> float:
        return self.t0 + self.duration_s

    def __call__(self, t: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(q, q̇, q̈) at time t; held at the ends outside [t0, t0 + T]."""
        T = self.duration_s
        tau = min(max((t - self.t0) / T, 0.0), 1.0)
        s = tau**3 * (10 - 15 * tau + 6 * tau**2)
        ds = 30 * tau**2 * (1 - tau) ** 2 / T
        dds = 60 * tau * (1 - tau) * (1 - 2 * tau) / T**2
        if not 0.0 < (t - self.t0) / T < 1.0:
            ds = dds = 0.0
        delta = self.q1 - self.q0
        return self.q0 + delta * s, delta * ds, delta * dds

    def peak_velocity(self) -> FloatArray:
        return PEAK_VELOCITY * np.abs(self.q1 - self.q0) / self.duration_s

    def peak_acceleration(self) -> FloatArray:
        return PEAK_ACCELERATION * np.abs(self.q1 - self.q0) / self.duration_s**2

    def shifted(self, t0: float) -> Trajectory:
        return Trajectory(self.q0, self.q1, self.duration_s, t0)


@dataclass(frozen=True)
class Hold:
    """A constant reference (a hover), with optional steps: q_ref(t) = q + Σ Δ_i [t ≥ t_i]."""

    q: FloatArray
    steps: tuple[tuple[float, FloatArray], ...] = ()

    def __call__(self, t: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        q = np.array(self.q, dtype=float)
        for at, delta in self.steps:
            if t >= at - 1e-9:
                q = q + delta
        zero = np.zeros_like(q)
        return q, zero, zero
