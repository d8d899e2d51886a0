"""The arm experiments' tests share one setup: the wxai plant in virtual time, a lab session."""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable
from contextlib import AbstractAsyncContextManager, asynccontextmanager
from typing import Any

import pytest

from client.experiments.session import Session


@pytest.fixture
def wxai_lab(emulator: Callable[..., Any]) -> Callable[[], AbstractAsyncContextManager[Session]]:
    """`async with wxai_lab() as lab`: a `Session` on a fresh wxai emulator (0.2 kg payload,
    virtual clock), closed with it."""

    @asynccontextmanager
    async def open_lab() -> AsyncIterator[Session]:
        flags = ("--plant", "wxai", "--clock", "virtual", "--payload-kg", "0.2")
        async with emulator(*flags) as daemon:
            lab_host, lab_port = daemon.lab_address
            lab = await Session.open(daemon.arms[0].ip, lab_host, lab_port, "virtual")
            try:
                yield lab
            finally:
                await lab.close()

    return open_lab
