"""MPC on the coupled arm's 12-state hover model (no socket): the 6×12 LQR is its
unconstrained case, and the controller's effort and velocity limits hold on a move that
saturates the LQR."""

from __future__ import annotations

import numpy as np
import pytest

from client.arm.design import Tolerances, hover_design
from client.arm.model import ArmModel
from client.control.mpc import Mpc, StateBound
from client.experiments.arm.common import DEFAULT_Q_STAR
from protocol.description import standard_wxai_v0


@pytest.fixture(scope="module")
def hover():  # type: ignore[no-untyped-def]
    model = ArmModel(standard_wxai_v0(), payload_kg=0.2)
    return model, hover_design(model, DEFAULT_Q_STAR, Tolerances(), 0.01)


def test_unconstrained_arm_mpc_is_the_6x12_lqr(hover) -> None:  # type: ignore[no-untyped-def]
    _, design = hover
    g = design.lqr
    mpc = Mpc(g.Ad, g.Bd, g.Q, g.R, 20)
    rng = np.random.default_rng(3)
    for dx in rng.normal(0.0, 0.05, size=(4, 12)):
        assert mpc.solve(dx).first_move == pytest.approx(-g.K @ dx, rel=1e-6, abs=1e-9)


def test_arm_mpc_keeps_the_controllers_limits_on_a_saturating_move(hover) -> None:  # type: ignore[no-untyped-def]
    """A 1 rad shoulder step from the hover: the LQR asks more than effort_max; MPC's torques
    u* + δu stay inside ±effort_max and its velocities inside velocity_max, on the model."""
    model, design = hover
    g, u_star = design.lqr, design.lin.u
    e_max, v_max = model.effort_max[:6], model.velocity_max[:6]
    bounds = tuple(StateBound(6 + j, float(v_max[j])) for j in range(6))
    mpc = Mpc(g.Ad, g.Bd, g.Q, g.R, 20, e_max - u_star, -e_max - u_star, bounds)
    x = np.zeros(12)
    x[1] = -1.0
    assert np.max(np.abs(u_star - g.K @ x) / e_max) > 1.5  # the LQR would be clipped
    saturated = 0
    for _ in range(300):
        plan = mpc.solve(x)
        u = u_star + plan.first_move
        assert np.all(np.abs(u) <= e_max + 1e-9)
        assert np.all(np.abs(plan.x[1:, 6:]) <= v_max + 1e-6)
        saturated += int(np.any(np.abs(u) >= 0.999 * e_max))
        x = g.Ad @ x + g.Bd @ plan.first_move
    assert saturated > 0
    assert np.abs(x[:6]).max() < 1e-3
