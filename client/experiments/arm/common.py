"""What the arm experiments share: their settings, the context they run in, one controller
constructor."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from protocol.description import ArmDescription

from ...arm.controllers import StateFeedback
from ...arm.design import Design, Tolerances, hover_design
from ...arm.metrics import ArmRun, figures
from ...arm.model import ArmModel, InputMode
from ...arm.trajectory import Trajectory
from ...arm.viz import ArmTraceSink
from ...lab import LabClient
from ..session import RefusedOnHardware, Session

LESSON_PAYLOAD_KG = 0.2
"""The lesson's 200 g in the gripper: what the emulator's lab fits unless told otherwise."""
DEFAULT_Q_STAR = (0.0, 1.0, 1.0, 0.0, 0.0, 0.0)
"""The hover: shoulder and elbow 1 rad (well inside 0..π and 0..3π/4), wrist neutral."""
DEFAULT_Q_GOAL = (0.5, 1.4, 0.6, 0.4, -0.4, 0.5)
"""The quintic's goal: every joint moves (0.4–0.5 rad), inside every limit."""
SUBCOMMANDS = ("hover", "track", "payload", "delay", "mpc")
DISTURBANCE_LABEL = "client-side effort offset"
HOVER_DISTURBANCE = "lab disturbance op: an external torque on the plant, unseen by the firmware"
DIVERGED_RAD = 0.15
MOVING_RAD_S = 0.05
DELAY_SETTLE_S = 0.3
"""Delay runs: this long undelayed after the mode switch, then the uplink delay is set."""
DELAY_KICK_S = 0.6
"""... and the hover's disturbance step comes this late (after the delay is in force)."""


@dataclass(frozen=True)
class ArmSettings:
    rate_hz: float = 100.0
    q_star: tuple[float, ...] = DEFAULT_Q_STAR
    payload_kg: float = LESSON_PAYLOAD_KG
    """What the client is told (its model's payload)."""
    plant_payload_kg: float | None = None
    """What the lab sets on the plant (default: the same as told)."""
    mode: InputMode = "effort"
    tolerances: Tolerances = field(default_factory=Tolerances)
    approach_s: float = 1.0
    approach_hold_s: float = 0.3
    # hover
    disturbance_nm: float = 1.0
    disturbance_joint: int = 1
    disturbance_at_s: float = 1.0
    hover_s: float = 3.0
    # track
    q_goal: tuple[float, ...] = DEFAULT_Q_GOAL
    move_s: float = 2.0
    track_lead_s: float = 0.5
    track_tail_s: float = 1.5
    # payload
    payload_after_kg: float = 0.5
    step_rad: tuple[float, ...] = (0.0, 0.1, -0.1, 0.0, 0.0, 0.0)
    payload_times_s: tuple[float, float, float, float, float] = (0.5, 1.8, 3.0, 3.5, 4.8)
    """Step, step back, payload change (lab op; the recomputed gain switches), the same step
    again, end. Each step has 1.3 s to settle (the loops settle in about 0.5 s)."""
    payload_controllers: tuple[str, ...] = (
        "lqr stale",
        "lqr recomputed",
        "lqr new τ* only",
        "vendor",
    )
    """"lqr new τ* only" keeps the stale gain but recomputes the feed-forward: it separates
    what the payload change does to the gain from what it does to the gravity cancellation."""
    # delay
    delay_step_ms: float = 10.0
    max_delay_ms: float = 60.0
    delay_hold_s: float = 2.5
    delay_motion: str = "track"
    """"track": every controller follows the quintic while the delay is raised; "hover": the
    LQR and PD loops hold q* against a 1 N·m kick instead (friction then masks the margin)."""
    delay_controllers: tuple[str, ...] = ("lqr", "pd", "tvlqr", "vendor")

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def plant_kg(self) -> float:
        return self.payload_kg if self.plant_payload_kg is None else self.plant_payload_kg

    def trajectory(self) -> Trajectory:
        return Trajectory.quintic(self.q_star, self.q_goal, self.move_s, t0=self.track_lead_s)

    def as_dict(self) -> dict[str, Any]:
        return {
            "rate_hz": self.rate_hz,
            "q_star": list(self.q_star),
            "payload_kg_told": self.payload_kg,
            "payload_kg_plant": self.plant_kg,
            "mode": self.mode,
            "tolerances": self.tolerances.as_dict(),
        }


@dataclass
class Context:
    """What every experiment shares: the session, its settings, the model and a trace sink."""

    session: Session
    settings: ArmSettings
    sink: ArmTraceSink | None = None
    progress: Callable[[str], None] | None = None

    def model(self, payload_kg: float | None = None) -> ArmModel:
        s = self.settings
        return ArmModel(self.description, s.payload_kg if payload_kg is None else payload_kg)

    def design(self, model: ArmModel, q: ArrayLike | None = None) -> Design:
        s = self.settings
        return hover_design(model, s.q_star if q is None else q, s.tolerances, s.dt, s.mode)

    def note(self, message: str) -> None:
        if self.progress is not None:
            self.progress(message)

    def record(self, run: ArmRun, meta: dict[str, Any]) -> None:
        if self.sink is not None:
            self.sink.record_run(run, meta)

    async def start(self, q: ArrayLike, payload_kg: float, delay_ms: float = 0.0) -> None:
        """At rest at q: the emulator resets and sets the plant's payload first; a real arm
        moves there from wherever it is (its payload is what it carries)."""
        s = self.session
        await s.reset(None if s.hardware else payload_kg, delay_ms)
        await s.approach(q, self.settings.approach_s, self.settings.approach_hold_s)

    def figures(self, run: ArmRun, model: ArmModel, **kwargs: Any) -> dict[str, Any]:
        return figures(run, model.effort_max, self.description.joint_limits, **kwargs)

    @property
    def lab(self) -> LabClient:
        """The emulator's lab (an experiment that needs it has refused on hardware already)."""
        if self.session.lab is None:
            raise RefusedOnHardware("this experiment needs the emulator's lab")
        return self.session.lab

    @property
    def description(self) -> ArmDescription:
        assert self.session.description is not None  # read when the session opened
        return self.session.description

    def header(self, experiment: str) -> dict[str, Any]:
        return {
            "experiment": f"arm {experiment}",
            **self.session.header(),
            **self.settings.as_dict(),
        }


def feedback(
    settings: ArmSettings,
    reference: Any,
    gain: Callable[[float], np.ndarray],
    feedforward: Callable[[float], np.ndarray],
    model: ArmModel,
    disturbance: Callable[[float], np.ndarray] | None = None,
) -> StateFeedback:
    c = StateFeedback(
        reference,
        gain=gain,
        feedforward=feedforward,
        mode=settings.mode,
        effort_max=model.effort_max,
        reference_lead_s=settings.dt / 2,
    )
    if disturbance is not None:
        c.disturbance = disturbance
    return c
