"""Where the LQR's coupling comes from: M(q*)'s off-diagonal entries."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from client.arm.design import Tolerances, coupling_ratio, hover_design, off_diagonal
from client.arm.model import ArmModel, hover_ab
from client.control import c2d_zoh, dlqr
from protocol.description import standard_wxai_v0

Q_STAR = np.array([0.0, 1.0, 1.0, 0.0, 0.0, 0.0])
DT = 0.01


@pytest.fixture(scope="module")
def model() -> ArmModel:
    return ArmModel(standard_wxai_v0(), payload_kg=0.2)


def diag(X: np.ndarray) -> np.ndarray:
    return np.diag(np.diag(X))


def gain(M: np.ndarray, G: np.ndarray, tol: Tolerances | None = None) -> np.ndarray:
    """The 6×12 LQR on the hover structure (A, B) = hover_ab(M, G), Bryson weights at M."""
    A, B = hover_ab(M, G)
    Ad, Bd = c2d_zoh(A, B, DT)
    Q, R = (tol or Tolerances()).weights(M)
    K, _, _ = dlqr(Ad, Bd, Q, R)
    return K


def test_lqr_gain_is_coupled(model: ArmModel) -> None:
    design = hover_design(model, Q_STAR, Tolerances(), DT)
    K = design.lqr.K
    assert K.shape == (6, 12)
    assert design.lin.controllable
    coupling = off_diagonal(K)
    # Shoulder, elbow and wrist pitch (joints 1–3) are strongly coupled; the base (0) with the
    # wrist roll (4) through the palm's offset inertia.
    assert coupling_ratio(K) > 0.2
    for i, j in ((1, 2), (2, 1), (1, 3), (3, 1), (2, 3), (0, 4)):
        assert abs(coupling[i, j]) > 0.5, (i, j)  # position block, N·m/rad
        assert abs(coupling[i, 6 + j]) > 0.05, (i, j)  # velocity block, N·m·s/rad
    # The PD loops are the same per-joint design without the coupling.
    assert np.abs(off_diagonal(design.pd.K)).max() == 0.0


def test_zeroing_the_mass_matrix_coupling_zeroes_the_gain_coupling(model: ArmModel) -> None:
    """A = [[0, I], [−M⁻¹G, 0]], B = [0; M⁻¹]: with M and G diagonal the 12 states split into
    six independent double integrators and the LQR into six PD loops (exactly)."""
    M, G = model.mass_matrix(Q_STAR), model.gravity_gradient(Q_STAR)
    full = gain(M, G)
    # The structure reproduces the finite-difference design's gain.
    np.testing.assert_allclose(full, hover_design(model, Q_STAR, Tolerances(), DT).lqr.K, atol=1e-5)
    decoupled = gain(diag(M), diag(G))
    assert np.abs(off_diagonal(decoupled)).max() < 1e-9 * np.abs(decoupled).max()
    # M carries the coupling: without its off-diagonal entries only gravity's cross-stiffness
    # remains (a tenth of it); without G's, all of M's coupling is still there.
    only_gravity = coupling_ratio(gain(diag(M), G))
    only_inertia = coupling_ratio(gain(M, diag(G)))
    assert only_gravity < 0.1 * coupling_ratio(full)
    assert only_inertia > 0.9 * coupling_ratio(full)


def test_external_effort_coupling_is_the_mass_matrix_alone(model: ArmModel) -> None:
    """The controller cancels gravity and its gradient (its model = the truth without payload):
    A = [[0, I], [0, 0]], B = [0; M⁻¹], and M's off-diagonal entries are the only coupling."""
    bare = model.with_payload(0.0)
    lin = bare.linearise(Q_STAR, mode="external_effort")
    M = bare.mass_matrix(Q_STAR)
    np.testing.assert_allclose(lin.A[6:, :], 0.0, atol=1e-6)
    Ad, Bd = lin.discretise(DT)
    Q, R = Tolerances().weights(M)
    K, _, _ = dlqr(Ad, Bd, Q, R)
    assert coupling_ratio(K) > 0.2
    K_diag = gain(diag(M), np.zeros((6, 6)))
    assert np.abs(off_diagonal(K_diag)).max() < 1e-9 * np.abs(K_diag).max()
    # Scaling M's off-diagonal entries scales the coupling continuously down to zero.
    ratios = [
        coupling_ratio(gain(diag(M) + s * (M - diag(M)), np.zeros((6, 6))))
        for s in (1.0, 0.5, 0.1, 0.0)
    ]
    assert all(a > b for a, b in itertools.pairwise(ratios)) and ratios[-1] < 1e-9


def test_pd_loops_are_the_lesson_design_per_joint(model: ArmModel) -> None:
    """Bryson per joint on M_jj: K_j = M_jj · (145.1, 18.5), the lesson's 2 Hz loop."""
    design = hover_design(model, Q_STAR, Tolerances(), DT)
    M = model.mass_matrix(Q_STAR)
    np.testing.assert_allclose(np.diag(design.pd.K[:, :6]) / np.diag(M), 145.1, atol=0.05)
    np.testing.assert_allclose(np.diag(design.pd.K[:, 6:]) / np.diag(M), 18.5, atol=0.05)
