"""Enumerations of the iNerve wire protocol (trossen_arm 1.9–1.11), numbered as on the wire."""

from __future__ import annotations

from enum import IntEnum

TCP_PORT = 50001
"""Configuration channel: handshake, configuration, log, reboot."""
UDP_PORT = 50000
"""Real-time channel: one robot output answers each robot input."""


class TcpCommand(IntEnum):
    HANDSHAKE = 0
    SET_HOME = 1
    SET_CONFIGURATION = 2
    GET_CONFIGURATION = 3
    GET_LOG = 4
    UPDATE_DEFAULT_EEPROM = 5
    REBOOT = 6


class UdpCommand(IntEnum):
    SET_ROBOT_INPUT = 0
    GET_ROBOT_OUTPUT = 1


class Mode(IntEnum):
    IDLE = 0
    POSITION = 1
    VELOCITY = 2
    EXTERNAL_EFFORT = 3
    EFFORT = 4


class Model(IntEnum):
    WXAI_V0 = 0
    VXAI_V0_RIGHT = 1
    VXAI_V0_LEFT = 2


class IPMethod(IntEnum):
    MANUAL = 0
    DHCP = 1


class ConfigurationAddress(IntEnum):
    """Numbering of firmware 1.11; 1.9 and 1.10 stop at MOTOR_PARAMETERS."""

    FACTORY_RESET_FLAG = 0
    IP_METHOD = 1
    MANUAL_IP = 2
    DNS = 3
    GATEWAY = 4
    SUBNET = 5
    JOINT_CHARACTERISTICS = 6
    ERROR_STATE = 7
    MODES = 8
    END_EFFECTOR = 9
    JOINT_LIMITS = 10
    MOTOR_PARAMETERS = 11
    LINKS = 12
    JOINTS = 13


class ErrorState(IntEnum):
    NONE = 0
    ETHERNET_INIT_FAILED = 1
    CAN_INIT_FAILED = 2
    JOINT_COMMAND_FAILED = 3
    JOINT_FEEDBACK_FAILED = 4
    JOINT_CLEAR_ERROR_FAILED = 5
    JOINT_ENABLE_FAILED = 6
    JOINT_DISABLE_FAILED = 7
    JOINT_SET_HOME_FAILED = 8
    JOINT_DISABLED_UNEXPECTEDLY = 9
    JOINT_OVERHEATED = 10
    INVALID_MODE = 11
    INVALID_ROBOT_COMMAND = 12
    INVALID_CONFIGURATION_ADDRESS = 13
    ROBOT_INPUT_MODE_MISMATCH = 14
    JOINT_LIMIT_EXCEEDED = 15
    ROBOT_INPUT_INFINITE = 16


ERROR_INFORMATION: dict[ErrorState, str] = {
    ErrorState.NONE: "No error",
    ErrorState.ETHERNET_INIT_FAILED: "Controller's Ethernet manager failed to initialize",
    ErrorState.CAN_INIT_FAILED: "Controller's CAN interface failed to initialize",
    ErrorState.JOINT_COMMAND_FAILED: "Controller's CAN interface failed to send a message",
    ErrorState.JOINT_FEEDBACK_FAILED: "Controller's CAN interface failed to receive a message",
    ErrorState.JOINT_CLEAR_ERROR_FAILED: "Joint clear error command failed",
    ErrorState.JOINT_ENABLE_FAILED: "Joint enable command failed",
    ErrorState.JOINT_DISABLE_FAILED: "Joint disable command failed",
    ErrorState.JOINT_SET_HOME_FAILED: "Joint home calibration command failed",
    ErrorState.JOINT_DISABLED_UNEXPECTEDLY: "Joint disabled unexpectedly",
    ErrorState.JOINT_OVERHEATED: "Joint overheated",
    ErrorState.INVALID_MODE: "Invalid mode command received",
    ErrorState.INVALID_ROBOT_COMMAND: "Invalid robot command indicator received",
    ErrorState.INVALID_CONFIGURATION_ADDRESS: "Invalid configuration address",
    ErrorState.ROBOT_INPUT_MODE_MISMATCH: (
        "Robot input with modes different than configured modes received"
    ),
    ErrorState.JOINT_LIMIT_EXCEEDED: "Joint limit exceeded",
    ErrorState.ROBOT_INPUT_INFINITE: "Robot input with infinite values received",
}
"""The vendor's one-line description of each error state (trossen_arm ERROR_INFORMATION)."""
