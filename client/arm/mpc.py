"""MPC on the coupled arm's 12-state model, within the controller's effort and velocity limits.

About a linearisation (q*, u*), the hover model x+ = Ad δx + Bd δu (δx = x − x_ref, δu = u − u*)
gets the actuator as it is: u* + δu within ±effort_max, i.e. δu ∈ [−effort_max − u*,
effort_max − u*] (asymmetric wherever gravity loads a joint), and |q̇_j| <= velocity_max_j on
every predicted state. Cost and terminal weight are the 6×12 LQR's (Q, R, P), so without
constraints this controller *is* that LQR.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from protocol.wire import RobotInput

from ..control.mpc import Mpc, Plan, Solver, StateBound
from ..loop import Observation
from .controllers import StateFeedback
from .design import Design
from .model import N as NJ

VELOCITY_MARGIN = 0.9
"""Plan to 90 % of velocity_max: the controller's velocity tolerance is 0 (one sample beyond
velocity_max latches an error) and the plant is not the linear model it plans on."""


def hover_mpc(
    design: Design,
    effort_max: np.ndarray,
    velocity_max: np.ndarray,
    horizon: int,
    solver: Solver = "daqp",
    velocity_margin: float = VELOCITY_MARGIN,
) -> Mpc:
    """MPC with the LQR's cost on the design's model, bounded by the controller's limits."""
    g, u_star = design.lqr, design.lin.u
    e_max = np.asarray(effort_max, dtype=float)[:NJ]
    v_max = velocity_margin * np.asarray(velocity_max, dtype=float)[:NJ]
    if np.any(np.abs(u_star) >= e_max):
        raise ValueError(f"the hover needs {u_star.tolist()} N·m, beyond effort_max at q*")
    bounds = tuple(StateBound(NJ + j, float(v_max[j])) for j in range(NJ))
    return Mpc(
        g.Ad,
        g.Bd,
        g.Q,
        g.R,
        horizon,
        e_max - u_star,
        -e_max - u_star,
        bounds,
        terminal=g.P if g.P is not None else "dare",
        solver=solver,
    )


@dataclass
class StateMpc(StateFeedback):
    """u = u_ff(t) + δu with δu MPC's first move from δx = x − x_ref(t) (the feed-forward is
    the linearisation's u*); each tick's plan and solve time are kept."""

    mpc: Mpc | None = None
    plans: list[Plan] = field(default_factory=list)
    solve_s: list[float] = field(default_factory=list)

    def __call__(self, obs: Observation) -> RobotInput:
        assert self.mpc is not None, "StateMpc needs its mpc"
        t = self.time(obs)
        q_ref, qd_ref, _ = self.reference(t)
        dx = np.concatenate([obs.q[:NJ] - q_ref, obs.qd[:NJ] - qd_ref])
        start = time.perf_counter()
        plan = self.mpc.solve(dx)
        self.solve_s.append(time.perf_counter() - start)
        self.plans.append(plan)
        d = self.disturbance(t)
        u = self.feedforward(t + self.reference_lead_s) + plan.first_move + d
        if self.effort_max is not None:
            u = np.clip(u, -self.effort_max, self.effort_max)
        self.record.add(t, obs, u, q_ref, d)
        return self._input(u)
