"""The per-joint law, the drives' cascade, the limit check and the reply's joint rows, written
joint by joint and compiled by numba.

Why compiled: every array here has seven elements, and a numpy call on seven elements costs
about a microsecond of call overhead whatever it computes. Written as numpy, the law and the
cascade were some ninety such calls a tick, most of the tick's time; as loops over the joints
compiled to machine code they are five calls. The loops also read closer to the vendor's
description than masks do: one joint, its mode, its limits, its gains.

Each function runs as plain Python too (`NUMBA_DISABLE_JIT=1`), which is how to step through
it in a debugger. The arrays are packed by row (`TABLE_ROWS`, `PLAN_ROWS`): a compiled call
costs about 0.1 µs per array argument, so one (rows, 7) array beats a dataclass of seven.

NaN: a value a mode does not read may be anything (the codec passes it through), so each
branch reads only its own mode's values; `_clamp` keeps a NaN it is given, as numpy's
minimum/maximum do, so a plant driven to NaN stays visibly NaN.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numpy as np
from numba import njit

from protocol.wire import Mode

F = TypeVar("F", bound=Callable[..., Any])

CACHED = True
"""Whether numba had a directory to cache its machine code in (the module's `__pycache__`, the
user's cache directory or NUMBA_CACHE_DIR). Without one, as for a user with no home on a
read-only file system, each start compiles afresh: seconds, not the cache's half second."""


def compiled(fn: F) -> F:
    """`fn` compiled by numba on its first call, its machine code cached where numba can."""
    global CACHED
    try:
        return cast(F, njit(cache=True)(fn))
    except RuntimeError:  # numba found nowhere to write its cache
        CACHED = False
        return cast(F, njit(fn))


_IDLE, _POSITION, _VELOCITY, _EXTERNAL_EFFORT, _EFFORT = (int(m) for m in Mode)

TABLE_ROWS = (
    "pmin", "pmax", "vmax", "emax", "corr", "c0", "c1", "cv", "inv_vt", "scale", "inv_scale",
    "vmax_motor", "p_lo", "p_hi", "v_limit", "e_limit",
)  # fmt: skip
"""The rows of `JointTables.rows`, the per-joint constants the compiled loops read."""
(PMIN, PMAX, VMAX, EMAX, CORR, C0, C1, CV, INV_VT, SCALE, INV_SCALE, VMAX_MOTOR,
 P_LO, P_HI, V_LIMIT, E_LIMIT) = range(len(TABLE_ROWS))  # fmt: skip

PLAN_ROWS = (
    "s_target", "s_v_ff", "kp_pos", "ki_pos", "imax_pos", "kp_vel", "ki_vel", "imax_vel",
    "tau_motor", "v_clip",
)  # fmt: skip
"""What the drives hold for one tick, in motor units, with the mode's gains applied:
position target × scale, velocity feed-forward × scale, the position loop's gains (its
integral gain × milliseconds per substep), the velocity loop's, the effort feed-forward
(τ_ff / scale) and the bound on the velocity target."""
(S_TARGET, S_V_FF, KP_POS, KI_POS, IMAX_POS, KP_VEL, KI_VEL, IMAX_VEL, TAU_MOTOR,
 V_CLIP) = range(len(PLAN_ROWS))  # fmt: skip

LIMIT_KINDS = ("position", "velocity", "effort")
"""`first_limit`'s code is joint × 3 + the index of the limit here."""


@compiled
def _clamp(x: float, lo: float, hi: float) -> float:
    if x != x:
        return x
    return min(max(x, lo), hi)


@compiled
def targets(t: np.ndarray, modes: np.ndarray, cmd: np.ndarray, q: np.ndarray,
            plan: np.ndarray, a_ff: np.ndarray) -> None:  # fmt: skip
    """The first half of the per-mode law, before the model's inverse dynamics: each joint's
    position target and velocity feed-forward (into `plan`), and its acceleration
    feed-forward (into `a_ff`, what the inverse dynamics is asked for).

    position: the clipped command, with the command's v_ff and a_ff; velocity: the measured
    position (clamped), v_ff and a_ff from the command; the effort modes: the measured
    position (clamped), no feed-forward; idle: the measured position."""
    for j in range(q.shape[0]):
        mode = modes[j]
        held, v, a = q[j], 0.0, 0.0
        if mode == _POSITION:
            held, v, a = cmd[j, 0], cmd[j, 1], cmd[j, 2]
        elif mode == _VELOCITY:
            v, a = cmd[j, 0], cmd[j, 1]
        target = q[j] if mode == _IDLE else _clamp(held, t[PMIN, j], t[PMAX, j])
        plan[S_TARGET, j] = t[SCALE, j] * target
        plan[S_V_FF, j] = t[SCALE, j] * _clamp(v, -t[VMAX, j], t[VMAX, j])
        a_ff[j] = a


@compiled
def feedforward(t: np.ndarray, gains: np.ndarray, modes: np.ndarray, cmd: np.ndarray,
                q: np.ndarray, qd: np.ndarray, tau_id: np.ndarray, plan: np.ndarray,
                comp: np.ndarray) -> None:  # fmt: skip
    """The second half: the effort feed-forward and the gains each joint's mode leaves on.

    `comp` is the compensation the firmware computes, τ_ID plus the vendor's friction model,
    f = c0 + c1·|τ_ID| + cv·|v|, smoothed below v_t. position, velocity and external_effort
    feed it forward; external_effort and effort add their (clipped) command. Outside
    position mode the position loop acts only outside the envelope (limits, velocity_max):
    a soft wall; in the effort modes the velocity loop too."""
    for j in range(q.shape[0]):
        mode = modes[j]
        f = t[C0, j] + t[C1, j] * abs(tau_id[j])
        if t[CV, j] != 0.0:
            f += t[CV, j] * abs(qd[j])
        comp[j] = tau_id[j] + f * _clamp(qd[j] * t[INV_VT, j], -1.0, 1.0)
        effort_mode = mode in (_EXTERNAL_EFFORT, _EFFORT)
        compensated = 0.0 if mode in (_IDLE, _EFFORT) else 1.0
        tau_ff = comp[j] * compensated
        if effort_mode:
            tau_ff += _clamp(cmd[j, 0], -t[EMAX, j], t[EMAX, j])
        tau_ff *= t[CORR, j]
        plan[TAU_MOTOR, j] = tau_ff * t[INV_SCALE, j]
        inside = t[PMIN, j] < q[j] < t[PMAX, j] and abs(qd[j]) < t[VMAX, j]
        keep_pos = 0.0 if inside and mode != _POSITION and mode != _IDLE else 1.0
        keep_vel = 0.0 if inside and effort_mode else 1.0
        plan[KP_POS, j] = gains[0, j] * keep_pos
        plan[KI_POS, j] = gains[1, j] * keep_pos
        plan[IMAX_POS, j] = gains[3, j] * keep_pos
        plan[KP_VEL, j] = gains[4, j] * keep_vel
        plan[KI_VEL, j] = gains[5, j] * keep_vel
        plan[IMAX_VEL, j] = gains[7, j] * keep_vel
        # The motor clips the commanded feed-forward in position mode (the plan did) but not
        # what its position loop asks for: a step it cannot follow overspeeds and trips.
        plan[V_CLIP, j] = np.inf if mode == _POSITION else t[VMAX_MOTOR, j]


@compiled
def drive(t: np.ndarray, plan: np.ndarray, modes: np.ndarray, q: np.ndarray,
          qd: np.ndarray, out_scale: np.ndarray, integrators: np.ndarray,
          integrate: np.ndarray, live: np.ndarray, effort: np.ndarray) -> None:  # fmt: skip
    """One substep of the cascade, position P(I) → velocity PI → effort, into `effort`.

    `integrators` holds the position (row 0) and velocity (row 1) integrators. An integrator
    runs if some joint's gain for it is non-zero (`integrate`) or it may hold something
    (`live`: it ran since its last full reset); one with no gain that holds nothing is
    skipped, as most modes have no ki. `out_scale` turns motor units into joint effort."""
    run_pos = integrate[0] != 0 or live[0] != 0
    run_vel = integrate[1] != 0 or live[1] != 0
    live[0], live[1] = run_pos, run_vel
    for j in range(q.shape[0]):
        scale = t[SCALE, j]
        e_pos = plan[S_TARGET, j] - scale * q[j]
        v_target = plan[KP_POS, j] * e_pos + plan[S_V_FF, j]
        if run_pos:
            bound = plan[IMAX_POS, j]
            integrators[0, j] = _clamp(integrators[0, j] + plan[KI_POS, j] * e_pos, -bound, bound)
            v_target += integrators[0, j]
        s_qd = scale * qd[j]
        mode = modes[j]
        if mode in (_EXTERNAL_EFFORT, _EFFORT) and abs(qd[j]) >= t[VMAX, j]:
            v_target = s_qd  # in the effort modes an overspeeding joint is braked to its limit
        e_vel = _clamp(v_target, -plan[V_CLIP, j], plan[V_CLIP, j]) - s_qd
        motor = plan[KP_VEL, j] * e_vel + plan[TAU_MOTOR, j]
        if run_vel:
            bound = plan[IMAX_VEL, j]
            integrators[1, j] = _clamp(integrators[1, j] + plan[KI_VEL, j] * e_vel, -bound, bound)
            motor += integrators[1, j]
        effort[j] = _clamp(motor * out_scale[j], -t[EMAX, j], t[EMAX, j])


@compiled
def first_limit(t: np.ndarray, modes: np.ndarray, q: np.ndarray, qd: np.ndarray,
                effort: np.ndarray) -> int:  # fmt: skip
    """The first joint outside its limits plus tolerance, as joint × 3 + the index of the
    limit in `LIMIT_KINDS`; -1 if none is. Joints in idle are not checked (firmware 1.8.1)."""
    for j in range(q.shape[0]):
        if modes[j] == _IDLE:
            continue
        if q[j] <= t[P_LO, j] or q[j] >= t[P_HI, j]:
            return 3 * j
        if abs(qd[j]) > t[V_LIMIT, j]:
            return 3 * j + 1
        if abs(effort[j]) > t[E_LIMIT, j]:
            return 3 * j + 2
    return -1


@compiled
def pack_joints(q: np.ndarray, qd: np.ndarray, effort: np.ndarray, external: np.ndarray,
                temperature: np.ndarray, out: np.ndarray) -> None:  # fmt: skip
    """The robot output's joint rows into `out` (joints × 6, float32): position, velocity,
    effort, external effort, rotor and driver temperature. A finite double beyond float32's
    range becomes ±inf, as numpy's cast to float32 makes it."""
    for j in range(q.shape[0]):
        out[j, 0] = q[j]
        out[j, 1] = qd[j]
        out[j, 2] = effort[j]
        out[j, 3] = external[j]
        out[j, 4] = temperature[0, j]
        out[j, 5] = temperature[1, j]


@compiled
def encoders(q_true: np.ndarray, qd_true: np.ndarray, offset: np.ndarray, bias: np.ndarray,
             q: np.ndarray, qd: np.ndarray) -> None:  # fmt: skip
    """What the encoders read, into `q` and `qd`: the true position less the calibration
    offset plus an injected bias; the true velocity."""
    for j in range(q.shape[0]):
        q[j] = q_true[j] - offset[j] + bias[j]
        qd[j] = qd_true[j]


@compiled
def report(applied: np.ndarray, scale: np.ndarray, compensation: np.ndarray,
           reported: np.ndarray, external: np.ndarray) -> None:  # fmt: skip
    """The efforts a sample reports: the applied effort as the firmware's calibration sees it,
    and what of it is not the firmware's own compensation (the external effort)."""
    for j in range(applied.shape[0]):
        reported[j] = applied[j] * scale[j]
        external[j] = reported[j] - compensation[j]


@compiled
def add_square(total: np.ndarray, x: np.ndarray) -> None:
    """`total += x²`, element by element (the temperatures' running mean square effort)."""
    for j in range(x.shape[0]):
        total[j] += x[j] * x[j]


def compile_all() -> None:
    """Compile (or load from numba's cache) every loop here now, on arrays of the right types.

    Called when the first drives are built, so the cost (about half a second, once per
    process, with the cache warm) falls before the daemon's loop starts, not on its first tick."""
    global _compiled
    if _compiled:
        return
    n = 7
    t, plan, v = np.ones((len(TABLE_ROWS), n)), np.zeros((len(PLAN_ROWS), n)), np.zeros(n)
    modes, flags = np.zeros(n, dtype=np.intp), np.zeros(2, dtype=np.intp)
    cmd, gains, two = np.zeros((n, 3)), np.zeros((8, n)), np.zeros((2, n))
    targets(t, modes, cmd, v, plan, v.copy())
    feedforward(t, gains, modes, cmd, v, v, v, plan, v.copy())
    drive(t, plan, modes, v, v, v, two, flags, flags.copy(), v.copy())
    first_limit(t, modes, v, v, v)
    pack_joints(v, v, v, v, two, np.zeros((n, 6), dtype=np.float32))
    add_square(v.copy(), v)
    encoders(v, v, v, v, v.copy(), v.copy())
    report(v, v, v, v.copy(), v.copy())
    _compiled = True


_compiled = False
