"""Gains for the coupled arm: one 6×12 LQR, six per-joint PD loops, and a time-varying LQR —
all from the same per-joint Bryson rule.

Bryson's rule per joint j (the lesson's tolerances by default): position error q_tol, velocity
v_tol, and an *acceleration* budget a_tol, turned into a torque budget through the joint's own
diagonal inertia, u_tol,j = a_tol · M_jj(q*). So

    Q = diag(1/q_tol², …, 1/v_tol², …)   (12×12),     R = diag(1/(a_tol M_jj)²)   (6×6).

The lesson's (0.05 rad, 1 rad/s, 8 rad/s²) make each decoupled joint exactly the lesson's
double integrator with K = M_jj · (145.1, 18.5): a 2 Hz loop per joint. The six PD loops are
those per-joint designs side by side (block-diagonal K); the LQR solves the same cost on the
coupled 12-state model, so its off-diagonal gains are the only difference between the two.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..control import c2d_zoh, critical_delay_ticks, dlqr, tvlqr
from ..control._validation import FloatArray
from .model import NX, ArmModel, InputMode, Linearisation
from .model import N as NJ
from .trajectory import Trajectory

LESSON_TOLERANCES = (0.05, 1.0, 8.0)


def _six(value: float | Sequence[float]) -> FloatArray:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (NJ,)).copy()
    if np.any(arr <= 0) or not np.all(np.isfinite(arr)):
        raise ValueError(f"tolerances must be positive and finite, got {arr.tolist()}")
    return arr


@dataclass(frozen=True)
class Tolerances:
    """Bryson tolerances per arm joint (a scalar applies to all six)."""

    position_rad: tuple[float, ...] = (LESSON_TOLERANCES[0],) * NJ
    velocity_rad_s: tuple[float, ...] = (LESSON_TOLERANCES[1],) * NJ
    acceleration_rad_s2: tuple[float, ...] = (LESSON_TOLERANCES[2],) * NJ

    @classmethod
    def of(
        cls,
        position: float | Sequence[float] = LESSON_TOLERANCES[0],
        velocity: float | Sequence[float] = LESSON_TOLERANCES[1],
        acceleration: float | Sequence[float] = LESSON_TOLERANCES[2],
    ) -> Tolerances:
        return cls(
            tuple(_six(position).tolist()),
            tuple(_six(velocity).tolist()),
            tuple(_six(acceleration).tolist()),
        )

    def effort_tolerance(self, M: FloatArray) -> FloatArray:
        """u_tol,j = a_tol,j · M_jj: the torque that accelerates joint j alone by a_tol."""
        return np.asarray(self.acceleration_rad_s2) * np.diag(M)

    def weights(self, M: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(Q, R) of the 12-state problem at the pose whose mass matrix is M."""
        q = np.concatenate(
            [1.0 / np.asarray(self.position_rad) ** 2, 1.0 / np.asarray(self.velocity_rad_s) ** 2]
        )
        r = 1.0 / self.effort_tolerance(M) ** 2
        return np.diag(q), np.diag(r)

    def as_dict(self) -> dict[str, Any]:
        return {
            "position_rad": list(self.position_rad),
            "velocity_rad_s": list(self.velocity_rad_s),
            "acceleration_rad_s2": list(self.acceleration_rad_s2),
        }


@dataclass(frozen=True)
class Gain:
    """A 6×12 state-feedback gain about an operating point: u = u* − K (x − x*)."""

    name: str
    K: FloatArray
    lin: Linearisation
    Ad: FloatArray
    Bd: FloatArray
    Q: FloatArray
    R: FloatArray
    dt: float
    P: FloatArray | None = None

    @property
    def poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.Ad - self.Bd @ self.K)

    @property
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(self.poles)))

    def critical_delay_ms(self, max_ticks: int = 100) -> float | None:
        """Smallest input delay (whole host ticks) at which the loop on (Ad, Bd) diverges."""
        ticks = critical_delay_ticks(self.Ad, self.Bd, self.K, max_ticks)
        return None if ticks is None else ticks * self.dt * 1e3

    def static_response(self, d: FloatArray) -> FloatArray:
        """δq at the equilibrium a constant torque d settles to under this gain, on the
        discrete model: x_ss = Ad x_ss + Bd (d − K x_ss) ⇒ x_ss = (I − Ad + Bd K)⁻¹ Bd d.
        For the LQR this is where its cost sends the error; for the PD loops, where the
        coupling and the gravity stiffness they ignore leave it."""
        n = self.Ad.shape[0]
        x = np.linalg.solve(np.eye(n) - self.Ad + self.Bd @ self.K, self.Bd @ d)
        return np.asarray(x[:NJ], dtype=float)

    def coupling(self) -> float:
        """Largest off-diagonal gain relative to the largest diagonal one (both blocks)."""
        return coupling_ratio(self.K)

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "K": self.K.tolist(),
            "spectral_radius": self.spectral_radius,
            "coupling_ratio": self.coupling(),
            "u_star": self.lin.u.tolist(),
            "q_star": self.lin.q.tolist(),
            "payload_kg": self.lin.payload_kg,
            "mode": self.lin.mode,
        }


def off_diagonal(K: FloatArray) -> FloatArray:
    """K with the per-joint entries (K[j, j] and K[j, 6 + j]) zeroed: the coupling blocks."""
    out = np.array(K, dtype=float)
    for j in range(NJ):
        out[j, j] = 0.0
        out[j, NJ + j] = 0.0
    return out


def coupling_ratio(K: FloatArray) -> float:
    diag = np.abs(K - off_diagonal(K)).max()
    return float(np.abs(off_diagonal(K)).max() / diag) if diag > 0 else 0.0


def lqr_gain(lin: Linearisation, tol: Tolerances, dt: float, M: FloatArray) -> Gain:
    """The 6×12 LQR on the coupled model: K = dlqr(Ad, Bd, Q, R) with Bryson's (Q, R) at M."""
    Ad, Bd = lin.discretise(dt)
    Q, R = tol.weights(M)
    K, P, _ = dlqr(Ad, Bd, Q, R)
    return Gain("lqr", K, lin, Ad, Bd, Q, R, dt, P)


def pd_gain(lin: Linearisation, tol: Tolerances, dt: float, M: FloatArray) -> Gain:
    """Six independent PD loops: joint j's model is M_jj q̈_j = u_j (a double integrator with
    the diagonal inertia; coupling and gravity stiffness are left for the loop to fight), ZOH
    at dt, LQR with joint j's Bryson weights — the lesson's design, scaled by M_jj. The gains
    sit on the diagonals of the position and velocity blocks of a 6×12 K."""
    K = np.zeros((NJ, NX))
    Q, R = tol.weights(M)
    for j in range(NJ):
        a, b = c2d_zoh(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0 / M[j, j]]]), dt)
        k, _, _ = dlqr(a, b, np.diag([Q[j, j], Q[NJ + j, NJ + j]]), R[j : j + 1, j : j + 1])
        K[j, j], K[j, NJ + j] = k[0, 0], k[0, 1]
    Ad, Bd = lin.discretise(dt)
    return Gain("pd", K, lin, Ad, Bd, Q, R, dt)


@dataclass(frozen=True)
class Design:
    """Everything a hover needs: the model, the linearisation and both gains."""

    model: ArmModel
    lin: Linearisation
    M: FloatArray
    tol: Tolerances
    dt: float
    lqr: Gain
    pd: Gain

    def as_dict(self) -> dict[str, Any]:
        return {
            "q_star": self.lin.q.tolist(),
            "u_star": self.lin.u.tolist(),
            "mode": self.lin.mode,
            "payload_kg": self.model.payload_kg,
            "controllable": self.lin.controllable,
            "M": self.M.tolist(),
            "tolerances": self.tol.as_dict(),
            "effort_tolerance": self.tol.effort_tolerance(self.M).tolist(),
            "lqr": self.lqr.as_dict(),
            "pd": self.pd.as_dict(),
        }


def hover_design(
    model: ArmModel,
    q_star: ArrayLike,
    tol: Tolerances,
    dt: float,
    mode: InputMode = "effort",
) -> Design:
    """Linearise about (q*, 0) with u* = g(q*) (or its external_effort residual), check
    controllability, and derive the LQR and PD gains."""
    lin = model.linearise(np.asarray(q_star, dtype=float), mode=mode)
    if not lin.controllable:
        raise ValueError(f"the arm is not controllable about q* = {lin.q.tolist()}")
    M = model.mass_matrix(lin.q)
    return Design(model, lin, M, tol, dt, lqr_gain(lin, tol, dt, M), pd_gain(lin, tol, dt, M))


@dataclass(frozen=True)
class Schedule:
    """Time-varying LQR along a trajectory: per host tick k, u_k = u_ff,k − K_k (x_k − x_ref,k).

    Built by linearising at each tick's reference (q, q̇, q̈)(t_k + dt/2), discretising with ZOH
    and running the backward Riccati recursion from P_N = the final hover's DARE solution, so
    the schedule hands over smoothly to the hover gain at the end.
    """

    t0: float
    dt: float
    gains: list[FloatArray]
    u_ff: list[FloatArray]
    final: Gain
    start: Gain
    lins: list[Linearisation] = field(repr=False)
    discrete: list[tuple[FloatArray, FloatArray]] = field(repr=False)

    def index(self, t: float) -> int:
        return int(np.floor((t - self.t0) / self.dt + 1e-9))

    def gain_at(self, t: float) -> FloatArray:
        k = self.index(t)
        if k < 0:
            return self.start.K
        if k >= len(self.gains):
            return self.final.K
        return self.gains[k]

    def frozen_critical_delay_ms(self, stride: int = 10, max_ticks: int = 100) -> float | None:
        """Smallest critical delay of the frozen-time loops (A_k, B_k, K_k) along the schedule:
        a heuristic for a time-varying loop (frozen-time stability is not a proof)."""
        worst: float | None = None
        for k in range(0, len(self.gains), stride):
            a, b = self.discrete[k]
            ticks = critical_delay_ticks(a, b, self.gains[k], max_ticks)
            if ticks is not None:
                ms = ticks * self.dt * 1e3
                worst = ms if worst is None else min(worst, ms)
        return worst


def tvlqr_schedule(
    model: ArmModel,
    trajectory: Trajectory,
    tol: Tolerances,
    dt: float,
    mode: InputMode = "effort",
) -> Schedule:
    """Gains K_0 … K_{N−1} for the trajectory's N = ⌈T/dt⌉ host ticks (tvlqr), with Q_k, R_k
    the Bryson weights at each tick's own M(q_k), terminal weight the final hover's P."""
    n = int(np.ceil(trajectory.duration_s / dt - 1e-9))
    lins: list[Linearisation] = []
    discrete: list[tuple[FloatArray, FloatArray]] = []
    Qs, Rs = [], []
    for k in range(n):
        t = trajectory.t0 + (k + 0.5) * dt
        q, qd, qdd = trajectory(t)
        lin = model.linearise(q, qd, qdd, mode=mode)
        lins.append(lin)
        discrete.append(lin.discretise(dt))
        Q, R = tol.weights(model.mass_matrix(q))
        Qs.append(Q)
        Rs.append(R)
    end = hover_design(model, trajectory.q1, tol, dt, mode)
    begin = hover_design(model, trajectory.q0, tol, dt, mode)
    assert end.lqr.P is not None
    Ks, _ = tvlqr([a for a, _ in discrete], [b for _, b in discrete], Qs, Rs, end.lqr.P)
    return Schedule(
        trajectory.t0, dt, Ks, [lin.u for lin in lins], end.lqr, begin.lqr, lins, discrete
    )
