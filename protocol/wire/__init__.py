"""Byte-exact codecs of the iNerve controller's wire protocol (trossen_arm 1.9–1.11).

Sans-IO: these functions take and return bytes; no sockets, no clocks.
"""

from .config import (
    NUM_JOINTS,
    PID,
    EndEffector,
    Joint,
    JointCharacteristic,
    JointLimit,
    JointMotorParameters,
    Link,
    MotorParameter,
    decode_configuration,
    encode_configuration,
    joint_frame_count,
    link_count,
)
from .enums import (
    ERROR_INFORMATION,
    TCP_PORT,
    UDP_PORT,
    ConfigurationAddress,
    ErrorState,
    IPMethod,
    Mode,
    Model,
    TcpCommand,
    UdpCommand,
)
from .realtime import (
    JointInput,
    JointOutput,
    OutputRequest,
    RobotInput,
    RobotOutput,
    UdpRequest,
    UnknownMode,
    UnknownUdpCommand,
    decode_robot_output,
    decode_udp_request,
    encode_joint_outputs,
    encode_output_header,
    encode_robot_output,
    encode_udp_request,
    robot_input_size,
    robot_output_size,
)
from .tcp import (
    MAX_FRAME,
    ConfigurationReply,
    FirmwareVersion,
    FrameDecoder,
    FrameTooLarge,
    GetConfigurationRequest,
    GetLogRequest,
    HandshakeReply,
    HandshakeRequest,
    LogReply,
    RebootRequest,
    SetConfigurationRequest,
    SetHomeRequest,
    StatusReply,
    TcpReply,
    TcpRequest,
    UnknownConfigurationAddress,
    UpdateDefaultEepromRequest,
    decode_tcp_reply,
    decode_tcp_request,
    encode_tcp_reply,
    encode_tcp_request,
    frame,
)

__all__ = [name for name in dir() if not name.startswith("_")]
