"""In-network half of the compose suite: runs in the `test` container (INERVE_COMPOSE_NETWORK=1).

The service names come from the environment the `test` service sets: EMULATOR_HOST (the
lesson's arm, virtual clock), WXAI_HOST (the MuJoCo arm, realtime clock), INERVE_LAB_TOKEN.
"""

from __future__ import annotations

import os
import socket

import pytest


@pytest.fixture
def emulator_host() -> str:
    return os.environ["EMULATOR_HOST"]


@pytest.fixture
def wxai_ip() -> str:
    """The vendor driver takes an address, not a name."""
    return socket.gethostbyname(os.environ["WXAI_HOST"])


@pytest.fixture
def lab_token() -> str:
    return os.environ["INERVE_LAB_TOKEN"]
