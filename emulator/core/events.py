"""What the core tells its shell, in the order it happened (`Station.next_event()`).

The core never logs, never touches a socket and never calls back into the shell: it queues
these and the shell acts on them after each call (log a line, connect the driver's own UDP
socket, close a TCP connection, move an arm to a new address).
"""

from __future__ import annotations

from dataclasses import dataclass

Address = tuple[str, int]


@dataclass(frozen=True, slots=True)
class Log:
    """A line for the daemon's log; the shell rate-limits per (arm, event)."""

    level: int
    event: str
    message: str
    arm: str = ""


@dataclass(frozen=True, slots=True)
class EndpointChanged:
    """A handshake named the driver's real-time endpoint (None: the driver left)."""

    arm: int
    endpoint: Address | None


@dataclass(frozen=True, slots=True)
class CloseConnection:
    """Close this TCP connection once what is queued for it has been written."""

    conn: int
    reason: str


@dataclass(frozen=True, slots=True)
class AddressChanged:
    """A reboot brought the arm up on a new address (its manual IP): serve it there."""

    arm: int
    old: str
    new: str


Event = Log | EndpointChanged | CloseConnection | AddressChanged
