"""The controller's firmware as a pure state machine: configuration, modes, the 500 Hz loop.

Nothing here reads a clock or touches a socket. The I/O shell calls:

* `handle_tcp(request, now)` for each configuration request, and `handle_udp(request, now)`
  for each real-time datagram that reached the controller (returns the robot output);
* `tick(now)` once per control period: validate, compute the joint efforts of each mode,
  run the motor drives' cascade over the period while stepping the plant, sample outputs.

The vendor's behaviour it reproduces is in the project's fact sheet (modes, friction model,
limits, error states); where the vendor is silent the choice is documented at the code.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import astuple, dataclass, field, replace
from ipaddress import IPv4Address
from typing import Any, Protocol

import numpy as np

from protocol.description import ArmDescription
from protocol.wire import (
    ERROR_INFORMATION,
    ConfigurationAddress,
    ConfigurationReply,
    ErrorState,
    FirmwareVersion,
    GetConfigurationRequest,
    GetLogRequest,
    IPMethod,
    JointInput,
    JointOutput,
    LogReply,
    Mode,
    Model,
    RebootRequest,
    RobotInput,
    RobotOutput,
    SetConfigurationRequest,
    SetHomeRequest,
    StatusReply,
    TcpReply,
    TcpRequest,
    UpdateDefaultEepromRequest,
    encode_joint_outputs,
    encode_output_header,
)

from .plants import NUM_JOINTS, Plant

A = ConfigurationAddress
_IDLE, _POSITION, _VELOCITY, _EXTERNAL_EFFORT, _EFFORT = (int(m) for m in Mode)
GRIPPER = 6
AMBIENT_C = 30.0
OVERHEAT_C = 95.0
LOG_LINES = 64


class Dynamics(Protocol):
    """The firmware's belief about the arm: inverse dynamics at the measured state."""

    def inverse_dynamics(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray: ...


class UnitInertia:
    """The double integrator's dynamics: τ = q̈ (no gravity, no coupling)."""

    def inverse_dynamics(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        return np.array(qdd, dtype=float)


@dataclass
class Configuration:
    """Every value a driver can read or write, by address (1.11 numbering)."""

    factory_reset_flag: bool = False
    ip_method: IPMethod = IPMethod.MANUAL
    manual_ip: IPv4Address = IPv4Address("192.168.1.2")
    dns: IPv4Address = IPv4Address("8.8.8.8")
    gateway: IPv4Address = IPv4Address("192.168.1.1")
    subnet: IPv4Address = IPv4Address("255.255.255.0")
    description: ArmDescription | None = None
    modes: tuple[Mode, ...] = (Mode.IDLE,) * NUM_JOINTS

    @property
    def desc(self) -> ArmDescription:
        assert self.description is not None
        return self.description

    def get(self, address: ConfigurationAddress, error_state: ErrorState) -> Any:
        d = self.desc
        return {
            A.FACTORY_RESET_FLAG: lambda: self.factory_reset_flag,
            A.IP_METHOD: lambda: self.ip_method,
            A.MANUAL_IP: lambda: self.manual_ip,
            A.DNS: lambda: self.dns,
            A.GATEWAY: lambda: self.gateway,
            A.SUBNET: lambda: self.subnet,
            A.JOINT_CHARACTERISTICS: lambda: d.joint_characteristics,
            A.ERROR_STATE: lambda: error_state,
            A.MODES: lambda: self.modes,
            A.END_EFFECTOR: lambda: d.end_effector,
            A.JOINT_LIMITS: lambda: d.joint_limits,
            A.MOTOR_PARAMETERS: lambda: d.motor_parameters,
            A.LINKS: lambda: d.links,
            A.JOINTS: lambda: d.joints,
        }[address]()

    def set_value(self, address: ConfigurationAddress, value: Any) -> None:
        """Store a value (modes and error state are handled by the firmware)."""
        field_name = {
            A.JOINT_CHARACTERISTICS: "joint_characteristics",
            A.END_EFFECTOR: "end_effector",
            A.JOINT_LIMITS: "joint_limits",
            A.MOTOR_PARAMETERS: "motor_parameters",
            A.LINKS: "links",
            A.JOINTS: "joints",
        }.get(address)
        if field_name is not None:
            changes: dict[str, Any] = {
                field_name: tuple(value) if isinstance(value, list) else value
            }
            self.description = replace(self.desc, **changes)
        else:
            setattr(self, address.name.lower(), value)


PERSISTENT = (A.JOINT_CHARACTERISTICS, A.IP_METHOD, A.MANUAL_IP, A.DNS, A.GATEWAY, A.SUBNET)
"""What `update_default_eeprom` keeps across a reboot (the vendor's configuration table)."""
DESCRIPTION_ADDRESSES = (A.LINKS, A.JOINTS, A.END_EFFECTOR)


@dataclass
class Faults:
    """Injected hardware faults (the lab channel sets these)."""

    free_spin: set[int] = field(default_factory=set)
    stuck: set[int] = field(default_factory=set)
    encoder_noise_std: np.ndarray = field(default_factory=lambda: np.zeros(NUM_JOINTS))
    encoder_bias: np.ndarray = field(default_factory=lambda: np.zeros(NUM_JOINTS))
    heat_w: np.ndarray = field(default_factory=lambda: np.zeros(NUM_JOINTS))
    """Extra heating, in °C per second of rise towards which the rotor climbs."""


@dataclass
class TickStats:
    ticks: int = 0
    inputs: int = 0
    rejected_inputs: int = 0
    rejected_configurations: int = 0
    errors: int = 0


def _floats(value: Any) -> list[float]:
    """Every float inside a configuration value (dataclasses, tuples, numbers)."""
    if isinstance(value, float):
        return [value]
    if isinstance(value, tuple | list):
        return [x for item in value for x in _floats(item)]
    if hasattr(value, "__dataclass_fields__"):
        return _floats(astuple(value))
    return []


def invalid_value(address: ConfigurationAddress, value: Any) -> str:
    """Why a configuration value cannot be applied, or '' if it can."""
    floats = _floats(value)
    if any(not math.isfinite(x) for x in floats):
        return "non-finite value"
    if address == A.JOINT_LIMITS:
        for j, lim in enumerate(value):
            if lim.position_min > lim.position_max:
                return f"joint {j}: position_min above position_max"
            if (
                min(
                    lim.position_tolerance,
                    lim.velocity_max,
                    lim.velocity_tolerance,
                    lim.effort_max,
                    lim.effort_tolerance,
                )
                < 0
            ):
                return f"joint {j}: a negative velocity, effort or tolerance"
    if address == A.JOINT_CHARACTERISTICS:
        for j, c in enumerate(value):
            if not 0.2 <= c.effort_correction <= 5.0:  # the vendor's documented range
                return f"joint {j}: effort_correction {c.effort_correction} outside [0.2, 5]"
            if c.friction_transition_velocity <= 0:
                return f"joint {j}: friction_transition_velocity must be positive"
    if address in (A.LINKS, A.END_EFFECTOR):
        links = value if address == A.LINKS else (value.palm, value.finger_left, value.finger_right)
        if any(link.mass < 0 for link in links):
            return "a negative link mass"
    return ""


@dataclass(frozen=True)
class FirmwareSettings:
    rate_hz: float = 500.0
    drive_rate_hz: float = 1000.0
    """The motor drives close the cascade faster than the controller's loop (2 substeps)."""
    firmware: FirmwareVersion = FirmwareVersion(1, 11, 1)
    model: Model = Model.WXAI_V0
    watchdog_action: str = "hold"
    watchdog_timeout_s: float = 0.1

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def max_address(self) -> int:
        """1.9 and 1.10 stop at motor_parameters; 1.11 adds links and joints."""
        return (
            int(A.JOINTS)
            if (self.firmware.major, self.firmware.minor) >= (1, 11)
            else int(A.MOTOR_PARAMETERS)
        )


@dataclass(frozen=True)
class JointTables:
    """Limits, calibration and gains as per-joint arrays: what the loop reads every tick."""

    pmin: np.ndarray
    pmax: np.ndarray
    ptol: np.ndarray
    vmax: np.ndarray
    vtol: np.ndarray
    emax: np.ndarray
    etol: np.ndarray
    corr: np.ndarray
    vt: np.ndarray
    c0: np.ndarray
    c1: np.ndarray
    cv: np.ndarray
    offset: np.ndarray
    gains: np.ndarray
    """(mode, 8, joint): position kp, ki, kd, imax, then velocity kp, ki, kd, imax."""
    scale: np.ndarray
    """Motor units per joint unit: 1 for the arm, 1 / pitch_circle_radius for the gripper."""
    index: np.ndarray
    p_lo: np.ndarray
    p_hi: np.ndarray
    v_limit: np.ndarray
    e_limit: np.ndarray
    """The error bounds: limit ± tolerance."""
    inv_emax_sq: np.ndarray

    @classmethod
    def of(cls, d: ArmDescription) -> JointTables:
        lim = np.array([astuple(x) for x in d.joint_limits], dtype=float).T
        ch = np.array([astuple(x) for x in d.joint_characteristics], dtype=float).T
        gains = np.zeros((len(Mode), 8, NUM_JOINTS))
        for j, params in enumerate(d.motor_parameters):
            for mode in Mode:
                mp = params.for_mode(mode)
                gains[mode, :, j] = astuple(mp.position) + astuple(mp.velocity)
        scale = np.ones(NUM_JOINTS)
        if d.end_effector.pitch_circle_radius > 0:
            scale[GRIPPER] = 1.0 / d.end_effector.pitch_circle_radius
        pmin, pmax, ptol, vmax, vtol, emax, etol = lim
        return cls(
            *lim,
            *ch,
            gains,
            scale,
            np.arange(NUM_JOINTS),  # type: ignore[call-arg]
            pmin - ptol,
            pmax + ptol,
            vmax + vtol,
            emax + etol,
            1.0 / emax**2,
        )


@dataclass(frozen=True)
class ModeMasks:
    idle: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    external: np.ndarray
    raw: np.ndarray
    effort: np.ndarray
    """external_effort or effort: every gain is zeroed inside the envelope."""
    wall_position: np.ndarray
    """Modes whose position loop acts only outside the envelope (velocity and the effort modes)."""
    compensated: np.ndarray
    """Modes with model feed-forward (position, velocity, external_effort)."""
    gains: np.ndarray

    @classmethod
    def of(cls, modes: np.ndarray, t: JointTables) -> ModeMasks:
        idle, pos, vel = modes == _IDLE, modes == _POSITION, modes == _VELOCITY
        ext, raw = modes == _EXTERNAL_EFFORT, modes == _EFFORT
        return cls(
            idle,
            pos,
            vel,
            ext,
            raw,
            ext | raw,
            vel | ext | raw,
            pos | vel | ext,
            t.gains[modes, :, t.index].T.copy(),
        )


@dataclass(frozen=True)
class Plan:
    """What the drives hold for one tick."""

    target: np.ndarray
    v_ff: np.ndarray
    tau_ff: np.ndarray
    gains: np.ndarray
    effort_mode: np.ndarray


def friction_compensation(
    qd: np.ndarray,
    tau_id: np.ndarray,
    c0: np.ndarray,
    c1: np.ndarray,
    cv: np.ndarray,
    vt: np.ndarray,
) -> np.ndarray:
    """The vendor's friction model: f = c0 + c1·|τ_ID| + cv·|v|, smoothed below v_t."""
    f = c0 + c1 * np.abs(tau_id) + cv * np.abs(qd)
    return f * np.minimum(np.maximum(qd / np.maximum(vt, 1e-9), -1.0), 1.0)


class Firmware:
    """One iNerve controller. `plant` is the hardware it drives; `dynamics` its model of it."""

    def __init__(
        self,
        boot: ArmDescription,
        plant: Plant,
        dynamics_factory: Any,
        settings: FirmwareSettings | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.settings = settings or FirmwareSettings()
        self.boot = boot
        self.plant = plant
        self._dynamics_factory = dynamics_factory
        self.rng = rng or np.random.default_rng(0)
        self.true_correction = np.array([c.effort_correction for c in boot.joint_characteristics])
        self.eeprom: dict[ConfigurationAddress, Any] = {}
        self.faults = Faults()
        self.stats = TickStats()
        self.log: deque[str] = deque(maxlen=LOG_LINES)
        self._tables: JointTables | None = None
        self._mask_cache: dict[bytes, ModeMasks] = {}
        self._tables_for: ArmDescription | None = None
        self._boot(now=0.0)

    @property
    def tables(self) -> JointTables:
        """The configuration as arrays, rebuilt only when a configuration write replaced it."""
        desc = self.config.desc
        if self._tables is None or self._tables_for is not desc:
            self._tables = JointTables.of(desc)
            self._tables_for = desc
            self._mask_cache.clear()
        return self._tables

    # --- lifecycle ------------------------------------------------------------------------

    def _boot(self, now: float) -> None:
        self.config = Configuration(description=self.boot)
        for address, value in self.eeprom.items():
            self.config.set_value(address, value)
        self.dynamics: Dynamics = self._dynamics_factory(self.config.desc)
        rebuild = getattr(self.plant, "rebuild", None)
        if rebuild is not None and getattr(self.plant, "description", None) is not self.boot:
            rebuild(self.config.desc)  # a reboot restores the boot body too, not only its data
        self.error_state = ErrorState.NONE
        self.latched = [JointInput.idle() for _ in range(NUM_JOINTS)]
        self.output_id = 0
        self.clock_origin_s = now
        self.last_input_s = now
        self.temperature = np.full((2, NUM_JOINTS), AMBIENT_C)
        self._i_pos = np.zeros(NUM_JOINTS)
        self._i_vel = np.zeros(NUM_JOINTS)
        self.applied_effort = np.zeros(NUM_JOINTS)
        self.compensation = np.zeros(NUM_JOINTS)
        self._command = np.zeros((NUM_JOINTS, 3))
        self._sample(now)
        self._published = self._pending
        self._output_cache: RobotOutput | None = None
        self._joints_encoded: tuple[tuple[JointOutput, ...] | None, bytes] = (None, b"")

    def reset(self, now: float) -> None:
        """The lab's reset: power-cycle with the arm back at rest (EEPROM kept)."""
        self.plant.reset()
        self.faults = Faults()
        self.log.clear()
        self._boot(now)

    def handshake(self, now: float) -> None:
        """A new driver: the output id and the controller clock start again."""
        self.output_id = 0
        self.clock_origin_s = now
        self.last_input_s = now

    def connection_lost(self, now: float) -> None:
        """The vendor: the controller returns to idle when the driver's connection is lost."""
        self._set_modes((Mode.IDLE,) * NUM_JOINTS)
        self.record(f"driver connection lost at {self.clock_us(now) / 1e6:.3f} s; all joints idle")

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
        self._i_pos[:] = 0.0
        self._i_vel[:] = 0.0

    def clear_error(self) -> None:
        if self.error_state != ErrorState.NONE:
            self.record(f"error {self.error_state.name} cleared by the driver")
        self.error_state = ErrorState.NONE
        self.log.clear()
        self._set_modes((Mode.IDLE,) * NUM_JOINTS)

    def log_text(self) -> str:
        return "\n".join(self.log)

    # --- configuration channel ------------------------------------------------------------

    def handle_tcp(self, request: TcpRequest, now: float) -> TcpReply:
        if isinstance(request, GetConfigurationRequest):
            if request.address > self.settings.max_address:
                return self._bad_address(int(request.address))
            value = self.config.get(request.address, self.error_state)
            return ConfigurationReply(self.error_state, request.address, value)
        if isinstance(request, SetConfigurationRequest):
            if request.address > self.settings.max_address:
                return self._bad_address(int(request.address))
            self._set_configuration(request.address, request.value)
            return StatusReply(self.error_state)
        if isinstance(request, GetLogRequest):
            return LogReply(self.log_text())
        if isinstance(request, SetHomeRequest):
            self._set_home()
        elif isinstance(request, UpdateDefaultEepromRequest):
            self.eeprom = {a: self.config.get(a, self.error_state) for a in PERSISTENT}
            self.record("configuration written to EEPROM")
        elif isinstance(request, RebootRequest):
            self._reboot(now)
        return StatusReply(self.error_state)

    def _bad_address(self, address: int) -> StatusReply:
        self.raise_error(
            ErrorState.INVALID_CONFIGURATION_ADDRESS,
            f"Invalid configuration address {address} received",
        )
        return StatusReply(self.error_state)

    def bad_address(self, address: int) -> StatusReply:
        """For addresses the codec could not even name (beyond the enum)."""
        return self._bad_address(address)

    def _set_configuration(self, address: ConfigurationAddress, value: Any) -> None:
        if address == A.ERROR_STATE:
            self.clear_error()
        elif address == A.MODES:
            self._set_modes(tuple(value))
        else:
            problem = invalid_value(address, value)
            if problem:
                # The vendor driver validates most values itself; a raw client may not. A value
                # that would poison the loop (a NaN mass, a negative limit) is refused, logged,
                # and changes nothing.
                self.stats.rejected_configurations += 1
                self.record(f"configuration {address.name.lower()} refused: {problem}")
                return
            previous = self.config.description
            self.config.set_value(address, value)
            if address in DESCRIPTION_ADDRESSES:
                try:
                    self._description_changed()
                except Exception as exc:  # MuJoCo refuses the body: keep the arm as it was
                    self.config.description = previous
                    self._description_changed()
                    self.stats.rejected_configurations += 1
                    self.record(f"configuration {address.name.lower()} refused: {exc}")

    def _description_changed(self) -> None:
        self.dynamics = self._dynamics_factory(self.config.desc)
        rebuild = getattr(self.plant, "rebuild", None)
        if rebuild is not None:
            rebuild(self.config.desc)

    def _set_modes(self, modes: tuple[Mode, ...]) -> None:
        q, _ = self.measured()
        old = self.config.modes
        for j, mode in enumerate(modes):
            if mode == old[j]:
                continue  # the same mode again is a no-op (the command is kept)
            if mode == Mode.POSITION:
                self.latched[j] = JointInput.position_command(float(q[j]))
            elif mode == Mode.IDLE:
                self.latched[j] = JointInput.idle()
            else:  # since fw 1.9.4 velocity and both effort modes start from a zero command
                self.latched[j] = JointInput(mode)
            self._command[j] = self.latched[j].values
            self._i_pos[j] = self._i_vel[j] = 0.0
        self.config.modes = tuple(modes)

    def _set_home(self) -> None:
        """Home calibration: the arm's current pose becomes its zero (via the position offsets)."""
        d = self.config.desc
        chars = list(d.joint_characteristics)
        for j in range(NUM_JOINTS - 1):
            chars[j] = replace(chars[j], position_offset=float(self.plant.q[j]))
        self.config.set_value(A.JOINT_CHARACTERISTICS, tuple(chars))
        self.record("home set at the current pose")

    def _reboot(self, now: float) -> None:
        if self.config.factory_reset_flag:
            self.eeprom = {}
        self.record("reboot")
        self.plant.reset(self.plant.q.copy())
        self._boot(now)

    # --- real-time channel ----------------------------------------------------------------

    def clock_us(self, now: float) -> int:
        return max(0, round((now - self.clock_origin_s) * 1e6))

    def handle_udp(self, request: RobotInput | None, now: float) -> RobotOutput:
        """Validate and latch a robot input (None: output only); answer with the output."""
        self.last_input_s = now
        if request is not None:
            self.stats.inputs += 1
            self._latch(request)
        return self.reply(now)

    def reject_udp(self, state: ErrorState, message: str, now: float) -> RobotOutput:
        """A datagram the codec refused (bad command byte or mode): latch and still answer."""
        self.stats.rejected_inputs += 1
        self.raise_error(state, message)
        return self.reply(now)

    def reply(self, now: float) -> RobotOutput:
        self.output_id = (self.output_id + 1) & 0xFFFFFFFF
        return replace(self.output, error_state=self.error_state, output_id=self.output_id)

    def encode(self, output: RobotOutput) -> bytes:
        """The datagram of a reply; the joints' 168 bytes are packed once per sample."""
        if output.joints is not self._joints_encoded[0]:
            self._joints_encoded = (output.joints, encode_joint_outputs(output.joints))
        header = encode_output_header(output.error_state, output.output_id, output.timestamp_us)
        return header + self._joints_encoded[1]

    def _latch(self, request: RobotInput) -> None:
        if self.error_state != ErrorState.NONE:
            return  # every joint is idle until the driver clears the error
        if len(request.joints) != NUM_JOINTS:
            self.stats.rejected_inputs += 1
            return
        for j, joint in enumerate(request.joints):
            if joint.mode != self.config.modes[j]:
                self.stats.rejected_inputs += 1
                self.raise_error(
                    ErrorState.ROBOT_INPUT_MODE_MISMATCH,
                    f"Joint {j} robot input mode {joint.mode.name.lower()} does not match the "
                    f"configured mode {self.config.modes[j].name.lower()}",
                )
                return
            if not joint.is_finite:
                self.stats.rejected_inputs += 1
                self.raise_error(
                    ErrorState.ROBOT_INPUT_INFINITE,
                    f"Joint {j} robot input contains NaN or infinite values {joint.used_values}",
                )
                return
        self.latched = list(request.joints)
        self._command = np.array([j.values for j in request.joints], dtype=float)

    # --- the loop ------------------------------------------------------------------------

    def measured(self) -> tuple[np.ndarray, np.ndarray]:
        """What the encoders say, in kinematic coordinates (offset removed, faults applied)."""
        q = self.plant.q - self.tables.offset + self.faults.encoder_bias
        if self.faults.encoder_noise_std.any():
            q = q + self.rng.normal(0.0, 1.0, NUM_JOINTS) * self.faults.encoder_noise_std
        return q, self.plant.qd.copy()

    def effective_modes(self) -> tuple[Mode, ...]:
        """The modes the joints are really in: all idle while an error is latched."""
        if self.error_state != ErrorState.NONE:
            return (Mode.IDLE,) * NUM_JOINTS
        return self.config.modes

    def _mode_array(self) -> np.ndarray:
        return np.fromiter(self.effective_modes(), dtype=np.intp, count=NUM_JOINTS)

    def tick(self, now: float) -> None:
        """One control period starting at `now`; the sample it produces is due at now + period."""
        s = self.settings
        self.stats.ticks += 1
        self._watchdog(now)
        q, qd = self.measured()
        self._check_limits(q, qd, self._mode_array())
        plan = self._plan(q, qd, self._mode_array())
        substeps = max(1, round(s.drive_rate_hz / s.rate_hz))
        h = s.period_s / substeps
        effort_sum = np.zeros(NUM_JOINTS)
        stuck = sorted(self.faults.stuck)
        for k in range(substeps):
            qs, qds = (q, qd) if k == 0 else self.measured()
            effort = self._drive(plan, qs, qds, h)
            effort_sum += effort
            held = self.plant.q[stuck].copy() if stuck else None
            self.plant.step(effort, h)
            if held is not None:  # a seized joint does not move, whatever the torque
                self.plant.pin(stuck, held)
        self.applied_effort = effort_sum / substeps
        self._heat(s.period_s)
        self._sample(now + s.period_s)

    def publish(self, now: float) -> None:
        """Make the pending sample the current output once its time has come."""
        if self._pending_time_s <= now + 1e-9:
            self._published = self._pending
            self._output_cache = None

    @property
    def output(self) -> RobotOutput:
        """The published sample as a wire message (built once per sample, not per reply)."""
        if self._output_cache is None:
            at_s, q, qd, effort, external, temperature = self._published
            joints = tuple(
                JointOutput(
                    float(q[j]),
                    float(qd[j]),
                    float(effort[j]),
                    float(external[j]),
                    float(temperature[0, j]),
                    float(temperature[1, j]),
                )
                for j in range(NUM_JOINTS)
            )
            self._output_cache = RobotOutput(
                self.error_state, self.output_id, self.clock_us(at_s), joints
            )
        return self._output_cache

    def _watchdog(self, now: float) -> None:
        s = self.settings
        if s.watchdog_action == "hold" or now - self.last_input_s <= s.watchdog_timeout_s:
            return
        if s.watchdog_action == "idle" and any(m != Mode.IDLE for m in self.config.modes):
            self._set_modes((Mode.IDLE,) * NUM_JOINTS)
            self.record(f"no robot input for {s.watchdog_timeout_s * 1e3:.0f} ms; all joints idle")
        elif s.watchdog_action == "error":
            self.raise_error(
                ErrorState.JOINT_COMMAND_FAILED,
                f"No robot input for {s.watchdog_timeout_s * 1e3:.0f} ms (watchdog)",
            )

    def _check_limits(self, q: np.ndarray, qd: np.ndarray, modes: np.ndarray) -> None:
        t = self.tables
        lo, hi = t.p_lo, t.p_hi
        outside = (q <= lo) | (q >= hi) | (np.abs(qd) > t.v_limit)
        outside |= np.abs(self.applied_effort) > t.e_limit
        outside &= modes != _IDLE  # fw 1.8.1: limit checks are skipped in idle
        if outside.any():
            position = (q <= lo) | (q >= hi)
            velocity = np.abs(qd) > t.v_limit
            j = int(np.flatnonzero(outside)[0])
            if position[j]:
                message = (
                    f"Joint {j} position limit exceeded: expected in range "
                    f"[{lo[j]:f}, {hi[j]:f}], motor reported {q[j]:f}"
                )
            elif velocity[j]:
                bound = t.vmax[j] + t.vtol[j]
                message = (
                    f"Joint {j} velocity limit exceeded: expected in range "
                    f"[{-bound:f}, {bound:f}], motor reported {qd[j]:f}"
                )
            else:
                message = (
                    f"Joint {j} effort limit exceeded: motor reported {self.applied_effort[j]:f}"
                )
            self.raise_error(ErrorState.JOINT_LIMIT_EXCEEDED, message)
            return
        if self.temperature.max() > OVERHEAT_C:
            j = int(np.flatnonzero(self.temperature.max(axis=0) > OVERHEAT_C)[0])
            self.raise_error(
                ErrorState.JOINT_OVERHEATED,
                f"Joint {j} overheated: rotor {self.temperature[0, j]:.1f} C, "
                f"driver {self.temperature[1, j]:.1f} C (limit {OVERHEAT_C:.0f} C)",
            )
        if self.faults.free_spin:
            j = min(self.faults.free_spin)
            self.raise_error(
                ErrorState.JOINT_DISABLED_UNEXPECTEDLY, f"Joint {j} disabled unexpectedly"
            )

    def _plan(self, q: np.ndarray, qd: np.ndarray, modes: np.ndarray) -> Plan:
        """Per-mode targets, feed-forward and active gains for the drives (one per tick).

        position: target = clipped command, v_ff and a_ff from the command, model feed-forward.
        velocity: target = measured (clamped), v_ff = command, a_ff, model feed-forward; the
        position loop acts only outside the envelope (limits, velocity_max): a soft wall.
        external_effort: command + model compensation; effort: the raw command; both with
        every gain zeroed inside the envelope. idle: the idle gains hold the measured pose.
        """
        t = self.tables
        cmd = self._command
        m = self._masks(modes)
        is_pos, is_vel = m.position, m.velocity
        inside = (t.pmin < q) & (q < t.pmax) & (np.abs(qd) < t.vmax)
        clamped = np.minimum(np.maximum(q, t.pmin), t.pmax)
        target = np.where(is_pos, np.minimum(np.maximum(cmd[:, 0], t.pmin), t.pmax), clamped)
        target = np.where(m.idle, q, target)
        v_cmd = np.where(is_pos, cmd[:, 1], np.where(is_vel, cmd[:, 0], 0.0))
        v_ff = np.minimum(np.maximum(v_cmd, -t.vmax), t.vmax)
        a_ff = np.where(is_pos, cmd[:, 2], np.where(is_vel, cmd[:, 1], 0.0))
        effort_cmd = np.minimum(np.maximum(cmd[:, 0], -t.emax), t.emax)
        tau_id = self.dynamics.inverse_dynamics(q, qd, a_ff)
        comp = tau_id + friction_compensation(qd, tau_id, t.c0, t.c1, t.cv, t.vt)
        self.compensation = comp
        tau_ff = t.corr * (comp * m.compensated + effort_cmd * m.effort)
        gains = m.gains.copy()
        gains[0:4] *= ~(m.wall_position & inside)
        gains[4:8] *= ~(m.effort & inside)
        return Plan(target, v_ff, tau_ff, gains, m.effort)

    def _masks(self, modes: np.ndarray) -> ModeMasks:
        """Per-mode masks and gains; modes change rarely, so they are kept per combination."""
        key = modes.tobytes()
        masks = self._mask_cache.get(key)
        if masks is None:
            if len(self._mask_cache) > 64:
                self._mask_cache.clear()
            masks = ModeMasks.of(modes, self.tables)
            self._mask_cache[key] = masks
        return masks

    def _drive(self, p: Plan, q: np.ndarray, qd: np.ndarray, h: float) -> np.ndarray:
        """The motor drives' cascade, in motor units: position P(I) → velocity PI → effort.

        The drive integrates `ki × error` once per millisecond (the gains' units are not
        published; this keeps the idle hold and the vendor's imax figures plausible). The
        gripper's drive works on the pinion angle, θ = x / pitch_circle_radius.
        """
        t, g = self.tables, p.gains
        s = t.scale
        per_ms = h * 1e3
        e_pos = s * (p.target - q)
        self._i_pos = np.minimum(np.maximum(self._i_pos + g[1] * e_pos * per_ms, -g[3]), g[3])
        vmax = s * t.vmax
        v_target = g[0] * e_pos + self._i_pos + s * p.v_ff
        # In the effort modes an overspeeding joint is braked to its velocity limit.
        v_target = np.where(p.effort_mode & (np.abs(qd) >= t.vmax), s * qd, v_target)
        v_target = np.minimum(np.maximum(v_target, -vmax), vmax)
        e_vel = v_target - s * qd
        self._i_vel = np.minimum(np.maximum(self._i_vel + g[5] * e_vel * per_ms, -g[7]), g[7])
        motor = g[4] * e_vel + self._i_vel + p.tau_ff / s
        effort = np.minimum(np.maximum(motor * s / self.true_correction, -t.emax), t.emax)
        for j in self.faults.free_spin:
            effort[j] = 0.0
        return effort

    def _heat(self, dt: float) -> None:
        """First-order rotor and driver temperatures, rising with the square of effort."""
        rise = 60.0 * self.applied_effort**2 * self.tables.inv_emax_sq + 120.0 * self.faults.heat_w
        temperature = self.temperature  # rotor row 0 (2 min time constant), driver row 1 (5 min)
        temperature[0] += (AMBIENT_C + rise - temperature[0]) * min(1.0, dt / 120.0)
        temperature[1] += (AMBIENT_C + 0.5 * rise - temperature[1]) * min(1.0, dt / 300.0)

    def _sample(self, at_s: float) -> None:
        q, qd = self.measured()
        reported = self.applied_effort * self.true_correction / self.tables.corr
        self._pending = (
            at_s,
            q,
            qd,
            reported,
            reported - self.compensation,
            self.temperature.copy(),
        )
        self._pending_time_s = at_s

    def error_information(self) -> str:
        return ERROR_INFORMATION[self.error_state]
