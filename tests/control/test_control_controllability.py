"""ctrb and the Kalman rank test."""

from __future__ import annotations

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from client.control import ctrb, double_integrator, is_controllable


def test_double_integrator_determinant_matches_lesson() -> None:
    A, B = double_integrator(0.01)
    C = ctrb(A, B)
    assert C.shape == (2, 2)
    np.testing.assert_allclose(C, [[5e-5, 1.5e-4], [0.01, 0.01]], rtol=1e-12)
    assert np.linalg.det(C) == pytest.approx(-1e-6, rel=1e-9)
    assert is_controllable(A, B)


def test_uncontrollable_systems_are_detected() -> None:
    # Velocity input only enters a decoupled mode.
    A = np.diag([0.5, 0.9])
    B = np.array([[1.0], [0.0]])
    assert not is_controllable(A, B)
    # Two identical modes cannot be steered independently by one input.
    assert not is_controllable(np.eye(2), np.ones((2, 1)))
    assert is_controllable(np.eye(2), np.eye(2))


def test_tol_is_an_absolute_singular_value_threshold() -> None:
    A, B = double_integrator(0.01)
    # Smallest singular value of [B, AB] is ~7e-5; a coarser tol calls it rank 1.
    assert is_controllable(A, B, tol=1e-6)
    assert not is_controllable(A, B, tol=1e-3)


@settings(max_examples=50, deadline=None)
@given(
    st.integers(min_value=1, max_value=5).flatmap(
        lambda n: st.tuples(
            arrays(np.float64, (n, n), elements=st.floats(-2, 2)),
            st.integers(min_value=1, max_value=3).flatmap(
                lambda m: arrays(np.float64, (n, m), elements=st.floats(-2, 2))
            ),
        )
    )
)
def test_ctrb_matches_python_control(system: tuple[np.ndarray, np.ndarray]) -> None:
    A, B = system
    np.testing.assert_allclose(ctrb(A, B), control.ctrb(A, B), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    ("A", "B"),
    [
        (np.zeros((2, 3)), np.zeros((2, 1))),
        (np.zeros((2, 2)), np.zeros((1, 1))),
        (np.zeros(2), np.zeros((2, 1))),
    ],
)
def test_dimension_errors(A: np.ndarray, B: np.ndarray) -> None:
    with pytest.raises(ValueError):
        ctrb(A, B)
    with pytest.raises(ValueError):
        is_controllable(A, B)


def test_negative_tol_rejected() -> None:
    with pytest.raises(ValueError, match="tol"):
        is_controllable(np.eye(2), np.eye(2), tol=-1.0)
