"""The motor drives: per-joint tables, the gains of each combination of modes, the cascade.

The firmware plans once per tick (targets, feed-forward, the gains of each joint's mode); the
drives then close position-P(I) -> velocity-PI -> effort at their own rate inside the tick.
The arithmetic is joint by joint in `cascade` (compiled); this module holds what it reads.
"""

from __future__ import annotations

from dataclasses import astuple, dataclass
from typing import Any

import numpy as np

from protocol.description import ArmDescription
from protocol.wire import Mode

from . import cascade
from .cascade import PLAN_ROWS, TABLE_ROWS

NUM_JOINTS = 7
GRIPPER = 6


@dataclass(frozen=True)
class JointTables:
    """Limits, calibration and gains as per-joint arrays: what the loop reads every tick."""

    pmin: np.ndarray
    pmax: np.ndarray
    ptol: np.ndarray
    vmax: np.ndarray
    vtol: np.ndarray
    emax: np.ndarray
    etol: np.ndarray
    corr: np.ndarray
    vt: np.ndarray
    c0: np.ndarray
    c1: np.ndarray
    cv: np.ndarray
    offset: np.ndarray
    gains: np.ndarray
    """(mode, 8, joint): position kp, ki, kd, imax, then velocity kp, ki, kd, imax."""
    scale: np.ndarray
    """Motor units per joint unit: 1 for the arm, 1 / pitch_circle_radius for the gripper."""
    rows: np.ndarray
    """The per-joint constants the compiled loops read, one row each (`cascade.TABLE_ROWS`):
    among them the error bounds (limit ± tolerance) and velocity_max in motor units (the
    gripper's pinion turns 1/r rad per metre)."""
    inv_emax_sq: np.ndarray

    @classmethod
    def of(cls, d: ArmDescription) -> JointTables:
        lim = np.array([astuple(x) for x in d.joint_limits], dtype=float).T
        ch = np.array([astuple(x) for x in d.joint_characteristics], dtype=float).T
        gains = np.zeros((len(Mode), 8, NUM_JOINTS))
        for j, params in enumerate(d.motor_parameters):
            for mode in Mode:
                mp = params.for_mode(mode)
                gains[mode, :, j] = astuple(mp.position) + astuple(mp.velocity)
        scale = np.ones(NUM_JOINTS)
        if d.end_effector.pitch_circle_radius > 0:
            scale[GRIPPER] = 1.0 / d.end_effector.pitch_circle_radius
        pmin, pmax, ptol, vmax, vtol, emax, etol = lim
        corr, vt, c0, c1, cv, _offset = ch
        row = {
            "pmin": pmin, "pmax": pmax, "vmax": vmax, "emax": emax, "corr": corr, "c0": c0,
            "c1": c1, "cv": cv, "inv_vt": 1.0 / np.maximum(vt, 1e-9), "scale": scale,
            "inv_scale": 1.0 / scale, "vmax_motor": scale * vmax, "p_lo": pmin - ptol,
            "p_hi": pmax + ptol, "v_limit": vmax + vtol, "e_limit": emax + etol,
        }  # fmt: skip
        rows = np.array([row[name] for name in TABLE_ROWS])
        return cls(*lim, *ch, gains, scale, rows, 1.0 / emax**2)  # type: ignore[call-arg]


@dataclass(frozen=True)
class ModeGains:
    """The gains of a combination of joint modes, worked out once per combination (modes
    change rarely), with the drives' substep (ms) folded into the integral terms."""

    gains: np.ndarray
    """(8, joint), as in `JointTables.gains`."""
    integrate: np.ndarray
    """Whether any joint's position (0) or velocity (1) integral gain is non-zero."""

    @classmethod
    def of(cls, modes: np.ndarray, t: JointTables, per_ms: float) -> ModeGains:
        gains = t.gains[modes, :, np.arange(NUM_JOINTS)].T.copy()
        gains[1] *= per_ms
        gains[5] *= per_ms
        integrate = np.array([np.count_nonzero(gains[1]), np.count_nonzero(gains[5])]) > 0
        return cls(gains, integrate.astype(np.intp))


class Drives:
    """The motor drives' cascade, in motor units: position P(I) → velocity PI → effort.

    The drive integrates `ki × error` once per millisecond (the gains' units are not
    published; this keeps the idle hold and the vendor's imax figures plausible). The
    gripper's drive works on the pinion angle, θ = x / pitch_circle_radius. An integrator
    whose gain is zero and which holds nothing is skipped (most modes have no ki).
    """

    def __init__(self) -> None:
        cascade.compile_all()
        self.integrators = np.zeros((2, NUM_JOINTS))
        """Position (row 0) and velocity (row 1) integrators, motor units."""
        self.plan = np.zeros((len(PLAN_ROWS), NUM_JOINTS))
        self._live = np.zeros(2, dtype=np.intp)
        """An integrator may hold something (it ran since the last full reset)."""
        self._a_ff = np.zeros(NUM_JOINTS)

    def reset(self, joints: int | slice = slice(None)) -> None:
        self.integrators[:, joints] = 0.0
        if joints == slice(None):
            self._live[:] = 0

    def plan_tick(
        self,
        t: JointTables,
        g: ModeGains,
        modes: np.ndarray,
        cmd: np.ndarray,
        q: np.ndarray,
        qd: np.ndarray,
        dynamics: Any,
    ) -> np.ndarray:
        """The per-mode law for one tick (see `cascade.targets` and `cascade.feedforward`):
        fills `plan` and returns the compensation (inverse dynamics + friction) it was built
        on, which the controller reports as the part of the effort that is not external."""
        cascade.targets(t.rows, modes, cmd, q, self.plan, self._a_ff)
        tau_id = dynamics.inverse_dynamics(q, qd, self._a_ff)
        comp = np.empty(NUM_JOINTS)
        cascade.feedforward(t.rows, g.gains, modes, cmd, q, qd, tau_id, self.plan, comp)
        return comp

    def effort(
        self, t: JointTables, g: ModeGains, modes: np.ndarray, q: np.ndarray, qd: np.ndarray,
        out_scale: np.ndarray,
    ) -> np.ndarray:  # fmt: skip
        """The effort (N·m, N) the motors apply for the next substep of the tick `plan_tick`
        planned with `g`; `out_scale` turns motor units into joint effort (scale / the true
        effort correction)."""
        effort = np.empty(NUM_JOINTS)
        cascade.drive(
            t.rows, self.plan, modes, q, qd, out_scale, self.integrators, g.integrate,
            self._live, effort,
        )  # fmt: skip
        return effort
