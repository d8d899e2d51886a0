"""The emulator's asyncio shell: sockets, the timer and the lab server around `core.Station`."""

from .daemon import Daemon
