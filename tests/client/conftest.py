"""The arm experiments' tests share one setup: the wxai plant in virtual time, a lab session."""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable
from contextlib import AbstractAsyncContextManager, asynccontextmanager
from typing import Any

import pytest

from client.experiments.arm import ArmLab


@pytest.fixture
def wxai_lab(emulator: Callable[..., Any]) -> Callable[[], AbstractAsyncContextManager[ArmLab]]:
    """`async with wxai_lab() as lab`: an `ArmLab` on a fresh wxai emulator (0.2 kg payload,
    virtual clock), closed with it."""

    @asynccontextmanager
    async def open_lab() -> AsyncIterator[ArmLab]:
        flags = ("--plant", "wxai", "--clock", "virtual", "--payload-kg", "0.2")
        async with emulator(*flags) as daemon:
            lab_host, lab_port = daemon.lab_address
            lab = await ArmLab.open(daemon.arms[0].ip, lab_host, lab_port, "virtual")
            try:
                yield lab
            finally:
                await lab.close()

    return open_lab
