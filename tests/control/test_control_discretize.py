"""c2d_zoh and the double-integrator joint model."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from client.control import c2d_zoh, double_integrator

DT = 0.01


def test_double_integrator_continuous() -> None:
    A, B = double_integrator()
    np.testing.assert_array_equal(A, [[0.0, 1.0], [0.0, 0.0]])
    np.testing.assert_array_equal(B, [[0.0], [1.0]])


def test_double_integrator_zoh_at_10ms_matches_lesson() -> None:
    Ad, Bd = c2d_zoh(*double_integrator(), DT)
    np.testing.assert_allclose(Ad, [[1.0, 0.01], [0.0, 1.0]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(Bd, [[5e-5], [0.01]], rtol=1e-12, atol=0)


@pytest.mark.parametrize("dt", [1e-4, 0.002, 0.01, 0.1, 1.0])
def test_double_integrator_closed_form(dt: float) -> None:
    Ad, Bd = c2d_zoh(*double_integrator(), dt)
    np.testing.assert_allclose(Ad, [[1.0, dt], [0.0, 1.0]], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(Bd, [[dt * dt / 2], [dt]], rtol=1e-13, atol=0)


def test_double_integrator_with_dt_is_its_discretisation() -> None:
    Ad, Bd = double_integrator(DT)
    Ad2, Bd2 = c2d_zoh(*double_integrator(), DT)
    np.testing.assert_array_equal(Ad, Ad2)
    np.testing.assert_array_equal(Bd, Bd2)


def test_matches_python_control_on_double_integrator() -> None:
    A, B = double_integrator()
    sysd = control.c2d(control.ss(A, B, np.eye(2), np.zeros((2, 1))), DT, "zoh")
    Ad, Bd = c2d_zoh(A, B, DT)
    np.testing.assert_allclose(Ad, sysd.A, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(Bd, sysd.B, rtol=1e-12, atol=1e-15)


def test_invertible_a_matches_textbook_formula() -> None:
    # Bd = A^{-1} (e^{A dt} - I) B when A is invertible.
    A = np.array([[-1.0, 2.0], [-3.0, -0.5]])
    B = np.array([[1.0, 0.0], [0.5, 2.0]])
    dt = 0.05
    Ad, Bd = c2d_zoh(A, B, dt)
    np.testing.assert_allclose(Ad, scipy.linalg.expm(A * dt), rtol=1e-13)
    expected = np.linalg.solve(A, (scipy.linalg.expm(A * dt) - np.eye(2)) @ B)
    np.testing.assert_allclose(Bd, expected, rtol=1e-12, atol=1e-15)


systems = st.integers(min_value=1, max_value=4).flatmap(
    lambda n: st.tuples(
        arrays(np.float64, (n, n), elements=st.floats(-3, 3)),
        st.integers(min_value=1, max_value=3).flatmap(
            lambda m: arrays(np.float64, (n, m), elements=st.floats(-3, 3))
        ),
    )
)


@settings(max_examples=60, deadline=None)
@given(systems, st.floats(min_value=1e-3, max_value=0.5))
def test_matches_python_control_c2d_zoh(system: tuple[np.ndarray, np.ndarray], dt: float) -> None:
    A, B = system
    n, m = B.shape
    sysd = control.c2d(control.ss(A, B, np.eye(n), np.zeros((n, m))), dt, "zoh")
    Ad, Bd = c2d_zoh(A, B, dt)
    np.testing.assert_allclose(Ad, sysd.A, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(Bd, sysd.B, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize(
    ("A", "B", "dt", "match"),
    [
        (np.zeros((2, 3)), np.zeros((2, 1)), 0.01, "A must be square"),
        (np.zeros((2, 2)), np.zeros((3, 1)), 0.01, "B must have 2 rows"),
        (np.zeros((2, 2)), np.zeros(2), 0.01, "B must be a 2-D"),
        (np.zeros((2, 2, 2)), np.zeros((2, 1)), 0.01, "A must be a 2-D"),
        (np.zeros((2, 2)), np.zeros((2, 1)), 0.0, "dt"),
        (np.zeros((2, 2)), np.zeros((2, 1)), -0.01, "dt"),
        (np.zeros((2, 2)), np.zeros((2, 1)), float("nan"), "dt"),
        (np.array([[np.nan, 0], [0, 0]]), np.zeros((2, 1)), 0.01, "non-finite"),
    ],
)
def test_c2d_rejects_bad_arguments(A: np.ndarray, B: np.ndarray, dt: float, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        c2d_zoh(A, B, dt)


def test_double_integrator_rejects_bad_dt() -> None:
    with pytest.raises(ValueError, match="dt"):
        double_integrator(0.0)
