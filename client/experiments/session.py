"""One controller for every experiment: an emulator (with its lab) or a real arm (without).

The two targets share one code path; where they differ is said once, here:

* **emulator** — the lab resets the plant (at rest at q = 0), sets its payload and its uplink
  delay, and, on the virtual clock, steps time in lockstep with the host loop.
* **hardware** — only the vendor's wire protocol (TCP 50001, UDP 50000) and the realtime
  clock. A run starts with a move in position mode, at a safe speed, from wherever the arm is
  (read first) to the start pose; a delay is a host-side FIFO of commands (`CommandFifo`, the
  lesson's exercise); payload and disturbance ops do not exist (`RefusedOnHardware`).

On either target a delay can be put in the host (`delay_at="host"`) or, on the emulator, in
its uplink (`"link"`). Every regulated run is watched by the safety envelope
(`client.safety`); a run it stops ends in a position hold where the arm is, and the session
ends (`close`, also after Ctrl-C or any exception) in a hold followed by idle.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from protocol.description import ArmDescription
from protocol.lab import LAB_PORT, ImpairmentSpec
from protocol.wire import ErrorState, Mode, RobotInput

from ..arm.controllers import StateFeedback, VendorPosition
from ..arm.metrics import ArmRun
from ..arm.model import InputMode, read_description
from ..arm.model import N as NJ
from ..arm.trajectory import Trajectory
from ..driver import ArmDriver
from ..joint_control import NUM_JOINTS, CommandFifo, JointStateFeedback, PositionHold, zero_effort
from ..lab import LabClient
from ..loop import Controller, HostLoop, Trace
from ..safety import DEFAULT_BAND_RAD, DEFAULT_VELOCITY_FRACTION, Envelope
from .targeting import (
    TARGETS,
    RefusedOnHardware,
    SessionError,
    Unreachable,
    clock_for,
    delay_placement,
    plant_of,
    probe_lab,
)

__all__ = ["RefusedOnHardware", "Session", "SessionError", "Unreachable"]

SAFE_SPEED_RAD_S = 0.5
"""Hardware: the start-pose move's peak joint speed (a quintic peaks at 1.875 × mean speed)."""
HOLD_S = 0.5
"""A stop: this long in position mode at the measured pose (then idle, at the session's end)."""
APPROACH_TRIES = 3
APPROACH_STEP_RAD = 0.03
"""Largest target step per command in the approach (3 rad/s at 100 Hz; the quintic's peak
is 1.9 rad/s for the shoulder's 1 rad in 1 s)."""


def seconds_for(distance_rad: float, speed_rad_s: float, at_least_s: float) -> float:
    """A quintic's duration so that its peak speed (1.875 × distance / T) stays at `speed`."""
    return max(at_least_s, 1.875 * distance_rad / speed_rad_s)


@dataclass
class Session:
    driver: ArmDriver
    lab: LabClient | None
    clock: str = "virtual"
    rate_hz: float = 100.0
    description: ArmDescription | None = None
    target: str = "emulator"
    delay_at: str = "link"
    band_rad: float = DEFAULT_BAND_RAD
    velocity_fraction: float = DEFAULT_VELOCITY_FRACTION
    envelope_on: bool = True
    start_pose: np.ndarray = field(default_factory=lambda: np.zeros(NUM_JOINTS))
    """Hardware: where each lesson run starts (the emulator's reset pose, q = 0)."""
    safe_speed_rad_s: float | None = None
    """Peak speed of the approach to a start pose (None: the approach's own duration)."""
    stops: list[str] = field(default_factory=list)
    """Every reason the envelope gave, in order (the JSON reports them)."""
    effort_max: float | None = None
    """Joint 0's effort limit, set after every reset (None: the controller's own)."""
    plant: str | None = None
    """The emulator's `--plant`, from its lab; None on hardware, where nothing says (a real
    arm, or a lab-less emulator of either plant)."""
    on_run_start: Callable[[], None] | None = None
    """Called as a measured run starts (not an approach): a live trace sink opens its recording."""
    _host_delay_ticks: int = field(default=0, init=False, repr=False)
    _fifo: CommandFifo | None = field(default=None, init=False, repr=False)

    @classmethod
    async def open(
        cls,
        host: str,
        lab_host: str = "127.0.0.1",
        lab_port: int = LAB_PORT,
        clock: str | None = None,
        rate_hz: float = 100.0,
        lab_token: str | None = None,
        *,
        target: str = "emulator",
        delay_at: str | None = None,
        band_rad: float = DEFAULT_BAND_RAD,
        velocity_fraction: float = DEFAULT_VELOCITY_FRACTION,
        envelope: bool = True,
    ) -> Session:
        """Connect; `target` "auto" picks the emulator if its lab answers, else hardware."""
        if target not in TARGETS:
            raise SessionError(f"unknown target {target!r} (one of {', '.join(TARGETS)})")
        lab: LabClient | None = None
        status: dict[str, Any] | None = None
        if target != "hardware":
            probed = await probe_lab(lab_host, lab_port, lab_token)
            if probed is not None:
                lab, status = probed
            elif target == "emulator":
                raise Unreachable(
                    f"no emulator lab at {lab_host}:{lab_port}; "
                    "pass --target hardware to drive a real arm"
                )
        chosen = "emulator" if lab is not None else "hardware"
        try:
            clock = clock_for(status, clock)
            delay_at = delay_placement(chosen, delay_at)
            driver = ArmDriver(host)
            await driver.connect(clear_error=True)
        except BaseException:
            if lab is not None:
                await lab.close()
            raise
        session = cls(
            driver,
            lab,
            clock,
            rate_hz,
            target=chosen,
            delay_at=delay_at,
            band_rad=band_rad,
            velocity_fraction=velocity_fraction,
            envelope_on=envelope,
            safe_speed_rad_s=SAFE_SPEED_RAD_S if chosen == "hardware" else None,
            plant=None if status is None else plant_of(status, host),
        )
        session.description = await read_description(driver)
        return session

    @property
    def virtual(self) -> bool:
        return self.clock == "virtual"

    @property
    def hardware(self) -> bool:
        return self.target == "hardware"

    def refuse_on_hardware(self, what: str) -> None:
        if self.hardware:
            raise RefusedOnHardware(f"{what} needs the emulator's lab; a real arm has none")

    def envelope(self, joints: Sequence[int] = (0,), widen_rad: float = 0.0) -> Envelope:
        """The envelope of a run on `joints`; `widen_rad`: a reference that steps by that much
        (the band is about the reference, so a deliberate step must not trip it)."""
        limits = () if self.description is None else self.description.joint_limits
        return Envelope(
            self.band_rad + widen_rad,
            self.velocity_fraction,
            tuple(limits),
            tuple(joints),
            self.envelope_on,
        )

    def header(self) -> dict[str, Any]:
        """What every experiment's JSON carries about where it ran."""
        return {
            "target": self.target,
            "delay_at": self.delay_at,
            "clock": self.clock,
            "envelope": self.envelope().as_dict(),
            "envelope_stops": list(self.stops),
        }

    async def close(self) -> None:
        """The arm held where it is, then idle; both connections closed (errors or not)."""
        try:
            with contextlib.suppress(Exception):
                await self.stop(idle=True)
        finally:
            await self.driver.close()
            if self.lab is not None:
                await self.lab.close()

    # --- the start of a run --------------------------------------------------------------

    def delay_ticks(self, delay_ms: float) -> int:
        return round(delay_ms * self.rate_hz / 1e3)

    async def set_delay(self, delay_ms: float) -> None:
        """The command delay from the next tick on: the FIFO (host) or the uplink (link)."""
        if self.delay_at == "host":
            self._host_delay_ticks = self.delay_ticks(delay_ms)
            if self._fifo is not None:
                self._fifo.ticks = self._host_delay_ticks
        else:
            assert self.lab is not None
            await self.lab.set_impairment(ImpairmentSpec(delay_ms=delay_ms), "uplink")

    async def reset(self, payload_kg: float | None = None, uplink_delay_ms: float = 0.0) -> None:
        """The emulator: the arm at rest (lab reset), its payload set. Hardware: nothing to
        reset (a payload cannot be set: it is refused). Either: the delay set, errors cleared."""
        await self.set_delay(uplink_delay_ms)
        if self.lab is not None:
            await self.lab.reset()
            if payload_kg is not None:
                await self.lab.payload(payload_kg)
        elif payload_kg is not None:
            self.refuse_on_hardware("setting the plant's payload")
        await self.driver.clear_error()
        if self.effort_max is not None:
            await self.driver.set_effort_max(0, self.effort_max)

    async def fresh_start(
        self, uplink_delay_ms: float = 0.0, controller: JointStateFeedback | None = None
    ) -> None:
        """The lesson's start: at rest at the start pose, the delay set, the joints in the
        controller's modes (default: every joint in effort). On the emulator the lab's reset
        is the start pose (q = 0) unless the controller holds the others elsewhere."""
        held = controller is not None and controller.hold is not None
        moves = self.hardware or held
        # A move first: the delay only after it and the mode switch, or position commands
        # still in flight would reach the drives after the switch (refused: wrong mode).
        await self.reset(uplink_delay_ms=0.0 if moves else uplink_delay_ms)
        if moves:
            pose = controller.hold if held and controller is not None else self.start_pose
            assert pose is not None
            await self.approach(pose[:NJ], gripper_m=float(pose[NJ]))
        modes = (Mode.EFFORT,) * NUM_JOINTS if controller is None else controller.modes
        await self.driver.set_modes(modes)
        if held and controller is not None:
            self.driver.send(controller.command(0.0))  # no effort yet; the others held
        if moves:
            await self.set_delay(uplink_delay_ms)

    async def measured(self) -> np.ndarray:
        """Every joint's position now: the lab's plant state, or the controller's own output."""
        if self.lab is not None:
            status = await self.lab.status(arm=0)
            return np.array(status["arms"][0]["positions"], dtype=float)
        self.driver.drain()
        self.driver.poll()
        reception = await self.driver.wait_output()
        return np.array([j.position for j in reception.output.joints])

    async def approach(
        self,
        q_target: ArrayLike,
        approach_s: float = 1.0,
        hold_s: float = 0.3,
        gripper_m: float = 0.0,
    ) -> Trace:
        """The vendor's position mode carries the arm from where it is to q_target on a
        quintic (at most `safe_speed_rad_s` if set), then holds.

        On a busy realtime host the approach can still trip a limit (a stall mid-move); on the
        emulator it is then retried from a fresh start, up to `APPROACH_TRIES` times."""
        target = np.asarray(q_target, dtype=float)
        for attempt in range(APPROACH_TRIES):
            await self.driver.set_modes((Mode.POSITION,) * NUM_JOINTS)
            q0 = (await self.measured())[:NJ]
            seconds = approach_s
            if self.safe_speed_rad_s is not None:
                distance = float(np.abs(target - q0).max())
                seconds = seconds_for(distance, self.safe_speed_rad_s, approach_s)
            move = Trajectory.quintic(q0, target, seconds)
            controller = VendorPosition(
                move,
                gripper_m=gripper_m,
                reference_lead_s=0.5 / self.rate_hz,
                max_step_rad=APPROACH_STEP_RAD,
            )
            trace = await self._arm_loop(controller, round((seconds + hold_s) * self.rate_hz))
            if trace.error_state == ErrorState.NONE:
                return trace
            log = await self.driver.get_log()
            if self.lab is None:
                raise SessionError(f"the move to the start pose failed: {log.strip()}")
            print(
                f"approach {attempt + 1}/{APPROACH_TRIES} failed ({log.strip()}); retrying",
                file=sys.stderr,
            )
            await self.lab.reset()
            await self.driver.clear_error()
        raise SessionError(f"the approach to {target.tolist()} failed repeatedly")

    # --- stops ------------------------------------------------------------------------------

    async def stop(self, idle: bool = False, seconds: float = HOLD_S) -> Trace:
        """Position mode at the measured pose for `seconds` (the drives brake the arm), then,
        with `idle`, every joint idle."""
        await self.driver.clear_error()
        q = await self.measured()
        await self.driver.set_modes((Mode.POSITION,) * NUM_JOINTS)
        trace = await self._hostloop(PositionHold(q), round(seconds * self.rate_hz), None)
        if idle:
            await self.driver.set_modes((Mode.IDLE,) * NUM_JOINTS)
        return trace

    async def _after(self, trace: Trace) -> None:
        if trace.stopped is not None:
            self.stops.append(trace.stopped)
            await self.stop()
        if trace.error_state != ErrorState.NONE:
            await self.driver.clear_error()

    # --- runs -------------------------------------------------------------------------------

    def _fifo_for(self, fill: RobotInput) -> CommandFifo | None:
        if self.delay_at != "host":
            self._fifo = None
        else:
            self._fifo = CommandFifo(self._host_delay_ticks, fill)
        return self._fifo

    async def _hostloop(
        self,
        controller: Any,
        steps: int,
        reference: Callable[[float], np.ndarray] | None,
        joints: Sequence[int] = (),
        fifo: CommandFifo | None = None,
        widen_rad: float = 0.0,
    ) -> Trace:
        guard = self.envelope(joints, widen_rad).guard(self.rate_hz) if joints else None
        loop = HostLoop(
            self.driver,
            controller,
            self.rate_hz,
            lab=self.lab if self.virtual else None,
            reference=reference,
            fifo=fifo,
            guard=guard,
        )
        return await loop.run(steps)

    async def step_response(
        self,
        K: np.ndarray,
        step: float,
        steps: int,
        delay_ticks: int = 0,
        uplink_delay_ms: float = 0.0,
        *,
        joint: int = 0,
        inertia: float = 1.0,
        hold: np.ndarray | None = None,
    ) -> Trace:
        """The lesson's step on `joint` from its start, u = −K(x − x_ref), the command
        delayed by `uplink_delay_ms` (link or host). `delay_ticks`: an augmented gain's.

        The double integrator (default): every joint in effort, u sent as is, the start pose
        `start_pose`. An arm joint: `hold` is the start pose, the other joints are held there in
        position mode, and u is sent as τ = inertia·u in external_effort mode."""
        start = self.start_pose if hold is None else np.asarray(hold, dtype=float)
        reference = float(start[joint]) + step
        controller = JointStateFeedback(
            np.asarray(K, dtype=float),
            reference=reference,
            joint=joint,
            delay_ticks=delay_ticks,
            mode=Mode.EFFORT if hold is None else Mode.EXTERNAL_EFFORT,
            inertia=inertia,
            hold=None if hold is None else start,
        )
        await self.fresh_start(uplink_delay_ms, controller)
        target = np.array(start, dtype=float)
        target[joint] = reference  # the other joints: not regulated, or held where they are
        fill = zero_effort() if hold is None else controller.command(0.0)
        trace = await self._hostloop(
            controller, steps, lambda t: target, (joint,), self._fifo_for(fill)
        )
        await self._after(trace)
        return trace

    async def regulate(
        self, controller: Controller, step: float, steps: int, uplink_delay_ms: float = 0.0
    ) -> Trace:
        """The lesson's step of joint 0 to `step` with any controller (MPC, say), from a fresh
        start. On the emulator the loop runs unguarded, so a clipped loop's overshoot is
        measured whole; on hardware the envelope guards it."""
        await self.fresh_start(uplink_delay_ms)
        target = np.zeros(NUM_JOINTS)
        target[0] = step  # the other joints are not regulated (zero effort)
        joints = (0,) if self.hardware else ()
        fifo = self._fifo_for(zero_effort())
        trace = await self._hostloop(controller, steps, lambda t: target, joints, fifo)
        await self._after(trace)
        return trace

    async def _arm_loop(
        self, controller: Any, steps: int, guarded: bool = False, widen_rad: float = 0.0
    ) -> Trace:
        def reference(t: float) -> np.ndarray:
            q, _, _ = controller.reference(t + controller.time_offset_s)
            return np.concatenate([q, [controller.gripper_m]])

        fifo = self._fifo if guarded else None
        joints = tuple(range(NJ)) if guarded else ()
        return await self._hostloop(controller, steps, reference, joints, fifo, widen_rad)

    async def run(
        self,
        name: str,
        controller: StateFeedback | VendorPosition,
        segments: Sequence[tuple[float, Callable[[], Awaitable[None]] | None]],
        mode: InputMode | None,
        widen_rad: float = 0.0,
    ) -> ArmRun:
        """Run `controller` over consecutive segments (duration, hook before it) on one clock.

        `mode` None keeps the arm in position mode (the vendor loop); otherwise the six arm
        joints switch to effort or external_effort, the gripper stays held in position mode.
        `widen_rad`: the reference's own steps, added to the envelope's band.
        """
        first: RobotInput | None = None
        if mode is not None:
            arm_mode = Mode.EFFORT if mode == "effort" else Mode.EXTERNAL_EFFORT
            await self.driver.set_modes((arm_mode,) * NJ + (Mode.POSITION,))
            if isinstance(controller, StateFeedback):
                first = controller.first_command()
                self.driver.send(first)
        self._fifo_for(first if first is not None else zero_effort())
        joined = Trace(self.rate_hz)
        if self.on_run_start is not None:  # after `joined`: the segments' traces are the run
            self.on_run_start()
        elapsed = 0.0
        for duration, hook in segments:
            if hook is not None:
                await hook()
            controller.time_offset_s = elapsed
            steps = round(duration * self.rate_hz)
            trace = await self._arm_loop(controller, steps, True, widen_rad)
            joined.extend(trace, elapsed)
            elapsed += steps / self.rate_hz
            if trace.error_state != ErrorState.NONE or trace.stopped is not None:
                joined.error_state, joined.stopped = trace.error_state, trace.stopped
                break
        await self._after(joined)
        return ArmRun.of(name, joined, controller.record)
