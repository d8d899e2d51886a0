"""The controller's configuration store: every value a driver reads or writes, by address.

What the vendor documents of each address (1.11 numbering), what survives a reboot, and which
values the firmware refuses because they would poison its loop. Pure data: no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass, replace
from ipaddress import IPv4Address
from typing import Any

from protocol.description import ArmDescription
from protocol.wire import ConfigurationAddress, ErrorState, FirmwareVersion, IPMethod, Mode, Model

NUM_JOINTS = 7
A = ConfigurationAddress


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


NETWORK = (A.IP_METHOD, A.MANUAL_IP, A.DNS, A.GATEWAY, A.SUBNET)
"""Written straight to the EEPROM and applied at the next boot (the vendor's configuration
table; its `set_manual_ip` demo reboots without `update_default_eeprom` and expects the new
address)."""
PERSISTENT = (A.JOINT_CHARACTERISTICS, *NETWORK)
"""What `update_default_eeprom` keeps across a reboot (the vendor's configuration table)."""
DESCRIPTION_ADDRESSES = (A.LINKS, A.JOINTS, A.END_EFFECTOR)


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
