"""Per-solve times of the MPC's QP solvers on the lesson's plant (the figures behind the
solver choice in client/control/mpc.py).

    .venv/bin/python scripts/mpc_solver_times.py [--horizons 20 40 80] [--repeats 3]

Each solver, warm-started, solves every tick of the 0.05 rad step (300 ticks, the closed loop on
the model) at |u| <= 8 rad/s², Q = diag(400, 1), R = 1/1024; p50 / p99 / max per solve over the
repeats, and the largest iteration count. Measure on a quiet machine: the figures are wall time.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from client.control import bryson, dlqr
from client.control.mpc import SOLVERS, Mpc
from client.experiments.lesson import plant


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--horizons", type=int, nargs="+", default=[20, 40, 80])
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    A, B = plant(100.0)
    Q = bryson([0.05, 1.0], [1.0])[0]
    R = np.array([[1 / 1024]])
    K = dlqr(A, B, Q, R)[0]
    print(
        f"{'solver':>6} {'N':>4} {'p50 µs':>8} {'p99 µs':>8} {'max µs':>8} {'iters':>6}  |u0 + Kx0|"
    )
    for solver in SOLVERS:
        for n in args.horizons:
            times, iters = [], 0
            for _ in range(args.repeats):
                mpc = Mpc(A, B, Q, R, n, u_max=8.0, solver=solver)
                x = np.array([-0.05, 0.0])
                for _ in range(300):
                    start = time.perf_counter()
                    plan = mpc.solve(x)
                    times.append(time.perf_counter() - start)
                    iters = max(iters, plan.iterations)
                    x = A @ x + B @ plan.first_move
            free = Mpc(A, B, Q, R, n, solver=solver).solve([0.3, -0.7]).first_move
            err = float(np.abs(free + K @ np.array([0.3, -0.7])).max())
            us = np.asarray(times) * 1e6
            print(
                f"{solver:>6} {n:4d} {np.percentile(us, 50):8.0f} {np.percentile(us, 99):8.0f} "
                f"{us.max():8.0f} {iters:6d}  {err:.1e}"
            )


if __name__ == "__main__":
    main()
