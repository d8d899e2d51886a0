"""The motor drives: per-joint tables, per-mode masks and the cascade they close.

The firmware plans once per tick (targets, feed-forward, the gains of each joint's mode); the
drives then close position-P(I) -> velocity-PI -> effort at their own rate inside the tick.
Everything is an array over joints, so one tick is a fixed number of numpy operations.
"""

from __future__ import annotations

from dataclasses import astuple, dataclass
from typing import Any

import numpy as np

from protocol.description import ArmDescription
from protocol.wire import Mode

NUM_JOINTS = 7
GRIPPER = 6
_IDLE, _POSITION, _VELOCITY, _EXTERNAL_EFFORT, _EFFORT = (int(m) for m in Mode)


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
    index: np.ndarray
    p_lo: np.ndarray
    p_hi: np.ndarray
    v_limit: np.ndarray
    e_limit: np.ndarray
    """The error bounds: limit ± tolerance."""
    inv_emax_sq: np.ndarray
    vmax_motor: np.ndarray
    """velocity_max in motor units (the gripper's pinion turns 1/r rad per metre)."""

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
        return cls(
            *lim,
            *ch,
            gains,
            scale,
            np.arange(NUM_JOINTS),  # type: ignore[call-arg]
            pmin - ptol,
            pmax + ptol,
            vmax + vtol,
            emax + etol,
            1.0 / emax**2,
            scale * vmax,
        )


@dataclass(frozen=True)
class ModeMasks:
    idle: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    external: np.ndarray
    raw: np.ndarray
    effort: np.ndarray
    """external_effort or effort: every gain is zeroed inside the envelope."""
    wall_position: np.ndarray
    """Modes whose position loop acts only outside the envelope (velocity and the effort modes)."""
    compensated: np.ndarray
    """Modes with model feed-forward (position, velocity, external_effort)."""
    gains: np.ndarray

    @classmethod
    def of(cls, modes: np.ndarray, t: JointTables) -> ModeMasks:
        idle, pos, vel = modes == _IDLE, modes == _POSITION, modes == _VELOCITY
        ext, raw = modes == _EXTERNAL_EFFORT, modes == _EFFORT
        return cls(
            idle,
            pos,
            vel,
            ext,
            raw,
            ext | raw,
            vel | ext | raw,
            pos | vel | ext,
            t.gains[modes, :, t.index].T.copy(),
        )


@dataclass(frozen=True)
class Plan:
    """What the drives hold for one tick."""

    target: np.ndarray
    v_ff: np.ndarray
    tau_ff: np.ndarray
    gains: np.ndarray
    effort_mode: np.ndarray


def friction_compensation(
    qd: np.ndarray,
    tau_id: np.ndarray,
    c0: np.ndarray,
    c1: np.ndarray,
    cv: np.ndarray,
    vt: np.ndarray,
) -> np.ndarray:
    """The vendor's friction model: f = c0 + c1·|τ_ID| + cv·|v|, smoothed below v_t."""
    f = c0 + c1 * np.abs(tau_id) + cv * np.abs(qd)
    return f * np.minimum(np.maximum(qd / np.maximum(vt, 1e-9), -1.0), 1.0)


def plan(
    t: JointTables,
    m: ModeMasks,
    cmd: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    dynamics: Any,
) -> tuple[Plan, np.ndarray]:
    """The per-mode law: targets, feed-forward and active gains for one tick.

    position: target = clipped command, v_ff and a_ff from the command, model feed-forward.
    velocity: target = measured (clamped), v_ff = command, a_ff, model feed-forward; the
    position loop acts only outside the envelope (limits, velocity_max): a soft wall.
    external_effort: command + model compensation; effort: the raw command; both with
    every gain zeroed inside the envelope. idle: the idle gains hold the measured pose.
    Returns the plan and the compensation (inverse dynamics + friction) it was built on,
    which the controller reports as the part of the effort that is not external.
    """
    is_pos, is_vel = m.position, m.velocity
    inside = (t.pmin < q) & (q < t.pmax) & (np.abs(qd) < t.vmax)
    clamped = np.minimum(np.maximum(q, t.pmin), t.pmax)
    target = np.where(is_pos, np.minimum(np.maximum(cmd[:, 0], t.pmin), t.pmax), clamped)
    target = np.where(m.idle, q, target)
    v_cmd = np.where(is_pos, cmd[:, 1], np.where(is_vel, cmd[:, 0], 0.0))
    v_ff = np.minimum(np.maximum(v_cmd, -t.vmax), t.vmax)
    a_ff = np.where(is_pos, cmd[:, 2], np.where(is_vel, cmd[:, 1], 0.0))
    effort_cmd = np.minimum(np.maximum(cmd[:, 0], -t.emax), t.emax)
    tau_id = dynamics.inverse_dynamics(q, qd, a_ff)
    comp = tau_id + friction_compensation(qd, tau_id, t.c0, t.c1, t.cv, t.vt)
    tau_ff = t.corr * (comp * m.compensated + effort_cmd * m.effort)
    gains = m.gains.copy()
    gains[0:4] *= ~(m.wall_position & inside)
    gains[4:8] *= ~(m.effort & inside)
    return Plan(target, v_ff, tau_ff, gains, m.effort), comp


class Drives:
    """The motor drives' cascade, in motor units: position P(I) → velocity PI → effort.

    The drive integrates `ki × error` once per millisecond (the gains' units are not
    published; this keeps the idle hold and the vendor's imax figures plausible). The
    gripper's drive works on the pinion angle, θ = x / pitch_circle_radius.
    """

    def __init__(self) -> None:
        self.i_pos = np.zeros(NUM_JOINTS)
        self.i_vel = np.zeros(NUM_JOINTS)

    def reset(self, joints: int | slice = slice(None)) -> None:
        self.i_pos[joints] = 0.0
        self.i_vel[joints] = 0.0

    def effort(
        self,
        p: Plan,
        t: JointTables,
        q: np.ndarray,
        qd: np.ndarray,
        h: float,
        true_correction: np.ndarray,
    ) -> np.ndarray:
        """The effort (N·m, N) the motors apply for the next `h` seconds."""
        g, s = p.gains, t.scale
        per_ms = h * 1e3
        e_pos = s * (p.target - q)
        self.i_pos = _clip(self.i_pos + g[1] * e_pos * per_ms, g[3])
        v_target = g[0] * e_pos + self.i_pos + s * p.v_ff
        # In the effort modes an overspeeding joint is braked to its velocity limit.
        v_target = np.where(p.effort_mode & (np.abs(qd) >= t.vmax), s * qd, v_target)
        v_target = _clip(v_target, t.vmax_motor)
        e_vel = v_target - s * qd
        self.i_vel = _clip(self.i_vel + g[5] * e_vel * per_ms, g[7])
        motor = g[4] * e_vel + self.i_vel + p.tau_ff / s
        return _clip(motor * s / true_correction, t.emax)


def _clip(x: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """x limited to ±bound: two ufuncs, cheaper than `np.clip` on arrays of seven."""
    return np.minimum(np.maximum(x, -bound), bound)
