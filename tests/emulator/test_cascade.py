"""The firmware's compiled loops (`emulator.core.cascade`) as functions of arrays.

The per-mode laws are pinned down through the station and the vendor driver elsewhere; here,
that numba's machine code computes what the Python source says, on any modes and any values
a datagram can carry (NaN and infinities included), and the law's corners read directly.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from emulator.core import cascade, plants
from emulator.core.cascade import KP_POS, S_TARGET, S_V_FF, V_CLIP
from emulator.core.drives import NUM_JOINTS, JointTables, ModeGains
from harness.inprocess import daemon
from protocol.description import standard_wxai_v0
from protocol.wire import Mode

TABLES = JointTables.of(standard_wxai_v0())
GAINS = {m: ModeGains.of(np.full(NUM_JOINTS, int(m), dtype=np.intp), TABLES, 1.0) for m in Mode}

values = st.floats(allow_nan=True, allow_infinity=True, width=64)
joint_values = st.lists(values, min_size=NUM_JOINTS, max_size=NUM_JOINTS).map(np.array)
modes_st = st.lists(
    st.sampled_from([int(m) for m in Mode]), min_size=NUM_JOINTS, max_size=NUM_JOINTS
).map(lambda m: np.array(m, dtype=np.intp))
commands = st.lists(values, min_size=3 * NUM_JOINTS, max_size=3 * NUM_JOINTS).map(
    lambda v: np.array(v).reshape(NUM_JOINTS, 3)
)


def both(fn: Any, *args: Any) -> tuple[Any, Any, list[np.ndarray], list[np.ndarray]]:
    """`fn` compiled and as Python, each on its own copy of the arrays it may write."""
    mine = [a.copy() if isinstance(a, np.ndarray) else a for a in args]
    theirs = [a.copy() if isinstance(a, np.ndarray) else a for a in args]
    return fn(*mine), fn.py_func(*theirs), mine, theirs


def assert_same(compiled: list[np.ndarray], python: list[np.ndarray]) -> None:
    for a, b in zip(compiled, python, strict=True):
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b)  # NaN equals NaN here


@settings(max_examples=200, deadline=None)
@given(modes=modes_st, cmd=commands, q=joint_values, qd=joint_values, tau=joint_values)
def test_the_compiled_law_computes_what_its_source_says(
    modes: np.ndarray, cmd: np.ndarray, q: np.ndarray, qd: np.ndarray, tau: np.ndarray
) -> None:
    plan = np.zeros((len(cascade.PLAN_ROWS), NUM_JOINTS))
    gains = GAINS[Mode(int(modes[0]))].gains
    with np.errstate(all="ignore"):
        *_, a, b = both(cascade.targets, TABLES.rows, modes, cmd, q, plan, np.zeros(NUM_JOINTS))
        assert_same(a, b)
        plan = a[4]
        comp = np.zeros(NUM_JOINTS)
        *_, a, b = both(cascade.feedforward, TABLES.rows, gains, modes, cmd, q, qd, tau, plan, comp)
        assert_same(a, b)
        plan = a[7]
        flags = np.array([1, 0], dtype=np.intp)
        args = (TABLES.rows, plan, modes, q, qd, np.ones(NUM_JOINTS), np.zeros((2, NUM_JOINTS)))
        *_, a, b = both(cascade.drive, *args, flags, flags.copy(), np.zeros(NUM_JOINTS))
        assert_same(a, b)
        effort = a[-1]
        code, py_code, *_ = both(cascade.first_limit, TABLES.rows, modes, q, qd, effort)
    assert code == py_code


def law(mode: Mode, cmd: np.ndarray, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    modes = np.full(NUM_JOINTS, int(mode), dtype=np.intp)
    plan = np.zeros((len(cascade.PLAN_ROWS), NUM_JOINTS))
    a_ff = np.zeros(NUM_JOINTS)
    cascade.targets(TABLES.rows, modes, cmd, q, plan, a_ff)
    cascade.feedforward(
        TABLES.rows, GAINS[mode].gains, modes, cmd, q, qd, np.zeros(NUM_JOINTS), plan, a_ff
    )
    return plan


def test_position_mode_clips_its_target_to_the_limits_and_not_its_loop() -> None:
    cmd = np.zeros((NUM_JOINTS, 3))
    cmd[1, 0] = 99.0  # beyond joint 1's upper limit
    plan = law(Mode.POSITION, cmd, np.full(NUM_JOINTS, 0.1), np.zeros(NUM_JOINTS))
    assert plan[S_TARGET, 1] == TABLES.pmax[1] * TABLES.scale[1]
    assert np.all(np.isinf(plan[V_CLIP]))  # what its position loop asks for is not clipped


def test_velocity_mode_acts_as_a_wall_only_outside_the_envelope() -> None:
    cmd = np.zeros((NUM_JOINTS, 3))
    cmd[:, 0] = 0.2
    inside = (TABLES.pmin + TABLES.pmax) / 2
    plan = law(Mode.VELOCITY, cmd, inside, np.zeros(NUM_JOINTS))
    assert np.all(plan[KP_POS] == 0.0)
    np.testing.assert_allclose(plan[S_V_FF], 0.2 * TABLES.scale)
    outside = TABLES.pmax + 0.01
    plan = law(Mode.VELOCITY, cmd, outside, np.zeros(NUM_JOINTS))
    np.testing.assert_array_equal(plan[KP_POS], GAINS[Mode.VELOCITY].gains[0])


def test_a_mode_reads_only_its_own_values() -> None:
    cmd = np.full((NUM_JOINTS, 3), np.nan)
    cmd[:, 0] = 0.0  # velocity mode reads values 0 and 1: a NaN in 2 must not reach the plan
    cmd[:, 1] = 0.0
    plan = law(Mode.VELOCITY, cmd, np.zeros(NUM_JOINTS), np.zeros(NUM_JOINTS))
    assert np.all(np.isfinite(plan))


@settings(max_examples=200, deadline=None)
@given(rows=st.lists(joint_values, min_size=6, max_size=6))
def test_the_reply_rows_are_the_values_cast_to_float32(rows: list[np.ndarray]) -> None:
    q, qd, effort, external, rotor, driver = rows
    packed = np.empty((NUM_JOINTS, 6), dtype="<f4")
    cascade.pack_joints(q, qd, effort, external, np.stack((rotor, driver)), packed)
    with np.errstate(over="ignore"):  # a double beyond float32's range: ±inf, as numpy casts
        expected = np.stack(rows, axis=1).astype("<f4")
    np.testing.assert_array_equal(packed, expected)


def test_a_loop_numba_cannot_cache_is_compiled_all_the_same(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With nowhere to write its cache (a user with no home on a read-only file system, or
    here a function with no source file) numba refuses `cache=True`: the loop still runs,
    compiled at each start, and the daemon says so."""
    monkeypatch.setattr(cascade, "CACHED", True)
    namespace: dict[str, Any] = {}
    exec("def twice(x):\n    return 2 * x\n", namespace)
    twice = cascade.compiled(namespace["twice"])
    assert twice(21) == 42
    assert cascade.CACHED is False


async def test_a_daemon_whose_loops_numba_cannot_cache_says_so(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(cascade, "CACHED", False)
    with caplog.at_level(logging.WARNING, logger="emulator"):
        async with daemon("--plant", "double-integrator"):
            pass
    said = [r.getMessage() for r in caplog.records if getattr(r, "event", "") == "numba_cache"]
    assert len(said) == 1 and "NUMBA_CACHE_DIR" in said[0]


finite = st.floats(min_value=-1e3, max_value=1e3).map(float)
finite_joints = st.lists(finite, min_size=NUM_JOINTS, max_size=NUM_JOINTS).map(np.array)


@settings(max_examples=100, deadline=None)
@given(q=finite_joints, qd=finite_joints, effort=finite_joints, external=finite_joints)
def test_the_double_integrator_steps_exactly_under_a_constant_acceleration(
    q: np.ndarray, qd: np.ndarray, effort: np.ndarray, external: np.ndarray
) -> None:
    dt = 0.001
    a = effort + external
    *_, mine, theirs = both(plants._integrate, q, qd, effort, external, dt)
    assert_same(mine, theirs)
    np.testing.assert_allclose(mine[0], q + qd * dt + 0.5 * a * dt * dt, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(mine[1], qd + a * dt, rtol=1e-12, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(q=joint_values, qd=joint_values, qdd=joint_values)
def test_the_firmware_model_takes_the_wire_joints_with_the_right_finger_mirrored(
    q: np.ndarray, qd: np.ndarray, qdd: np.ndarray
) -> None:
    *_, mine, theirs = both(plants._spread, q, qd, qdd, *np.zeros((3, 8)))
    assert_same(mine, theirs)
    for got, wire in zip(mine[3:], (q, qd, qdd), strict=True):
        np.testing.assert_array_equal(got, np.append(wire, wire[6]))


@settings(max_examples=100, deadline=None)
@given(total=joint_values, x=joint_values)
def test_the_mean_square_effort_accumulates_each_square(total: np.ndarray, x: np.ndarray) -> None:
    with np.errstate(all="ignore"):
        *_, mine, theirs = both(cascade.add_square, total, x)
        assert_same(mine, theirs)
        np.testing.assert_array_equal(mine[0], total + x**2)


@settings(max_examples=100, deadline=None)
@given(q=joint_values, qd=joint_values, offset=joint_values, bias=joint_values)
def test_the_encoders_read_the_true_state_less_the_offset_plus_the_bias(
    q: np.ndarray, qd: np.ndarray, offset: np.ndarray, bias: np.ndarray
) -> None:
    with np.errstate(all="ignore"):
        args = (q, qd, offset, bias, np.zeros(NUM_JOINTS), np.zeros(NUM_JOINTS))
        *_, mine, theirs = both(cascade.encoders, *args)
        assert_same(mine, theirs)
        np.testing.assert_array_equal(mine[4], q - offset + bias)
    np.testing.assert_array_equal(mine[5], qd)


@settings(max_examples=100, deadline=None)
@given(applied=joint_values, scale=joint_values, compensation=joint_values)
def test_a_sample_reports_the_calibrated_effort_and_what_is_not_compensation(
    applied: np.ndarray, scale: np.ndarray, compensation: np.ndarray
) -> None:
    with np.errstate(all="ignore"):
        out = (np.zeros(NUM_JOINTS), np.zeros(NUM_JOINTS))
        *_, mine, theirs = both(cascade.report, applied, scale, compensation, *out)
        assert_same(mine, theirs)
        np.testing.assert_array_equal(mine[3], applied * scale)
        np.testing.assert_array_equal(mine[4], applied * scale - compensation)
