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

from collections import deque
from dataclasses import dataclass, field, replace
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
)

from .plants import NUM_JOINTS, Plant

A = ConfigurationAddress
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
    errors: int = 0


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
    vt = np.maximum(vt, 1e-9)
    return np.where(qd > vt, f, np.where(qd < -vt, -f, f * qd / vt))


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
        self._boot(now=0.0)

    # --- lifecycle ------------------------------------------------------------------------

    def _boot(self, now: float) -> None:
        self.config = Configuration(description=self.boot)
        for address, value in self.eeprom.items():
            self.config.set_value(address, value)
        self.dynamics: Dynamics = self._dynamics_factory(self.config.desc)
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
        self._sample(now)
        self.output = self._pending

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
            self.config.set_value(address, value)
            if address in DESCRIPTION_ADDRESSES:
                self._description_changed()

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

    # --- the loop ------------------------------------------------------------------------

    def measured(self) -> tuple[np.ndarray, np.ndarray]:
        """What the encoders say, in kinematic coordinates (offset removed, faults applied)."""
        offsets = np.array([c.position_offset for c in self.config.desc.joint_characteristics])
        q = self.plant.q - offsets + self.faults.encoder_bias
        if self.faults.encoder_noise_std.any():
            q = q + self.rng.normal(0.0, 1.0, NUM_JOINTS) * self.faults.encoder_noise_std
        return q, self.plant.qd.copy()

    def effective_modes(self) -> tuple[Mode, ...]:
        if self.error_state != ErrorState.NONE:
            return (Mode.IDLE,) * NUM_JOINTS
        return self.config.modes

    def tick(self, now: float) -> None:
        """One control period starting at `now`; the sample it produces is due at now + period."""
        s = self.settings
        self.stats.ticks += 1
        self._watchdog(now)
        q, qd = self.measured()
        modes = self.effective_modes()
        self._check_limits(q, qd, modes)
        modes = self.effective_modes()
        plan = self._plan(q, qd, modes)
        substeps = max(1, round(s.drive_rate_hz / s.rate_hz))
        h = s.period_s / substeps
        effort_sum = np.zeros(NUM_JOINTS)
        for _ in range(substeps):
            qs, qds = (q, qd) if _ == 0 else self.measured()
            effort = self._drive(plan, qs, qds, h)
            effort_sum += effort
            self.plant.step(effort, h)
            for j in self.faults.stuck:
                self.plant.q[j] -= self.plant.qd[j] * h
                self.plant.qd[j] = 0.0
        self.applied_effort = effort_sum / substeps
        self._heat(s.period_s)
        self._sample(now + s.period_s)

    def publish(self, now: float) -> None:
        """Make the pending sample the current output once its time has come."""
        if self._pending_time_s <= now + 1e-9:
            self.output = self._pending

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

    def _check_limits(self, q: np.ndarray, qd: np.ndarray, modes: tuple[Mode, ...]) -> None:
        limits = self.config.desc.joint_limits
        for j, lim in enumerate(limits):
            if modes[j] == Mode.IDLE:
                continue  # fw 1.8.1: limit checks are skipped in idle
            if (
                not lim.position_min - lim.position_tolerance
                < q[j]
                < lim.position_max + lim.position_tolerance
            ):
                self.raise_error(
                    ErrorState.JOINT_LIMIT_EXCEEDED,
                    f"Joint {j} position limit exceeded: expected in range "
                    f"[{lim.position_min - lim.position_tolerance:f}, "
                    f"{lim.position_max + lim.position_tolerance:f}], motor reported {q[j]:f}",
                )
            elif abs(qd[j]) > lim.velocity_max + lim.velocity_tolerance:
                self.raise_error(
                    ErrorState.JOINT_LIMIT_EXCEEDED,
                    f"Joint {j} velocity limit exceeded: expected in range "
                    f"[{-lim.velocity_max - lim.velocity_tolerance:f}, "
                    f"{lim.velocity_max + lim.velocity_tolerance:f}], motor reported {qd[j]:f}",
                )
            elif abs(self.applied_effort[j]) > lim.effort_max + lim.effort_tolerance:
                self.raise_error(
                    ErrorState.JOINT_LIMIT_EXCEEDED,
                    f"Joint {j} effort limit exceeded: motor reported {self.applied_effort[j]:f}",
                )
            if self.error_state != ErrorState.NONE:
                return
        hot = np.flatnonzero(self.temperature.max(axis=0) > OVERHEAT_C)
        if hot.size:
            j = int(hot[0])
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

    def _plan(
        self, q: np.ndarray, qd: np.ndarray, modes: tuple[Mode, ...]
    ) -> dict[str, np.ndarray]:
        """Per-mode targets, feed-forward and active gains for the drives (one per tick)."""
        d = self.config.desc
        n = NUM_JOINTS
        target = q.copy()
        v_ff = np.zeros(n)
        a_ff = np.zeros(n)
        ext = np.zeros(n)
        raw = np.zeros(n)
        use_comp = np.zeros(n, dtype=bool)
        gains = np.zeros((8, n))  # pos kp, ki, kd, imax, vel kp, ki, kd, imax
        pos_on = np.ones(n, dtype=bool)
        vel_on = np.ones(n, dtype=bool)
        for j in range(n):
            lim, cmd, mode = d.joint_limits[j], self.latched[j], modes[j]
            mp = d.motor_parameters[j].for_mode(mode)
            gains[:, j] = (
                mp.position.kp,
                mp.position.ki,
                mp.position.kd,
                mp.position.imax,
                mp.velocity.kp,
                mp.velocity.ki,
                mp.velocity.kd,
                mp.velocity.imax,
            )
            inside = lim.position_min < q[j] < lim.position_max and abs(qd[j]) < lim.velocity_max
            clamped = min(max(q[j], lim.position_min), lim.position_max)
            if mode == Mode.POSITION:
                target[j] = min(max(cmd.position, lim.position_min), lim.position_max)
                v_ff[j] = np.clip(cmd.feedforward_velocity, -lim.velocity_max, lim.velocity_max)
                a_ff[j] = cmd.feedforward_acceleration
                use_comp[j] = True
            elif mode == Mode.VELOCITY:
                target[j] = clamped
                v_ff[j] = np.clip(cmd.velocity, -lim.velocity_max, lim.velocity_max)
                a_ff[j] = cmd.feedforward_acceleration
                use_comp[j] = True
                pos_on[j] = not inside
            elif mode in (Mode.EXTERNAL_EFFORT, Mode.EFFORT):
                target[j] = clamped
                effort = float(np.clip(cmd.effort, -lim.effort_max, lim.effort_max))
                if mode == Mode.EXTERNAL_EFFORT:
                    ext[j] = effort
                    use_comp[j] = True
                else:
                    raw[j] = effort
                pos_on[j] = vel_on[j] = not inside
        tau_id = self.dynamics.inverse_dynamics(q, qd, a_ff)
        chars = d.joint_characteristics
        comp = tau_id + friction_compensation(
            qd,
            tau_id,
            np.array([c.friction_constant_term for c in chars]),
            np.array([c.friction_coulomb_coef for c in chars]),
            np.array([c.friction_viscous_coef for c in chars]),
            np.array([c.friction_transition_velocity for c in chars]),
        )
        self.compensation = comp
        corr = np.array([c.effort_correction for c in chars])
        tau_ff = corr * (np.where(use_comp, comp, 0.0) + ext + raw)
        gains[0:4] *= pos_on
        gains[4:8] *= vel_on
        scale = np.ones(n)
        if d.end_effector.pitch_circle_radius > 0:
            scale[GRIPPER] = 1.0 / d.end_effector.pitch_circle_radius
        return {
            "target": target,
            "v_ff": v_ff,
            "tau_ff": tau_ff,
            "gains": gains,
            "corr": corr,
            "scale": scale,
            "vmax": np.array([lim.velocity_max for lim in d.joint_limits]),
            "emax": np.array([lim.effort_max for lim in d.joint_limits]),
            "overspeed": np.array(
                [modes[j] in (Mode.EXTERNAL_EFFORT, Mode.EFFORT) for j in range(n)]
            ),
        }

    def _drive(
        self, p: dict[str, np.ndarray], q: np.ndarray, qd: np.ndarray, h: float
    ) -> np.ndarray:
        """The motor drives' cascade, in motor units: position P(I) → velocity PI → effort.

        The drive integrates `ki × error` once per millisecond (the gains' units are not
        published; this keeps the idle hold and the vendor's imax figures plausible). The
        gripper's drive works on the pinion angle, θ = x / pitch_circle_radius.
        """
        g, s = p["gains"], p["scale"]
        per_ms = h * 1e3
        e_pos = s * (p["target"] - q)
        self._i_pos = np.clip(self._i_pos + g[1] * e_pos * per_ms, -g[3], g[3])
        vmax = s * p["vmax"]
        v_target = np.clip(g[0] * e_pos + self._i_pos + s * p["v_ff"], -vmax, vmax)
        v_target = np.where(
            p["overspeed"] & (np.abs(qd) >= p["vmax"]), np.clip(s * qd, -vmax, vmax), v_target
        )
        e_vel = v_target - s * qd
        self._i_vel = np.clip(self._i_vel + g[5] * e_vel * per_ms, -g[7], g[7])
        motor = g[4] * e_vel + self._i_vel + p["tau_ff"] / s
        effort = np.clip(motor * s / self.true_correction, -p["emax"], p["emax"])
        for j in self.faults.free_spin:
            effort[j] = 0.0
        return effort

    def _heat(self, dt: float) -> None:
        """First-order rotor and driver temperatures, rising with the square of effort."""
        emax = np.array([lim.effort_max for lim in self.config.desc.joint_limits])
        load = (self.applied_effort / emax) ** 2
        rotor_target = AMBIENT_C + 60.0 * load + self.faults.heat_w * 120.0
        driver_target = AMBIENT_C + 30.0 * load + self.faults.heat_w * 60.0
        self.temperature[0] += (rotor_target - self.temperature[0]) * min(1.0, dt / 120.0)
        self.temperature[1] += (driver_target - self.temperature[1]) * min(1.0, dt / 300.0)

    def _sample(self, at_s: float) -> None:
        q, qd = self.measured()
        corr = np.array([c.effort_correction for c in self.config.desc.joint_characteristics])
        reported = self.applied_effort * self.true_correction / corr
        external = reported - self.compensation
        joints = tuple(
            JointOutput(
                float(q[j]),
                float(qd[j]),
                float(reported[j]),
                float(external[j]),
                float(self.temperature[0, j]),
                float(self.temperature[1, j]),
            )
            for j in range(NUM_JOINTS)
        )
        self._pending = RobotOutput(self.error_state, self.output_id, self.clock_us(at_s), joints)
        self._pending_time_s = at_s

    def error_information(self) -> str:
        return ERROR_INFORMATION[self.error_state]
