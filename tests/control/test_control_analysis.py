"""Delay phase, aliasing and discrete-pole analysis."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from client.control import (
    alias_frequency,
    bryson,
    delay_phase_deg,
    discrete_pole_to_continuous,
    dlqr,
    double_integrator,
    natural_frequency_damping,
    spectral_radius,
)

DT = 0.01


def test_delay_phase_lesson_numbers() -> None:
    assert delay_phase_deg(2.0, 0.100) == pytest.approx(72.0, abs=1e-12)
    assert delay_phase_deg(1.0, 0.250) == pytest.approx(90.0, abs=1e-12)
    assert delay_phase_deg(0.0, 0.5) == 0.0


def test_delay_phase_matches_exp_of_delay() -> None:
    f, tau = 3.7, 0.042
    phase = np.angle(np.exp(-1j * 2 * np.pi * f * tau), deg=True)
    assert -phase == pytest.approx(delay_phase_deg(f, tau), abs=1e-9)


@pytest.mark.parametrize(("f", "tau"), [(-1.0, 0.1), (1.0, -0.1), (math.inf, 0.1), (1, math.nan)])
def test_delay_phase_rejects_bad_arguments(f: float, tau: float) -> None:
    with pytest.raises(ValueError):
        delay_phase_deg(f, tau)


def test_alias_lesson_number() -> None:
    assert alias_frequency(18.0, 30.0) == pytest.approx(12.0, abs=1e-12)


@pytest.mark.parametrize(
    ("f", "fs", "expected"),
    [
        (5.0, 30.0, 5.0),
        (15.0, 30.0, 15.0),
        (30.0, 30.0, 0.0),
        (31.0, 30.0, 1.0),
        (44.0, 30.0, 14.0),
        (46.0, 30.0, 14.0),
        (-18.0, 30.0, 12.0),
        (1001.0, 1000.0, 1.0),
    ],
)
def test_alias_folding(f: float, fs: float, expected: float) -> None:
    assert alias_frequency(f, fs) == pytest.approx(expected, abs=1e-9)


@given(st.floats(min_value=0.0, max_value=500.0), st.floats(min_value=1.0, max_value=200.0))
def test_alias_is_indistinguishable_after_sampling(f: float, fs: float) -> None:
    fa = alias_frequency(f, fs)
    assert 0.0 <= fa <= fs / 2 + 1e-9
    n = np.arange(16)
    np.testing.assert_allclose(
        np.cos(2 * np.pi * f * n / fs), np.cos(2 * np.pi * fa * n / fs), atol=1e-6
    )


def test_alias_rejects_bad_rate() -> None:
    with pytest.raises(ValueError, match="fs_hz"):
        alias_frequency(18.0, 0.0)
    with pytest.raises(ValueError, match="f_hz"):
        alias_frequency(math.nan, 30.0)


def test_discrete_pole_to_continuous_round_trip() -> None:
    s = np.array([-9.79 + 8.0j, -9.79 - 8.0j, -30.0, 0.0])
    z = np.exp(s * DT)
    np.testing.assert_allclose(discrete_pole_to_continuous(z, DT), s, atol=1e-10)
    scalar = discrete_pole_to_continuous(complex(z[0]), DT)
    assert isinstance(scalar, complex)
    assert scalar == pytest.approx(s[0], abs=1e-10)
    # Negative real z sits on the Nyquist line.
    assert discrete_pole_to_continuous(-0.5, DT).imag == pytest.approx(np.pi / DT)


def test_discrete_pole_to_continuous_rejects_zero_and_bad_dt() -> None:
    with pytest.raises(ValueError, match="z = 0"):
        discrete_pole_to_continuous(np.array([0.5, 0.0]), DT)
    with pytest.raises(ValueError, match="dt"):
        discrete_pole_to_continuous(0.5, 0.0)


def test_bryson_design_natural_frequency_and_damping() -> None:
    A, B = double_integrator(DT)
    Q, R = bryson([0.05, 1.0], [8.0])
    _, _, E = dlqr(A, B, Q, R)
    wn, zeta = natural_frequency_damping(E, DT)
    # Lesson's claim: wn ~ 12.6 rad/s, zeta ~ 0.77 (exact: 12.647..., 0.7744...).
    assert round(wn, 1) == 12.6
    assert round(zeta, 2) == 0.77
    assert wn == pytest.approx(12.6474296869, rel=1e-9)
    assert zeta == pytest.approx(0.7743643020, rel=1e-9)


@pytest.mark.parametrize(
    ("r", "wn", "zeta"),
    [(1 / 4, 6.3245027584, 0.7245110426), (1 / 1024, 25.2449496672, 0.9470917277)],
)
def test_other_designs_natural_frequency(r: float, wn: float, zeta: float) -> None:
    A, B = double_integrator(DT)
    _, _, E = dlqr(A, B, np.diag([400.0, 1.0]), r)
    got = natural_frequency_damping(E, DT)
    assert got == pytest.approx((wn, zeta), rel=1e-9)


def test_matches_python_control_damp_for_dominant_pole() -> None:
    A, B = double_integrator(DT)
    K, _, _ = dlqr(A, B, np.diag([400.0, 1.0]), 1 / 64)
    sys = control.ss(A - B @ K, B, np.eye(2), np.zeros((2, 1)), DT)
    wns, zetas, poles = control.damp(sys, doprint=False)
    i = int(np.argmax(np.abs(poles)))
    assert natural_frequency_damping(poles, DT) == pytest.approx((wns[i], zetas[i]), rel=1e-12)


def test_dominant_is_slowest_pole() -> None:
    fast = np.exp(-50.0 * DT)
    slow = np.exp((-2.0 + 3.0j) * DT)
    wn, zeta = natural_frequency_damping([fast, slow, slow.conjugate(), 0.0], DT)
    assert wn == pytest.approx(math.hypot(2.0, 3.0))
    assert zeta == pytest.approx(2.0 / math.hypot(2.0, 3.0))
    wn_real, zeta_real = natural_frequency_damping([np.exp(-4.0 * DT), fast], DT)
    assert (wn_real, zeta_real) == pytest.approx((4.0, 1.0))
    wn_int, zeta_int = natural_frequency_damping([1.0, 0.5], DT)
    assert wn_int == 0.0
    assert math.isnan(zeta_int)


def test_natural_frequency_damping_errors() -> None:
    with pytest.raises(ValueError, match="deadbeat"):
        natural_frequency_damping([0.0, 0.0], DT)
    with pytest.raises(ValueError, match="1-D"):
        natural_frequency_damping(np.ones((2, 2)), DT)
    with pytest.raises(ValueError, match="1-D"):
        natural_frequency_damping([], DT)
    with pytest.raises(ValueError, match="dt"):
        natural_frequency_damping([0.5], -1.0)


def test_spectral_radius() -> None:
    assert spectral_radius([[0.0, 1.0], [-0.81, 0.0]]) == pytest.approx(0.9)
    assert spectral_radius(2.0) == 2.0
    with pytest.raises(ValueError, match="square"):
        spectral_radius(np.ones((2, 3)))
