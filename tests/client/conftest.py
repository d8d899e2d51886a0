"""The client's tests share the root conftest's emulator (on a probed free address)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest


@pytest.fixture
def lone_emulator(emulator: Callable[..., Any]) -> Callable[..., Any]:
    """Kept for the arm tests: the root `emulator` fixture already probes a free address."""
    return emulator
