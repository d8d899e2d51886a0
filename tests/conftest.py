"""Shared fixtures: an in-process emulator daemon on its own loopback address."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from harness.inprocess import daemon


@pytest.fixture
def emulator() -> Callable[..., object]:
    """`async with emulator("--plant", "double-integrator", "--clock", "virtual") as daemon:`"""
    return daemon
