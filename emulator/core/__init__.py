"""The emulator's sans-IO core: every arm of a daemon as one `Station`, driven by bytes and
`now`. Nothing here owns a socket, reads a clock or logs; `emulator.io` is the shell."""

from .events import AddressChanged, CloseConnection, EndpointChanged, Event, Log
from .station import Station
