"""The safety envelope: a loop that is leaving its band is stopped before it does.

Every host tick the guard looks at each regulated joint's error about its reference and its
velocity, and stops the run (the session then holds the arm in position mode where it is, and
idles it at the end) when any of these holds:

* **growing oscillation** — the error's successive half-cycle peaks (the largest |e| between
  two sign changes) grow `GROWTH_PEAKS` times in a row, each above a noise floor. A stable loop's
  peaks shrink (its poles are inside the unit circle), however slowly; a diverging one's grow,
  and they grow well before they reach the band, so this catches a marginally unstable loop (a
  delay just past the critical one) while it is still small.
* **about to leave the band** — the error the joint would have after `BRAKE_TICKS` host ticks
  at its present speed, e + 3·dt·q̇, is outside the band (default ±0.1 rad about the
  reference). A fast divergence (a gain far too high doubles its error every tick) leaves no
  room for peaks to be counted; this is the look-ahead that stops it with the band unbroken.
* **too fast** — |q̇| above a fraction (default 50 %) of the joint's velocity limit as the
  controller reports it (`joint_limits`), or a position outside the controller's own limits
  (with their tolerance), on any joint.

The check is pure (no I/O): `HostLoop` calls it before each command, and a trip ends the run
with `Trace.stopped` set to the reason.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from protocol.wire import JointLimit

DEFAULT_BAND_RAD = 0.1
DEFAULT_VELOCITY_FRACTION = 0.5
GROWTH_PEAKS = 3
"""Successive growing half-cycle peaks that make a divergence (three growths: four peaks)."""
GROWTH_FLOOR_FRACTION = 0.05
"""Peaks below this fraction of the band are noise (the emulator's and a real encoder's)."""
BRAKE_TICKS = 3
"""Look-ahead: the band must still hold after this many ticks at the present speed."""


class EnvelopeTripped(RuntimeError):
    """The guard stopped a run; the message is the reason."""


@dataclass(frozen=True)
class Envelope:
    """The band and the limits a run is held inside."""

    band_rad: float = DEFAULT_BAND_RAD
    velocity_fraction: float = DEFAULT_VELOCITY_FRACTION
    limits: tuple[JointLimit, ...] = ()
    """The controller's joint limits (read over the wire); empty: only the band applies."""
    joints: tuple[int, ...] = (0,)
    """The joints whose error is watched (the others are checked against their limits only)."""
    enabled: bool = True

    def __post_init__(self) -> None:
        if not 0 < self.band_rad < math.inf:  # NaN or inf would never trip
            raise ValueError(
                f"the envelope's band must be positive and finite, not {self.band_rad}"
            )
        if not 0 < self.velocity_fraction <= 1:
            raise ValueError(
                f"the velocity fraction must be in (0, 1], not {self.velocity_fraction}"
            )

    def guard(self, rate_hz: float) -> Guard:
        return Guard(self, 1.0 / rate_hz)

    def as_dict(self) -> dict[str, Any]:
        return {
            "enabled": self.enabled,
            "band_rad": self.band_rad,
            "velocity_fraction": self.velocity_fraction,
            "velocity_limit_rad_s": [lim.velocity_max for lim in self.limits],
            "joints": list(self.joints),
        }


@dataclass
class _Peaks:
    """Half-cycle peaks of one joint's error."""

    sign: float = 0.0
    peak: float = 0.0
    peaks: list[float] = field(default_factory=list)

    def add(self, e: float, floor: float) -> bool:
        """Feed one error sample; True when the last GROWTH_PEAKS completed peaks all grew."""
        s = float(np.sign(e))
        if s == 0.0:
            return False
        if s != self.sign:
            if self.sign != 0.0:
                self.peaks.append(self.peak)
                del self.peaks[: -(GROWTH_PEAKS + 1)]
            self.sign, self.peak = s, abs(e)
        else:
            self.peak = max(self.peak, abs(e))
        p = self.peaks
        if len(p) < GROWTH_PEAKS + 1 or p[0] < floor:
            return False
        return all(b > a for a, b in itertools.pairwise(p))


@dataclass
class Guard:
    """One run's monitor. `check` returns the reason to stop, or None."""

    envelope: Envelope
    period_s: float
    _peaks: dict[int, _Peaks] = field(default_factory=dict)

    def check(self, q: np.ndarray, qd: np.ndarray, reference: np.ndarray) -> str | None:
        env = self.envelope
        if not env.enabled:
            return None
        for j, lim in enumerate(env.limits[: len(q)]):
            if abs(qd[j]) > env.velocity_fraction * lim.velocity_max:
                return (
                    f"joint {j} at {qd[j]:+.2f} rad/s, past {env.velocity_fraction:.0%} of its "
                    f"{lim.velocity_max:.2f} rad/s limit"
                )
            tol = lim.position_tolerance  # the controller's own allowance past each limit
            if not lim.position_min - tol <= q[j] <= lim.position_max + tol:
                return (
                    f"joint {j} at {q[j]:+.3f}, outside its limits "
                    f"[{lim.position_min:.3f}, {lim.position_max:.3f}] ± {tol:g}"
                )
        for j in env.joints:
            e = float(q[j] - reference[j])
            ahead = e + BRAKE_TICKS * self.period_s * float(qd[j])  # where it is heading
            if max(abs(e), abs(ahead)) > env.band_rad:
                return (
                    f"joint {j}: error {e:+.3f} rad at {qd[j]:+.2f} rad/s would leave the "
                    f"±{env.band_rad:g} rad band within {BRAKE_TICKS} ticks"
                )
            peaks = self._peaks.setdefault(j, _Peaks())
            if peaks.add(e, GROWTH_FLOOR_FRACTION * env.band_rad):
                grown = ", ".join(f"{1e3 * p:.1f}" for p in peaks.peaks)
                return f"joint {j}: oscillation growing (half-cycle peaks {grown} mrad)"
        return None


def envelope_for(
    limits: Sequence[JointLimit], joints: Sequence[int], band_rad: float, fraction: float
) -> Envelope:
    return Envelope(band_rad, fraction, tuple(limits), tuple(joints))
