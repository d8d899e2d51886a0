"""Bryson's rule."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from client.control import bryson


def test_lesson_weights() -> None:
    Q, R = bryson([0.05, 1.0], [8.0])
    np.testing.assert_allclose(Q, np.diag([400.0, 1.0]), rtol=1e-12)
    np.testing.assert_allclose(R, [[1 / 64]], rtol=1e-15)
    assert R.item() == 0.015625


def test_scalar_input_tolerance() -> None:
    _, R = bryson([0.05, 1.0], 8.0)
    assert R.shape == (1, 1)
    assert R.item() == 1 / 64


def test_infinite_state_tolerance_means_unweighted() -> None:
    Q, _ = bryson([0.05, np.inf], [8.0])
    np.testing.assert_allclose(Q, np.diag([400.0, 0.0]))


@given(
    st.lists(st.floats(min_value=1e-3, max_value=1e3), min_size=1, max_size=6),
    st.lists(st.floats(min_value=1e-3, max_value=1e3), min_size=1, max_size=3),
)
def test_terms_at_tolerance_cost_one(x_max: list[float], u_max: list[float]) -> None:
    Q, R = bryson(x_max, u_max)
    assert Q.shape == (len(x_max), len(x_max))
    assert R.shape == (len(u_max), len(u_max))
    for i, tol in enumerate(x_max):
        e = np.zeros(len(x_max))
        e[i] = tol
        assert e @ Q @ e == pytest.approx(1.0, rel=1e-12)
    for j, tol in enumerate(u_max):
        e = np.zeros(len(u_max))
        e[j] = tol
        assert e @ R @ e == pytest.approx(1.0, rel=1e-12)


@pytest.mark.parametrize(
    ("x_max", "u_max", "match"),
    [
        ([0.05, 0.0], [8.0], "positive"),
        ([0.05, -1.0], [8.0], "positive"),
        ([0.05, np.nan], [8.0], "positive"),
        ([0.05, 1.0], [np.inf], "finite"),
        ([0.05, 1.0], [0.0], "positive"),
        ([], [8.0], "non-empty"),
        ([[0.05, 1.0]], [8.0], "1-D"),
    ],
)
def test_bad_tolerances(x_max: list[float], u_max: list[float], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        bryson(x_max, u_max)
