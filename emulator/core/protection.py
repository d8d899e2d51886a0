"""What trips a joint's protection: its limits (with their tolerance) and its temperature.

Pure pieces the firmware's tick calls: `limit_exceeded` says which limit a measured state
breaks, in the vendor firmware's words, and `Thermal` is the first-order rotor and driver
temperature model that overheating is judged on.
"""

from __future__ import annotations

import numpy as np

from .cascade import LIMIT_KINDS, P_HI, P_LO, V_LIMIT, add_square, first_limit
from .drives import JointTables
from .faults import AMBIENT_C, NUM_JOINTS

OVERHEAT_C = 95.0
HEAT_TICKS = 10


def limit_exceeded(
    q: np.ndarray, qd: np.ndarray, effort: np.ndarray, modes: np.ndarray, t: JointTables
) -> str:
    """The message for the first joint outside its limits plus tolerance, or '' if none is.

    Joints in idle are not checked (firmware 1.8.1)."""
    code = first_limit(t.rows, modes, q, qd, effort)
    if code < 0:
        return ""
    j, kind = divmod(code, 3)
    if LIMIT_KINDS[kind] == "position":
        lo, hi = t.rows[P_LO, j], t.rows[P_HI, j]
        return (
            f"Joint {j} position limit exceeded: expected in range "
            f"[{lo:f}, {hi:f}], motor reported {q[j]:f}"
        )
    if LIMIT_KINDS[kind] == "velocity":
        bound = t.rows[V_LIMIT, j]
        return (
            f"Joint {j} velocity limit exceeded: expected in range "
            f"[{-bound:f}, {bound:f}], motor reported {qd[j]:f}"
        )
    return f"Joint {j} effort limit exceeded: motor reported {effort[j]:f}"


class Thermal:
    """First-order rotor (row 0, 2 min time constant) and driver (row 1, 5 min) temperatures,
    rising with the square of effort.

    The time constants are minutes, so the filter steps once every HEAT_TICKS ticks on the
    mean square effort of those ticks (an overheat is noticed within 20 ms)."""

    def __init__(self) -> None:
        self.temperature = np.full((2, NUM_JOINTS), AMBIENT_C)
        self.snapshot = self.temperature.copy()
        """The temperatures as they were last judged: what the published samples carry (a
        copy, as the filter updates `temperature` in place)."""
        self.hot = False
        self._effort_sq = np.zeros(NUM_JOINTS)
        self._ticks = 0

    def tick(self, effort: np.ndarray, heat_w: np.ndarray, dt: float, t: JointTables) -> None:
        add_square(self._effort_sq, effort)
        self._ticks += 1
        if self._ticks < HEAT_TICKS:
            return
        dt *= self._ticks
        mean_sq = self._effort_sq / self._ticks
        self._effort_sq[:] = 0.0
        self._ticks = 0
        rise = 60.0 * mean_sq * t.inv_emax_sq + 120.0 * heat_w
        temperature = self.temperature
        temperature[0] += (AMBIENT_C + rise - temperature[0]) * min(1.0, dt / 120.0)
        temperature[1] += (AMBIENT_C + 0.5 * rise - temperature[1]) * min(1.0, dt / 300.0)
        self.changed()

    def changed(self) -> None:
        """The temperatures were set from outside (a joint cooled): judge them anew."""
        self.hot = bool(np.count_nonzero(self.temperature > OVERHEAT_C))
        self.snapshot = self.temperature.copy()

    def overheated(self) -> str:
        """The message for the first overheated joint, or '' if none is."""
        if not self.hot:
            return ""
        temperature = self.temperature
        j = int(np.flatnonzero(temperature.max(axis=0) > OVERHEAT_C)[0])
        return (
            f"Joint {j} overheated: rotor {temperature[0, j]:.1f} C, "
            f"driver {temperature[1, j]:.1f} C (limit {OVERHEAT_C:.0f} C)"
        )
