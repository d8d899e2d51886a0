"""Linear MPC with box bounds on the command: x+ = A x + B u, horizon N, cost Q, R, P.

Each tick solves, from the measured state x0,

    min  sum_{k<N} x_k' Q x_k + u_k' R u_k  +  x_N' P x_N
    s.t. x_{k+1} = A x_k + B u_k,   u_min <= u_k <= u_max,   (optionally) |x_k[i]| <= b_i

and applies the first move. The terminal weight P is the DARE solution by default, which
makes unconstrained MPC *be* the LQR gain at every horizon (the tail cost is exact); with
``terminal="Q"`` the horizon matters, and :func:`first_move_gain` shows where the first
move converges to the DARE gain. Input delay is handled by passing the augmented model of
:func:`client.control.delay.delay_augment` (z = (x, u_{k-d}, …, u_{k-1})) and its cost.

The QP is condensed (the states eliminated, the N·m moves the only variables): for one
joint and N ≲ 100 a dense N×N Hessian is small, and box bounds stay simple variable bounds.
Only the linear term and the state-bound rows' limits change with x0, so the solver is set
up once and updated every tick, warm-started from the previous tick's solution.

Solver choice, measured on the 2-core development machine by scripts/mpc_solver_times.py
(double integrator at 100 Hz, Q = diag(400, 1), R = 1/1024, |u| <= 8, every tick of the
0.05 rad step, warm-started; the machine shared with other jobs, so the tails vary by run —
under a load average of 11 both solvers' max reached 4-12 ms, the medians held):

    solver            N = 20           N = 40           N = 80        (p50 / p99 per solve)
    DAQP 0.11         24 / 50 µs       27 / 50-100 µs   37 / 70-170 µs
    OSQP 1.1          82 / 350 µs      117 / 200 µs     274 µs / 4.5 ms

DAQP (a dual active-set method) solves these small dense QPs in a handful of iterations
(≤ 6 here), warm-started from the previous tick's active set, and its solution is exact up to
rounding, so unconstrained MPC reproduces the DARE gain to 1e-12. OSQP (ADMM) needs 100-300
iterations at eps 1e-7 and its time grows with N; its solution polishing is off because
OSQP 1.1 prints a line per solve when polishing finds nothing to polish, even when not
verbose. Both medians stay far inside the 10 ms period; DAQP is the default for its lower median and
tail, OSQP is selectable (``solver="osqp"``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike

from ._validation import (
    FloatArray,
    as_matrix,
    positive_definite,
    positive_semidefinite,
    state_input,
)
from .lqr import dlqr

Solver = Literal["daqp", "osqp"]
SOLVERS: tuple[Solver, ...] = ("daqp", "osqp")


class MpcError(RuntimeError):
    """The QP solver found no solution (infeasible state bounds, or a numerical failure)."""


@dataclass(frozen=True)
class StateBound:
    """|x_k[index]| <= bound over the predicted states x_1 … x_N (e.g. a velocity limit)."""

    index: int
    bound: float


@dataclass(frozen=True)
class Plan:
    """One tick's solution: the first move and what the controller expects to happen."""

    u: FloatArray
    """The moves u_0 … u_{N-1}, shape (N, m); u[0] is applied."""
    x: FloatArray
    """The predicted states x_0 … x_N, shape (N + 1, n); x[0] is the measured state."""
    iterations: int

    @property
    def first_move(self) -> FloatArray:
        return self.u[0]


class _Backend(Protocol):
    def solve(self, f: FloatArray, lower: FloatArray, upper: FloatArray) -> tuple[FloatArray, int]:
        """Minimise ½ U'HU + f'U with lower <= (U; G U) <= upper: (U, iterations)."""
        ...


class _Daqp:
    def __init__(self, H: FloatArray, G: FloatArray, n_box: int) -> None:
        import daqp

        self._model = daqp.Model()
        self._n = n_box
        lower = np.full(n_box + G.shape[0], -1.0)
        flag, _ = self._model.setup(
            np.ascontiguousarray(H), np.zeros(n_box), np.ascontiguousarray(G), -lower, lower
        )
        if flag < 0:
            raise MpcError(f"DAQP setup failed (exit flag {flag})")

    def solve(self, f: FloatArray, lower: FloatArray, upper: FloatArray) -> tuple[FloatArray, int]:
        # update() keeps the previous tick's active set: the warm start of an active-set solver.
        self._model.update(f=f, bupper=upper, blower=lower)
        x, _, flag, info = self._model.solve()
        if flag < 1:
            raise MpcError(f"DAQP: no solution (exit flag {flag})")
        return np.asarray(x, dtype=float), int(info["iterations"])


class _Osqp:
    def __init__(self, H: FloatArray, G: FloatArray, n_box: int, eps: float) -> None:
        import osqp
        import scipy.sparse as sp

        self._solver = osqp.OSQP()
        A = sp.vstack([sp.eye(n_box), sp.csc_matrix(G)], format="csc")
        big = np.ones(A.shape[0])
        self._solver.setup(
            P=sp.triu(sp.csc_matrix(H), format="csc"),
            q=np.zeros(n_box),
            A=A,
            l=-big,
            u=big,
            verbose=False,
            warm_starting=True,
            polishing=False,
            eps_abs=eps,
            eps_rel=eps,
            max_iter=20000,
        )

    def solve(self, f: FloatArray, lower: FloatArray, upper: FloatArray) -> tuple[FloatArray, int]:
        self._solver.update(q=f, l=lower, u=upper)
        result = self._solver.solve(raise_error=False)
        if result.info.status_val not in (1, 2):  # solved, solved inaccurate
            raise MpcError(f"OSQP: {result.info.status}")
        return np.asarray(result.x, dtype=float), int(result.info.iter)


@dataclass(frozen=True)
class Condensed:
    """The prediction X = Φ x0 + Γ U (X = x_1 … x_N stacked) and the QP's cost terms.

    The cost is ½ U'HU + x0'F'U + const with H = 2(Γ'Q̄Γ + R̄) and F = 2Γ'Q̄Φ.
    """

    Phi: FloatArray
    Gamma: FloatArray
    H: FloatArray
    F: FloatArray


def condense(
    A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, P: ArrayLike, N: int
) -> Condensed:
    a, b, n, m = state_input(A, B)
    q, p = positive_semidefinite(Q, "Q", n), positive_semidefinite(P, "P", n)
    r = positive_definite(R, "R", m)
    if N < 1:
        raise ValueError(f"the horizon N must be >= 1, got {N}")
    powers = [np.eye(n)]
    for _ in range(N):
        powers.append(a @ powers[-1])
    phi = np.vstack(powers[1:])
    gamma = np.zeros((N * n, N * m))
    for k in range(N):  # row block k is x_{k+1}
        for j in range(k + 1):
            gamma[k * n : (k + 1) * n, j * m : (j + 1) * m] = powers[k - j] @ b
    qbar = np.kron(np.eye(N), q)
    qbar[(N - 1) * n :, (N - 1) * n :] = p
    rbar = np.kron(np.eye(N), r)
    H = 2.0 * (gamma.T @ qbar @ gamma + rbar)
    H = 0.5 * (H + H.T)
    F = 2.0 * gamma.T @ qbar @ phi
    return Condensed(phi, gamma, H, F)


def terminal_weight(
    A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, terminal: str | ArrayLike
) -> FloatArray:
    """ "dare": the infinite-horizon cost-to-go; "Q": the stage weight; or a given matrix."""
    if isinstance(terminal, str):
        if terminal == "dare":
            return dlqr(A, B, Q, R)[1]
        if terminal == "Q":
            return as_matrix(Q, "Q")
        raise ValueError(f"terminal must be 'dare', 'Q' or a matrix, got {terminal!r}")
    return as_matrix(terminal, "P")


def first_move_gain(
    A: ArrayLike,
    B: ArrayLike,
    Q: ArrayLike,
    R: ArrayLike,
    N: int,
    terminal: str | ArrayLike = "Q",
) -> FloatArray:
    """K_N with u_0 = −K_N x0: unconstrained N-step MPC's first move, as a gain (m × n)."""
    P = terminal_weight(A, B, Q, R, terminal)
    c = condense(A, B, Q, R, P, N)
    m = state_input(A, B)[3]
    return np.asarray(np.linalg.solve(c.H, c.F)[:m], dtype=float)


@dataclass
class Mpc:
    """The controller: set up once, then :meth:`solve` every tick from the measured state."""

    A: FloatArray
    B: FloatArray
    Q: FloatArray
    R: FloatArray
    N: int
    u_max: float | ArrayLike | None = None
    """u_k <= u_max for every move, per input or one for all (None: unbounded)."""
    u_min: float | ArrayLike | None = None
    """u_k >= u_min (None: −u_max). Asymmetric bounds come from a linearisation's offset:
    δu = u − u* within the actuator's ±u_limit is δu ∈ [−u_limit − u*, u_limit − u*]."""
    state_bounds: tuple[StateBound, ...] = ()
    """|x_k[i]| <= bound over the predicted states x_1 … x_N, one entry per component."""
    terminal: str | FloatArray = "dare"
    solver: Solver = "daqp"
    osqp_eps: float = 1e-7
    P: FloatArray = field(init=False)
    condensed: Condensed = field(init=False)
    _backend: _Backend = field(init=False, repr=False)
    _rows: np.ndarray = field(init=False, repr=False)
    _limits: FloatArray = field(init=False, repr=False)
    _lo: FloatArray = field(init=False, repr=False)
    _hi: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.A, self.B, n, m = state_input(self.A, self.B)
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {self.solver!r}")
        hi = np.broadcast_to(np.inf if self.u_max is None else self.u_max, (m,)).astype(float)
        if self.u_min is None:
            if not np.all(hi > 0):
                raise ValueError(f"u_max must be positive, got {self.u_max}")
            lo = -hi
        else:
            lo = np.broadcast_to(self.u_min, (m,)).astype(float)
            if not np.all(lo <= hi):
                raise ValueError(f"u_min {self.u_min} above u_max {self.u_max}")
        for sb in self.state_bounds:
            if not 0 <= sb.index < n or not sb.bound > 0:
                raise ValueError(f"state bound {sb} outside the {n}-state model or not positive")
        self.P = terminal_weight(self.A, self.B, self.Q, self.R, self.terminal)
        self.condensed = c = condense(self.A, self.B, self.Q, self.R, self.P, self.N)
        n_u = self.N * m
        self._lo, self._hi = np.tile(lo, self.N), np.tile(hi, self.N)
        # Rows of X = (x_1 … x_N) that are bounded: component i of every predicted state.
        ks = np.arange(self.N) * n
        self._rows = np.concatenate([ks + sb.index for sb in self.state_bounds] or [ks[:0]])
        self._limits = np.repeat([sb.bound for sb in self.state_bounds], self.N).astype(float)
        G = c.Gamma[self._rows]
        self._n, self._m = n, m
        if self.solver == "daqp":
            self._backend = _Daqp(c.H, G, n_u)
        else:
            self._backend = _Osqp(c.H, G, n_u, self.osqp_eps)

    @property
    def state_size(self) -> int:
        return self._n

    def solve(self, x0: ArrayLike) -> Plan:
        """The optimal plan from x0 (raises :class:`MpcError` when there is none)."""
        x = np.asarray(x0, dtype=float).reshape(self._n)
        c = self.condensed
        f = c.F @ x
        free = (c.Phi @ x)[self._rows]  # the bounded components' unforced prediction
        upper = np.concatenate([self._hi, self._limits - free])
        lower = np.concatenate([self._lo, -self._limits - free])
        U, iterations = self._backend.solve(f, lower, upper)
        U = np.clip(U, self._lo, self._hi)  # a solver's feasibility tolerance never leaks out
        states = np.vstack([x, (c.Phi @ x + c.Gamma @ U).reshape(self.N, self._n)])
        return Plan(U.reshape(self.N, self._m), states, iterations)

    def describe(self) -> dict[str, Any]:
        return {
            "horizon": self.N,
            "u_min": self._lo[: self._m].tolist(),
            "u_max": self._hi[: self._m].tolist(),
            "solver": self.solver,
            "terminal": self.terminal if isinstance(self.terminal, str) else "given",
            "state_bounds": [{"index": b.index, "bound": b.bound} for b in self.state_bounds],
        }
