"""The one exception family `protocol` raises.

Decoders only ever raise a `ProtocolError` subclass, so a server can catch that one class,
count the bad input and keep serving. Each message names the field and the bytes seen.
"""

from __future__ import annotations


def _show(data: bytes, limit: int = 32) -> str:
    """Hex of at most `limit` bytes, so a message stays readable for a 64 KiB frame."""
    head = data[:limit].hex(" ")
    return head + (f" … (+{len(data) - limit} bytes)" if len(data) > limit else "")


class ProtocolError(ValueError):
    """Input that does not follow the wire or lab protocol."""


class WrongLength(ProtocolError):
    """A message or field whose size is not the one the protocol fixes."""

    def __init__(self, field: str, expected: int | str, data: bytes) -> None:
        super().__init__(f"{field}: expected {expected} bytes, got {len(data)}: [{_show(data)}]")
        self.field = field
        self.expected = expected
        self.length = len(data)


class UnknownValue(ProtocolError):
    """An enumerated byte (command, mode, address, …) outside the known set."""

    def __init__(self, field: str, value: int, data: bytes) -> None:
        super().__init__(f"{field}: unknown value {value} in [{_show(data)}]")
        self.field = field
        self.value = value


class InvalidField(ProtocolError):
    """A well-sized field whose content is not allowed (a bad type in a lab request, …)."""
