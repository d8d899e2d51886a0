"""The controller's firmware as a pure state machine: modes, errors, the 500 Hz loop.

Nothing here reads a clock or touches a socket. Its caller (`core.arm`) hands it:

* `receive_udp(data, now)` for each real-time datagram that reached the controller; it
  returns the robot output datagram that answers it;
* `configuration_channel.handle_tcp(firmware, request, now)` for each decoded configuration
  request (that module holds what the configuration channel does);
* `tick(now)` once per control period: watchdog, limits, the per-mode law and the drives'
  cascade over the period (`cascade`, through `Drives`) while stepping the plant, then the
  sample it produces.

The vendor's behaviour it reproduces is in the project's fact sheet (modes, friction model,
limits, error states); where the vendor is silent the choice is documented at the code.
"""

from __future__ import annotations

import struct
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from ipaddress import IPv4Address
from typing import Any

import numpy as np

from protocol.description import ArmDescription
from protocol.wire import (
    ERROR_INFORMATION,
    ConfigurationAddress,
    ErrorState,
    Mode,
    RobotInput,
)

from .cascade import encoders, pack_joints, report
from .configuration import (
    Configuration,
    FirmwareSettings,
)
from .drives import Drives, JointTables, ModeGains
from .faults import Faults
from .inputs import InputCheck, refusal
from .plants import NUM_JOINTS, Dynamics, Plant
from .protection import Thermal, limit_exceeded

A = ConfigurationAddress
LOG_LINES = 64
_HEADER = struct.Struct("<BI4xQ")  # error state, output id, padding, timestamp µs


@dataclass
class TickStats:
    ticks: int = 0
    inputs: int = 0
    rejected_inputs: int = 0
    rejected_configurations: int = 0
    errors: int = 0


class Firmware:
    """One iNerve controller. `plant` is the hardware it drives; `dynamics` its model of it."""

    def __init__(
        self,
        boot: ArmDescription,
        plant: Plant,
        dynamics_factory: Any,
        settings: FirmwareSettings | None = None,
        rng: np.random.Generator | None = None,
        now: float = 0.0,
        factory_ip: str = "192.168.1.2",
    ) -> None:
        self.settings = settings or FirmwareSettings()
        self.factory_ip = IPv4Address(factory_ip)
        """The manual IP of a factory-fresh controller: the address the emulator started on."""
        self.boot = boot
        self.plant = plant
        self._dynamics_factory = dynamics_factory
        self.rng = rng or np.random.default_rng(0)
        self.true_correction = np.array([c.effort_correction for c in boot.joint_characteristics])
        self.eeprom: dict[ConfigurationAddress, Any] = {}
        self.faults = Faults()
        self.stats = TickStats()
        self.log: deque[str] = deque(maxlen=LOG_LINES)
        self.drives = Drives()
        self._tables: JointTables | None = None
        self._tables_for: ArmDescription | None = None
        self._gains_cache: dict[bytes, ModeGains] = {}
        self._tick_gains: ModeGains | None = None
        """The gains of the current modes at the current substep, until either changes."""
        self._substeps_for: FirmwareSettings | None = None
        self._boot(now)

    @property
    def tables(self) -> JointTables:
        """The configuration as arrays, rebuilt only when a configuration write replaced it."""
        desc = self.config.desc
        if self._tables_for is not desc or self._tables is None:
            t = self._tables = JointTables.of(desc)
            self._tables_for = desc
            self._gains_cache.clear()
            self._tick_gains = None
            # What the loop multiplies by every tick, worked out once per configuration: motor
            # units → joint effort (scale / the true correction), and applied → reported.
            self._out_scale = t.scale / self.true_correction
            self._report_scale = self.true_correction / t.corr
        return self._tables

    # --- lifecycle ------------------------------------------------------------------------

    def _boot(self, now: float) -> None:
        """Power-on: the boot configuration (and the EEPROM's), the controller clock at 0."""
        self.config = Configuration(description=self.boot, manual_ip=self.factory_ip)
        for address, value in self.eeprom.items():
            self.config.set_value(address, value)
        self.dynamics: Dynamics = self._dynamics_factory(self.config.desc)
        rebuild = getattr(self.plant, "rebuild", None)
        if rebuild is not None and getattr(self.plant, "description", None) is not self.boot:
            rebuild(self.config.desc)  # a reboot restores the boot body too, not only its data
        self.power_on_s = now
        self.error_state = ErrorState.NONE
        self.output_id = 0
        self.clock_origin_s = now
        self.last_input_s = now
        self.thermal = Thermal()
        self.drives.reset()
        self.applied_effort = np.zeros(NUM_JOINTS)
        self.compensation = np.zeros(NUM_JOINTS)
        self._command = np.zeros((NUM_JOINTS, 3))
        self._pending_values: tuple[float, ...] | None = None
        self._modes_changed()
        self._sample(now)
        self._published = self._pending
        self._reply_tail: bytes | None = None
        self._stamp_us = 0

    def power_on(self, now: float) -> None:
        """The daemon started: the controller's clock (and its log's times) start at `now`."""
        self.power_on_s = self.clock_origin_s = self.last_input_s = now

    def reset(self, now: float) -> None:
        """The lab's reset: power-cycle with the arm back at rest (EEPROM kept)."""
        self.plant.reset()
        self.faults = Faults()
        self.log.clear()
        self._boot(now)

    def handshake(self, now: float) -> None:
        """A new driver: the output id and the output timestamps start again."""
        self.output_id = 0
        self.clock_origin_s = now
        self.last_input_s = now
        self._reply_tail = None

    def connection_lost(self, now: float) -> None:
        """The vendor: the controller returns to idle when the driver's connection is lost."""
        self.set_modes((Mode.IDLE,) * NUM_JOINTS)
        self.record(
            f"driver connection lost at {now - self.power_on_s:.3f} s since power-on; "
            "all joints idle"
        )

    # --- errors and log -------------------------------------------------------------------

    def record(self, line: str) -> None:
        self.log.append(line)

    def raise_error(self, state: ErrorState, message: str) -> None:
        """Latch the first error only; every joint idles until the driver clears it."""
        if self.error_state != ErrorState.NONE:
            return
        self.error_state = state
        self.stats.errors += 1
        self.record(f"{message}. Setting to idle.")
        self.drives.reset()
        self._modes_changed()

    def clear_error(self) -> None:
        if self.error_state != ErrorState.NONE:
            self.record(f"error {self.error_state.name} cleared by the driver")
        self.error_state = ErrorState.NONE
        self.log.clear()
        self.set_modes((Mode.IDLE,) * NUM_JOINTS)
        self._modes_changed()

    def log_text(self) -> str:
        return "\n".join(self.log)

    def error_information(self) -> str:
        return ERROR_INFORMATION[self.error_state]

    # --- modes and body -------------------------------------------------------------------

    def body_changed(self) -> None:
        """A configuration write replaced the links, joints or end effector: the firmware's
        model of the arm and the plant's body follow it."""
        self.dynamics = self._dynamics_factory(self.config.desc)
        rebuild = getattr(self.plant, "rebuild", None)
        if rebuild is not None:
            rebuild(self.config.desc)

    def set_modes(self, modes: tuple[Mode, ...]) -> None:
        self._take_pending_input()  # inputs that arrived before the change apply first
        q, _ = self.measured()
        old = self.config.modes
        for j, mode in enumerate(modes):
            if mode == old[j]:
                continue  # the same mode again is a no-op (the command is kept)
            # Position starts from where the joint is; since fw 1.9.4 velocity and both effort
            # modes start from a zero command; idle holds nothing.
            self._command[j] = (float(q[j]), 0.0, 0.0) if mode == Mode.POSITION else 0.0
            self.drives.reset(j)
        self.config.modes = tuple(modes)
        self._modes_changed()

    def _modes_changed(self) -> None:
        """Recompute what the per-datagram check and the loop read of the modes."""
        self._inputs = InputCheck(self.config.modes)
        effective = self.effective_modes()
        self._mode_array = np.fromiter(effective, dtype=np.intp, count=NUM_JOINTS)
        self._tick_gains = None

    def reboot(self, now: float) -> None:
        """The driver's reboot: the arm stays where it is; the EEPROM's values apply."""
        if self.config.factory_reset_flag:
            self.eeprom = {}
        self.record("reboot")
        self.plant.reset(self.plant.q.copy())
        self._boot(now)

    # --- real-time channel ----------------------------------------------------------------

    def clock_us(self, now: float) -> int:
        return max(0, round((now - self.clock_origin_s) * 1e6))

    def receive_udp(self, data: bytes, now: float) -> bytes | None:
        """The common datagrams, answered without building an object: a robot input of the
        configured modes with no error latched, or an output request. None: the caller
        decodes it (an error to latch, a malformed datagram) and calls `handle_udp`."""
        if data != b"\x01":
            values = self._inputs.values(data) if self.error_state == ErrorState.NONE else None
            if values is None:
                return None
            self.stats.inputs += 1
            self._pending_values = values
        self.last_input_s = now
        return self.reply()

    def handle_udp(self, request: RobotInput | None, now: float) -> bytes:
        """Validate and latch a decoded robot input (None: output only); the answer."""
        self.last_input_s = now
        if request is not None:
            self.stats.inputs += 1
            self._latch(request)
        return self.reply()

    def reject_udp(self, state: ErrorState, message: str) -> bytes:
        """A datagram the codec refused (bad command byte or mode): latch and still answer."""
        self.stats.rejected_inputs += 1
        self.raise_error(state, message)
        return self.reply()

    def reply(self) -> bytes:
        """The robot output datagram: the published sample, a fresh id, the error state."""
        self.output_id = (self.output_id + 1) & 0xFFFFFFFF
        if self._reply_tail is None:
            self._reply_tail = self._encode_published()
        return _HEADER.pack(self.error_state, self.output_id, self._stamp_us) + self._reply_tail

    def _encode_published(self) -> bytes:
        """The 168 bytes of the joints, packed once per sample (not per reply)."""
        at_s, q, qd, effort, external, temperature = self._published
        self._stamp_us = self.clock_us(at_s)
        rows = np.empty((NUM_JOINTS, 6), dtype="<f4")
        pack_joints(q, qd, effort, external, temperature, rows)
        return rows.tobytes()

    def _latch(self, request: RobotInput) -> None:
        if self.error_state != ErrorState.NONE:
            return  # every joint is idle until the driver clears the error
        if len(request.joints) != NUM_JOINTS:
            self.stats.rejected_inputs += 1
            return
        refused = refusal(request, self.config.modes)
        if refused is not None:
            self.stats.rejected_inputs += 1
            self.raise_error(*refused)
            return
        self._pending_values = tuple(x for joint in request.joints for x in joint.values)

    def _take_pending_input(self) -> None:
        """The newest accepted input becomes the command (zero-order hold until the next)."""
        if self._pending_values is not None:
            self._command = np.array(self._pending_values, dtype=float).reshape(NUM_JOINTS, 3)
            self._pending_values = None

    # --- the loop ------------------------------------------------------------------------

    def measured(self) -> tuple[np.ndarray, np.ndarray]:
        """What the encoders say, in kinematic coordinates (offset removed, faults applied)."""
        return self._measure(self.tables)

    def _measure(self, t: JointTables) -> tuple[np.ndarray, np.ndarray]:
        faults, plant = self.faults, self.plant
        q, qd = np.empty(NUM_JOINTS), np.empty(NUM_JOINTS)
        encoders(plant.q, plant.qd, t.offset, faults.encoder_bias, q, qd)
        if faults.noisy:
            q = q + self.rng.normal(0.0, 1.0, NUM_JOINTS) * faults.encoder_noise_std
        return q, qd

    def effective_modes(self) -> tuple[Mode, ...]:
        """The modes the joints are really in: all idle while an error is latched."""
        if self.error_state != ErrorState.NONE:
            return (Mode.IDLE,) * NUM_JOINTS
        return self.config.modes

    def tick(self, now: float) -> None:
        """One control period starting at `now`; the sample it produces is due at now + period."""
        for _ in self.tick_steps(now):
            pass

    def tick_steps(self, now: float) -> Iterator[None]:
        """`tick` in steps, one per drive substep: between two, the shell may answer the
        datagrams that arrived meanwhile. What a datagram reads and writes (the published
        sample, the pending input) is not what a tick in progress uses (its command was taken
        at its start), so answering mid-tick changes no value, only how long a reply waits.
        The exception is a datagram that latches an error: it resets the drives at once, and
        the tick's remaining substeps start from that, as a fault in mid-period would.

        The loop's hot path (500 times a second per arm): what depends only on the
        configuration, the settings or the modes is worked out when they change, not here."""
        s = self.settings
        self.stats.ticks += 1
        self._watchdog(now)
        self._take_pending_input()
        t = self.tables
        q, qd = self._measure(t)
        self._check_limits(q, qd, t)
        if self._substeps_for is not s:
            self._substeps_for = s
            self._substeps = max(1, round(s.drive_rate_hz / s.rate_hz))
            self._substep_s = s.period_s / self._substeps
            self._gains_cache.clear()  # their integral gains are per substep
            self._tick_gains = None
        substeps, h = self._substeps, self._substep_s
        modes = self._mode_array
        gains = self._tick_gains or self._gains(modes, t, h * 1e3)
        drives, plant, faults = self.drives, self.plant, self.faults
        self.compensation = drives.plan_tick(t, gains, modes, self._command, q, qd, self.dynamics)
        out_scale = self._out_scale
        stuck = sorted(faults.stuck) if faults.stuck else None
        effort_sum: np.ndarray | None = None
        for k in range(substeps):
            if k:
                yield
                q, qd = self._measure(t)
            effort = drives.effort(t, gains, modes, q, qd, out_scale)
            for j in faults.free_spin:
                effort[j] = 0.0
            effort_sum = effort if effort_sum is None else effort_sum + effort
            if stuck is None:
                plant.step(effort, h)
            else:  # a seized joint does not move, whatever the torque
                held = plant.q[stuck].copy()
                plant.step(effort, h)
                plant.pin(stuck, held)
        assert effort_sum is not None
        self.applied_effort = effort_sum / substeps if substeps > 1 else effort_sum
        self.thermal.tick(self.applied_effort, faults.heat_w, s.period_s, t)
        self._sample(now + s.period_s, t)

    def publish(self, now: float) -> None:
        """Make the pending sample the current output once its time has come."""
        if self._published is not self._pending and self._pending[0] <= now + 1e-9:
            self._published = self._pending
            self._reply_tail = None

    def _watchdog(self, now: float) -> None:
        s = self.settings
        if s.watchdog_action == "hold" or now - self.last_input_s <= s.watchdog_timeout_s:
            return
        if s.watchdog_action == "idle" and any(m != Mode.IDLE for m in self.config.modes):
            self.set_modes((Mode.IDLE,) * NUM_JOINTS)
            self.record(f"no robot input for {s.watchdog_timeout_s * 1e3:.0f} ms; all joints idle")
        elif s.watchdog_action == "error":
            self.raise_error(
                ErrorState.JOINT_COMMAND_FAILED,
                f"No robot input for {s.watchdog_timeout_s * 1e3:.0f} ms (watchdog)",
            )

    def _check_limits(self, q: np.ndarray, qd: np.ndarray, t: JointTables) -> None:
        message = limit_exceeded(q, qd, self.applied_effort, self._mode_array, t)
        if message:
            self.raise_error(ErrorState.JOINT_LIMIT_EXCEEDED, message)
            return
        message = self.thermal.overheated()
        if message:
            self.raise_error(ErrorState.JOINT_OVERHEATED, message)
        if self.faults.free_spin:
            j = min(self.faults.free_spin)
            self.raise_error(
                ErrorState.JOINT_DISABLED_UNEXPECTEDLY, f"Joint {j} disabled unexpectedly"
            )

    def _gains(self, modes: np.ndarray, t: JointTables, per_ms: float) -> ModeGains:
        """The gains of this combination of modes; modes change rarely, so they are kept."""
        key = modes.tobytes()
        gains = self._gains_cache.get(key)
        if gains is None:
            if len(self._gains_cache) > 64:
                self._gains_cache.clear()
            gains = ModeGains.of(modes, t, per_ms)
            self._gains_cache[key] = gains
        self._tick_gains = gains
        return gains

    @property
    def temperature(self) -> np.ndarray:
        """Rotor (row 0) and driver (row 1) temperatures per joint, °C."""
        return self.thermal.temperature

    def temperatures_changed(self) -> None:
        """The lab cooled a joint: the overheat check reads the new temperatures."""
        self.thermal.changed()

    def _sample(self, at_s: float, t: JointTables | None = None) -> None:
        q, qd = self._measure(t or self.tables)
        reported, external = np.empty(NUM_JOINTS), np.empty(NUM_JOINTS)
        report(self.applied_effort, self._report_scale, self.compensation, reported, external)
        self._pending = (at_s, q, qd, reported, external, self.thermal.snapshot)
