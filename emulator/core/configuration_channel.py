"""The firmware's configuration channel: what it does with each decoded TCP request.

Beside the real-time loop (`firmware`) because the two share nothing but the firmware's state:
a request reads or writes the configuration store (`configuration`), the EEPROM, the log and
the modes, and may rebuild the arm's body or reboot it. Every request gets an answer; a value
that would poison the loop is refused and logged, and changes nothing.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING, Any

from protocol.wire import (
    ConfigurationAddress,
    ConfigurationReply,
    ErrorState,
    GetConfigurationRequest,
    GetLogRequest,
    LogReply,
    RebootRequest,
    SetConfigurationRequest,
    SetHomeRequest,
    StatusReply,
    TcpReply,
    TcpRequest,
    UpdateDefaultEepromRequest,
)

from .configuration import DESCRIPTION_ADDRESSES, NETWORK, PERSISTENT, invalid_value
from .plants import NUM_JOINTS

if TYPE_CHECKING:
    from .firmware import Firmware

A = ConfigurationAddress


def handle_tcp(fw: Firmware, request: TcpRequest, now: float) -> TcpReply:
    """The reply to one configuration request (the handshake is the caller's: it names the
    real-time endpoint, which is the arm's business, not the firmware's)."""
    max_address = fw.settings.max_address
    if isinstance(request, GetConfigurationRequest):
        if request.address > max_address:
            return bad_address(fw, int(request.address))
        value = fw.config.get(request.address, fw.error_state)
        return ConfigurationReply(fw.error_state, request.address, value)
    if isinstance(request, SetConfigurationRequest):
        if request.address > max_address:
            return bad_address(fw, int(request.address))
        _set_configuration(fw, request.address, request.value)
        return StatusReply(fw.error_state)
    if isinstance(request, GetLogRequest):
        return LogReply(fw.log_text())
    if isinstance(request, SetHomeRequest):
        _set_home(fw)
    elif isinstance(request, UpdateDefaultEepromRequest):
        fw.eeprom = {a: fw.config.get(a, fw.error_state) for a in PERSISTENT}
        fw.record("configuration written to EEPROM")
    elif isinstance(request, RebootRequest):
        fw.reboot(now)
    return StatusReply(fw.error_state)


def bad_address(fw: Firmware, address: int) -> StatusReply:
    """An address this firmware line does not have (or the codec could not even name)."""
    fw.raise_error(
        ErrorState.INVALID_CONFIGURATION_ADDRESS,
        f"Invalid configuration address {address} received",
    )
    return StatusReply(fw.error_state)


def _set_configuration(fw: Firmware, address: ConfigurationAddress, value: Any) -> None:
    if address == A.ERROR_STATE:
        fw.clear_error()
        return
    if address == A.MODES:
        fw.set_modes(tuple(value))
        return
    problem = invalid_value(address, value)
    if problem:
        # The vendor driver validates most values itself; a raw client may not. A value that
        # would poison the loop (a NaN mass, a negative limit) is refused, logged, and changes
        # nothing.
        fw.stats.rejected_configurations += 1
        fw.record(f"configuration {address.name.lower()} refused: {problem}")
        return
    previous = fw.config.description
    fw.config.set_value(address, value)
    if address in NETWORK:
        fw.eeprom[address] = value  # applied at the next boot
    if address in DESCRIPTION_ADDRESSES and fw.config.description != previous:
        # Every driver's configure() writes the end effector; rebuilding two MuJoCo models for
        # the same body cost milliseconds of the loop and, over thousands of sessions,
        # fragmented the heap (resident memory crept by ~2 MiB per 1000).
        try:
            fw.body_changed()
        except Exception as exc:  # MuJoCo refuses the body: keep the arm as it was
            fw.config.description = previous
            fw.body_changed()
            fw.stats.rejected_configurations += 1
            fw.record(f"configuration {address.name.lower()} refused: {exc}")


def _set_home(fw: Firmware) -> None:
    """Home calibration: the arm's current pose becomes its zero (via the position offsets)."""
    chars = list(fw.config.desc.joint_characteristics)
    for j in range(NUM_JOINTS - 1):
        chars[j] = replace(chars[j], position_offset=float(fw.plant.q[j]))
    fw.config.set_value(A.JOINT_CHARACTERISTICS, tuple(chars))
    fw.record("home set at the current pose")
