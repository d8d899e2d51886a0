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
    neg_vmax: np.ndarray
    neg_emax: np.ndarray
    inv_scale: np.ndarray
    inv_vt: np.ndarray
    any_viscous: bool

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
            -vmax,
            -emax,
            1.0 / scale,
            1.0 / np.maximum(ch[1], 1e-9),
            bool(np.count_nonzero(ch[4])),
        )


@dataclass(frozen=True)
class ModeMasks:
    """What a combination of joint modes means for the per-mode law, worked out once per
    combination (modes change rarely): masks, where each mode's command values sit, and the
    mode's gains with the drives' substep (ms) folded into the integral terms."""

    idle: np.ndarray
    position: np.ndarray
    effort: np.ndarray
    """external_effort or effort: every gain is zeroed inside the envelope."""
    wall_position: np.ndarray
    """Modes whose position loop acts only outside the envelope (velocity and the effort modes)."""
    compensated: np.ndarray
    """Modes with model feed-forward (position, velocity, external_effort), as 0/1."""
    v_index: np.ndarray
    a_index: np.ndarray
    """Where each joint's velocity and acceleration feed-forward sit in the flattened
    command (position: values 1 and 2; velocity: 0 and 1); `v_on`: the joints that have
    them at all."""
    v_on: np.ndarray
    gains: np.ndarray
    v_clip: np.ndarray
    """The bound on the drive's velocity target, motor units: velocity_max, except in position
    mode, where the motor clips the commanded feed-forward (the plan does) but not what its
    position loop asks for, so a step it cannot follow overspeeds and trips the limit check."""
    any_effort: bool
    any_wall: bool
    integrate_pos: bool
    integrate_vel: bool

    @classmethod
    def of(cls, modes: np.ndarray, t: JointTables, per_ms: float) -> ModeMasks:
        idle, pos, vel = modes == _IDLE, modes == _POSITION, modes == _VELOCITY
        ext, raw = modes == _EXTERNAL_EFFORT, modes == _EFFORT
        effort, wall = ext | raw, vel | ext | raw
        base = 3 * np.arange(NUM_JOINTS)
        gains = t.gains[modes, :, t.index].T.copy()
        gains[1] *= per_ms
        gains[5] *= per_ms
        return cls(
            idle,
            pos,
            effort,
            wall,
            (pos | vel | ext).astype(float),
            base + np.where(pos, 1, 0),
            base + np.where(pos, 2, 1),
            pos | vel,
            gains,
            np.where(pos, np.inf, t.vmax_motor),
            bool(np.count_nonzero(effort)),
            bool(np.count_nonzero(wall)),
            bool(np.count_nonzero(gains[1])),
            bool(np.count_nonzero(gains[5])),
        )


@dataclass(frozen=True)
class Plan:
    """What the drives hold for one tick, in motor units, with the mode's gains applied.

    Everything the cascade multiplies by is worked out once per tick here, so each of the
    drives' substeps is a short, fixed run of array operations.
    """

    s_target: np.ndarray
    """Position target × scale."""
    s_v_ff: np.ndarray
    kp_pos: np.ndarray
    ki_pos: np.ndarray
    """Integral gain × milliseconds per substep (the drive integrates once per ms)."""
    imax_pos: np.ndarray
    kp_vel: np.ndarray
    ki_vel: np.ndarray
    imax_vel: np.ndarray
    tau_motor: np.ndarray
    """Effort feed-forward in motor units (τ_ff / scale)."""
    brake: np.ndarray | None
    """The joints in an effort mode (braked to their velocity limit), None if none are."""
    v_clip: np.ndarray
    integrate_pos: bool
    integrate_vel: bool
    """Whether any joint's integral gain is non-zero (most modes have no ki)."""


def friction_compensation(qd: np.ndarray, tau_id: np.ndarray, t: JointTables) -> np.ndarray:
    """The vendor's friction model: f = c0 + c1·|τ_ID| + cv·|v|, smoothed below v_t."""
    f = t.c0 + t.c1 * np.abs(tau_id)
    if t.any_viscous:
        f = f + t.cv * np.abs(qd)
    return f * np.minimum(np.maximum(qd * t.inv_vt, -1.0), 1.0)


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
    flat = cmd.ravel()
    held = np.where(m.position, cmd[:, 0], q)
    target = np.where(m.idle, q, np.minimum(np.maximum(held, t.pmin), t.pmax))
    # np.where, not a multiply by 0/1: a value a mode does not read may be anything, NaN too.
    v_ff = np.minimum(np.maximum(np.where(m.v_on, flat[m.v_index], 0.0), t.neg_vmax), t.vmax)
    a_ff = np.where(m.v_on, flat[m.a_index], 0.0)
    tau_id = dynamics.inverse_dynamics(q, qd, a_ff)
    comp = tau_id + friction_compensation(qd, tau_id, t)
    tau_ff = comp * m.compensated
    if m.any_effort:
        effort_cmd = np.minimum(np.maximum(cmd[:, 0], t.neg_emax), t.emax)
        tau_ff += np.where(m.effort, effort_cmd, 0.0)
    tau_ff *= t.corr
    g = m.gains
    kp_pos, ki_pos, imax_pos = g[0], g[1], g[3]
    kp_vel, ki_vel, imax_vel = g[4], g[5], g[7]
    if m.any_wall:
        inside = (t.pmin < q) & (q < t.pmax) & (np.abs(qd) < t.vmax)
        keep_pos = ~(m.wall_position & inside)
        kp_pos, ki_pos, imax_pos = kp_pos * keep_pos, ki_pos * keep_pos, imax_pos * keep_pos
        if m.any_effort:
            keep_vel = ~(m.effort & inside)
            kp_vel, ki_vel, imax_vel = kp_vel * keep_vel, ki_vel * keep_vel, imax_vel * keep_vel
    s = t.scale
    return (
        Plan(
            s * target,
            s * v_ff,
            kp_pos,
            ki_pos,
            imax_pos,
            kp_vel,
            ki_vel,
            imax_vel,
            tau_ff * t.inv_scale,
            m.effort if m.any_effort else None,
            m.v_clip,
            m.integrate_pos,
            m.integrate_vel,
        ),
        comp,
    )


class Drives:
    """The motor drives' cascade, in motor units: position P(I) → velocity PI → effort.

    The drive integrates `ki × error` once per millisecond (the gains' units are not
    published; this keeps the idle hold and the vendor's imax figures plausible). The
    gripper's drive works on the pinion angle, θ = x / pitch_circle_radius. An integrator
    whose gain is zero and which holds nothing is skipped (most modes have no ki).
    """

    def __init__(self) -> None:
        self.i_pos = np.zeros(NUM_JOINTS)
        self.i_vel = np.zeros(NUM_JOINTS)
        self._pos_live = self._vel_live = False
        """An integrator may hold something (it ran since the last full reset)."""

    def reset(self, joints: int | slice = slice(None)) -> None:
        self.i_pos[joints] = 0.0
        self.i_vel[joints] = 0.0
        if joints == slice(None):
            self._pos_live = self._vel_live = False

    def effort(
        self, p: Plan, t: JointTables, q: np.ndarray, qd: np.ndarray, out_scale: np.ndarray
    ) -> np.ndarray:
        """The effort (N·m, N) the motors apply for the next substep; `out_scale` turns motor
        units into joint effort (scale / the true effort correction)."""
        e_pos = p.s_target - t.scale * q
        v_target = p.kp_pos * e_pos + p.s_v_ff
        if p.integrate_pos or self._pos_live:
            self.i_pos = _clip(self.i_pos + p.ki_pos * e_pos, p.imax_pos)
            self._pos_live = True
            v_target += self.i_pos
        s_qd = t.scale * qd
        if p.brake is not None:
            # In the effort modes an overspeeding joint is braked to its velocity limit.
            over = p.brake & (np.abs(qd) >= t.vmax)
            if np.count_nonzero(over):
                v_target = np.where(over, s_qd, v_target)
        e_vel = _clip(v_target, p.v_clip) - s_qd
        motor = p.kp_vel * e_vel + p.tau_motor
        if p.integrate_vel or self._vel_live:
            self.i_vel = _clip(self.i_vel + p.ki_vel * e_vel, p.imax_vel)
            self._vel_live = True
            motor += self.i_vel
        return _clip(motor * out_scale, t.emax)


def _clip(x: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """x limited to ±bound: two ufuncs, cheaper than `np.clip` on arrays of seven."""
    return np.minimum(np.maximum(x, -bound), bound)
