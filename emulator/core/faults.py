"""Injected hardware faults: what the lab can break on a joint, and how it is applied.

Only a fault's physics changes here. The error state a fault makes the firmware latch
(joint_disabled_unexpectedly for free_spin, joint_overheated once hot) stays until the driver
clears it, as on the real controller.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from protocol.errors import ProtocolError
from protocol.lab import FaultRequest

NUM_JOINTS = 7
AMBIENT_C = 30.0

FAULT_PARAMS: dict[str, dict[str, tuple[float, float, float]]] = {
    "free_spin": {},
    "stuck": {},
    "overheat": {"rate": (1.0, 0.0, 1000.0)},
    "encoder_noise": {"std": (0.001, 0.0, 10.0)},
    "encoder_bias": {"bias": (0.01, -10.0, 10.0)},
}
"""Per fault kind, its parameters when injected: (default, min, max).

overheat `rate`: the initial climb of the rotor temperature in °C/s (towards ambient + 120 ×
rate, time constant 120 s); encoder_noise `std` and encoder_bias `bias` in rad (m for the
gripper), added to the measured position the firmware controls on and reports.
"""
CLEAR_PARAMS = {"cool": (0.0, 0.0, 1.0)}
"""Clearing overheat with `cool: 1` also returns the joint's temperatures to ambient (a motor
left to cool); otherwise it cools on its own time constants (minutes)."""


@dataclass
class Faults:
    """The faults in force on one arm."""

    free_spin: set[int] = field(default_factory=set)
    stuck: set[int] = field(default_factory=set)
    encoder_noise_std: np.ndarray = field(default_factory=lambda: np.zeros(NUM_JOINTS))
    encoder_bias: np.ndarray = field(default_factory=lambda: np.zeros(NUM_JOINTS))
    heat_w: np.ndarray = field(default_factory=lambda: np.zeros(NUM_JOINTS))
    """Extra heating, in °C per second of rise towards which the rotor climbs."""
    noisy: bool = False
    """Some joint has encoder noise (read every tick: cheaper than looking at the array)."""

    def summary(self) -> dict[str, list[float] | list[int]]:
        return {
            "free_spin": sorted(self.free_spin),
            "stuck": sorted(self.stuck),
            "encoder_noise_std": [float(x) for x in self.encoder_noise_std],
            "encoder_bias": [float(x) for x in self.encoder_bias],
            "overheat_rate": [float(x) for x in self.heat_w],
        }

    def apply(self, request: FaultRequest, temperature: np.ndarray) -> None:
        """Inject or clear `request`'s fault; `temperature` (2 × joints) is cooled if asked."""
        joint = request.joint
        if request.action == "inject" and joint is None:
            raise ProtocolError(f"fault {request.kind}: needs a joint")
        if joint is not None and joint >= NUM_JOINTS:
            raise ProtocolError(f"fault: joint {joint} but the arm has {NUM_JOINTS}")
        kinds = tuple(FAULT_PARAMS) if request.kind == "all" else (request.kind,)
        inject = request.action == "inject"
        joints = range(NUM_JOINTS) if joint is None else [joint]
        for kind in kinds:
            params = _params(request, kind)
            for j in joints:
                if kind == "free_spin":
                    (self.free_spin.add if inject else self.free_spin.discard)(j)
                elif kind == "stuck":
                    (self.stuck.add if inject else self.stuck.discard)(j)
                elif kind == "overheat":
                    self.heat_w[j] = params["rate"] if inject else 0.0
                    if not inject and params["cool"]:
                        temperature[:, j] = AMBIENT_C
                elif kind == "encoder_noise":
                    self.encoder_noise_std[j] = params["std"] if inject else 0.0
                elif kind == "encoder_bias":
                    self.encoder_bias[j] = params["bias"] if inject else 0.0
        self.noisy = bool(np.count_nonzero(self.encoder_noise_std))


def _params(request: FaultRequest, kind: str) -> dict[str, float]:
    allowed = FAULT_PARAMS[kind] if request.action == "inject" else CLEAR_PARAMS
    unknown = set(request.params) - set(allowed)
    if unknown and request.kind != "all":
        raise ProtocolError(
            f"fault {request.action} {kind}: unknown params {sorted(unknown)}; "
            f"known: {sorted(allowed) or 'none'}"
        )
    out = {}
    for name, (default, lo, hi) in allowed.items():
        value = request.params.get(name, default)
        if not lo <= value <= hi:
            raise ProtocolError(f"fault {kind}: {name} {value!r} is outside [{lo}, {hi}]")
        out[name] = value
    return out
