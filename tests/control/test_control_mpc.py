"""Linear MPC: LQR is its unconstrained case, and the bounds hold."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from client.control import augment_cost, bryson, c2d_zoh, delay_augment, dlqr, double_integrator
from client.control.mpc import Mpc, StateBound, condense, first_move_gain

DT = 0.01
A, B = c2d_zoh(*double_integrator(), DT)
Q = bryson([0.05, 1.0], [1.0])[0]
R = np.array([[1 / 1024]])
K = dlqr(A, B, Q, R)[0]
STATES = np.array([[-0.05, 0.0], [0.3, -0.7], [-1e-3, 2e-2], [0.0, 1.0]])


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_unconstrained_long_horizon_is_the_dare_gain(solver: str) -> None:
    """Stage weight as terminal weight, 80 steps: the first move is −K x to 1e-6."""
    mpc = Mpc(A, B, Q, R, 80, terminal="Q", solver=solver)  # type: ignore[arg-type]
    for x in STATES:
        u = mpc.solve(x).first_move
        assert u == pytest.approx(-K @ x, rel=1e-6, abs=1e-6)


def test_dare_terminal_weight_makes_every_horizon_the_lqr_gain() -> None:
    for N in (1, 3, 10):
        for x in STATES:
            assert Mpc(A, B, Q, R, N).solve(x).first_move == pytest.approx(-K @ x, rel=1e-9)


def test_horizon_sweep_shows_where_the_first_move_reaches_the_dare_gain() -> None:
    """With terminal weight Q the horizon matters: 10 steps (100 ms, shorter than the
    loop's ~0.2 s response) are 10 % off, 40 steps are within 1e-6, 60 within 1e-10."""
    err = {
        N: float(np.max(np.abs(first_move_gain(A, B, Q, R, N) - K)) / np.max(np.abs(K)))
        for N in (10, 20, 40, 60)
    }
    assert err[10] > 0.05
    assert 1e-4 < err[20] < 1e-2
    assert err[40] < 1e-6
    assert err[60] < 1e-10
    assert err[10] > err[20] > err[40] > err[60]


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_constrained_mpc_never_commands_outside_the_bound(solver: str) -> None:
    """From states whose LQR command is far beyond 8 rad/s², in closed loop on the model."""
    mpc = Mpc(A, B, Q, R, 30, u_max=8.0, solver=solver)  # type: ignore[arg-type]
    rng = np.random.default_rng(7)
    for x0 in rng.uniform([-0.5, -2.0], [0.5, 2.0], size=(5, 2)):
        x = x0
        for _ in range(150):
            plan = mpc.solve(x)
            assert np.all(np.abs(plan.u) <= 8.0)
            x = A @ x + B @ plan.first_move
        assert np.abs(x).max() < 1e-3  # and it still regulates


def test_the_prediction_is_the_model_rolled_out_with_the_plan() -> None:
    mpc = Mpc(A, B, Q, R, 25, u_max=8.0)
    plan = mpc.solve([-0.5, 0.0])
    assert plan.u.shape == (25, 1) and plan.x.shape == (26, 2)
    x = plan.x[0]
    for k in range(25):
        x = A @ x + B @ plan.u[k]
        assert x == pytest.approx(plan.x[k + 1], abs=1e-12)
    assert plan.first_move[0] == pytest.approx(8.0)  # a 0.5 rad step saturates


def test_state_bound_holds_over_the_prediction() -> None:
    mpc = Mpc(A, B, Q, R, 60, u_max=8.0, state_bounds=(StateBound(1, 1.0),))
    x = np.array([-0.5, 0.0])
    peak = 0.0
    for _ in range(200):
        plan = mpc.solve(x)
        assert np.all(np.abs(plan.x[1:, 1]) <= 1.0 + 1e-9)
        x = A @ x + B @ plan.first_move
        peak = max(peak, abs(x[1]))
    assert 0.99 < peak <= 1.0 + 1e-9  # the bound is met, and it binds
    assert abs(x[0]) < 1e-3


def test_delay_augmented_mpc_is_the_augmented_lqr() -> None:
    d = 8
    Aa, Ba = delay_augment(A, B, d)
    Qa, Ra = augment_cost(Q, R, d)
    Ka = dlqr(Aa, Ba, Qa, Ra)[0]
    z = np.concatenate([[-0.05, 0.0], np.linspace(-1.0, 1.0, d)])
    assert Mpc(Aa, Ba, Qa, Ra, 20).solve(z).first_move == pytest.approx(-Ka @ z, rel=1e-8)


def test_condensed_hessian_is_symmetric_positive_definite() -> None:
    H = condense(A, B, Q, R, Q, 40).H
    assert np.array_equal(H, H.T)
    assert np.linalg.eigvalsh(H).min() > 0


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="u_max"):
        Mpc(A, B, Q, R, 10, u_max=-1.0)
    with pytest.raises(ValueError, match="horizon"):
        Mpc(A, B, Q, R, 0)
    with pytest.raises(ValueError, match="solver"):
        Mpc(A, B, Q, R, 10, solver="cvx")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="state bound"):
        Mpc(A, B, Q, R, 10, state_bounds=(StateBound(2, 1.0),))


def test_asymmetric_bounds_hold() -> None:
    """u ∈ [−2, 8]: the braking of a positive step is limited to 2 rad/s², and obeyed."""
    mpc = Mpc(A, B, Q, R, 60, u_max=8.0, u_min=-2.0)
    x = np.array([-0.2, 0.0])
    lowest = 0.0
    for _ in range(300):
        plan = mpc.solve(x)
        assert np.all((plan.u >= -2.0) & (plan.u <= 8.0))
        lowest = min(lowest, float(plan.first_move[0]))
        x = A @ x + B @ plan.first_move
    assert lowest == pytest.approx(-2.0)  # the lower bound binds
    assert np.abs(x).max() < 1e-3
    with pytest.raises(ValueError, match="above"):
        Mpc(A, B, Q, R, 10, u_max=1.0, u_min=2.0)


def _step(law: Callable[[np.ndarray], float], steps: int = 300) -> tuple[float, float]:
    """(1 % settling time, overshoot) of the 0.05 rad step on the model, the actuator at ±8."""
    x, q = np.array([-0.05, 0.0]), []
    for _ in range(steps):
        x = A @ x + (B * float(np.clip(law(x), -8.0, 8.0))).ravel()
        q.append(x[0])
    err = np.abs(np.asarray(q))
    outside = np.nonzero(err >= 0.01 * 0.05)[0]
    return (outside[-1] + 2) * DT if len(outside) else DT, max(0.0, max(q))


def test_a_nearly_free_command_makes_the_plan_time_optimal() -> None:
    """The fast cost (Q = diag(400, 1/4), R = 1/65536): the bound in the problem does the limiting,
    and the plan is the bang-bang whose settling time is the minimum, 2·sqrt(0.05/8) = 0.158 s,
    with no overshoot; the same cost as a clipped LQR gain overshoots and is slower. With the
    lesson's velocity weight (Q22 = 1) no command weight beats 0.26 s: the cost's own slide
    q̇ = −20 q is the limit."""
    Qf, Rf = np.diag([400.0, 0.25]), np.array([[1 / 65536]])
    mpc = Mpc(A, B, Qf, Rf, 40, u_max=8.0)
    settle, over = _step(lambda x: float(mpc.solve(x).first_move[0]))
    assert settle == pytest.approx(0.16) and over < 1e-9
    Kf = dlqr(A, B, Qf, Rf)[0]
    clipped_settle, clipped_over = _step(lambda x: float(-(Kf @ x)[0]))
    assert clipped_settle > settle + 0.05 and clipped_over > 5e-3
    slow = Mpc(A, B, Q, np.array([[1e-8]]), 40, u_max=8.0)
    assert _step(lambda x: float(slow.solve(x).first_move[0]))[0] >= 0.26
