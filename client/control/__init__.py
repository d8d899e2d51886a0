"""Host-side control math for the arm client (python-control / MATLAB conventions).

Discrete-time models use ``x_{k+1} = A x_k + B u_k`` with state feedback
``u_k = -K x_k``. Input delay is modelled as a FIFO of ``d`` commands: a command
computed at tick ``k`` reaches the plant at tick ``k + d``.

Modules
-------
discretize       c2d_zoh, double_integrator
controllability  ctrb, is_controllable
lqr              dlqr, finite_horizon_lqr, tvlqr
bryson           bryson
delay            delay_augment, augment_cost, delayed_closed_loop,
                 critical_delay_ticks, critical_delay_s, delay_independent_stable
analysis         spectral_radius, delay_phase_deg, alias_frequency,
                 discrete_pole_to_continuous, natural_frequency_damping
simulate         simulate_delayed, settling_time, peak_command
mpc              Mpc, StateBound, first_move_gain (condensed QP, DAQP or OSQP; import it
                 as client.control.mpc)
"""

from .analysis import (
    alias_frequency,
    delay_phase_deg,
    discrete_pole_to_continuous,
    natural_frequency_damping,
    spectral_radius,
)
from .bryson import bryson
from .controllability import ctrb, is_controllable
from .delay import (
    augment_cost,
    critical_delay_s,
    critical_delay_ticks,
    delay_augment,
    delay_independent_stable,
    delayed_closed_loop,
)
from .discretize import c2d_zoh, double_integrator
from .lqr import dlqr, finite_horizon_lqr, tvlqr
from .simulate import peak_command, settling_time, simulate_delayed

__all__ = [
    "alias_frequency",
    "augment_cost",
    "bryson",
    "c2d_zoh",
    "critical_delay_s",
    "critical_delay_ticks",
    "ctrb",
    "delay_augment",
    "delay_independent_stable",
    "delay_phase_deg",
    "delayed_closed_loop",
    "discrete_pole_to_continuous",
    "dlqr",
    "double_integrator",
    "finite_horizon_lqr",
    "is_controllable",
    "natural_frequency_damping",
    "peak_command",
    "settling_time",
    "simulate_delayed",
    "spectral_radius",
    "tvlqr",
]
