"""An async client of the emulator's lab control plane (msgpack over TCP).

One connection carries request/reply (matched by `id`) and, after `subscribe`, the stream of
samples (`joints`, `ticks`, `datagram` records), which land in `events`. Every helper returns
the reply map; an `ok: false` reply raises `LabError` with the daemon's reason.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
from typing import Any

from protocol.compat import timeout
from protocol.lab import LAB_PORT, ImpairmentSpec, LabStream, pack


class LabError(RuntimeError):
    """The lab answered `ok: false`."""


class LabClient:
    """Request/reply plus an optional stream of subscription messages on the same socket."""

    def __init__(
        self, host: str = "127.0.0.1", port: int = LAB_PORT, token: str | None = None
    ) -> None:
        self.host, self.port, self.token = host, port, token
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._stream = LabStream()
        self._ids = itertools.count(1)
        self._pending: dict[int, asyncio.Future[dict[str, Any]]] = {}
        self.events: asyncio.Queue[dict[str, Any]] = asyncio.Queue()
        self._task: asyncio.Task[None] | None = None

    async def connect(self) -> LabClient:
        self._reader, self._writer = await asyncio.open_connection(self.host, self.port)
        self._task = asyncio.create_task(self._read())
        return self

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._task
        if self._writer is not None:
            self._writer.close()
            with contextlib.suppress(Exception):
                await self._writer.wait_closed()

    async def __aenter__(self) -> LabClient:
        return await self.connect()

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def _read(self) -> None:
        assert self._reader is not None
        try:
            while chunk := await self._reader.read(65536):
                for message in self._stream.feed(chunk):
                    key = message.get("id") if isinstance(message, dict) else None
                    future = self._pending.pop(key, None) if isinstance(key, int) else None
                    if future is not None:
                        future.set_result(message)
                    else:
                        self.events.put_nowait(message)
        finally:
            for future in self._pending.values():
                if not future.done():
                    future.set_exception(ConnectionError("lab connection closed"))

    async def call(self, op: str, **fields: Any) -> dict[str, Any]:
        assert self._writer is not None, "connect() first"
        request_id = next(self._ids)
        message: dict[str, Any] = {
            "op": op,
            "id": request_id,
            **{k: v for k, v in fields.items() if v is not None},
        }
        if self.token is not None:
            message["token"] = self.token
        future: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
        self._pending[request_id] = future
        self._writer.write(pack(message))
        await self._writer.drain()
        reply = await future
        if not reply.get("ok"):
            raise LabError(reply.get("error", "lab request failed"))
        return reply

    async def status(
        self, arm: int | str | None = None, reset_timing: bool = False
    ) -> dict[str, Any]:
        """The daemon's and each arm's status; `reset_timing` starts a new timing window."""
        return await self.call("status", arm=arm, reset_timing=reset_timing or None)

    async def timing_reset(self) -> dict[str, Any]:
        """End the current timing window: its summary (ticks, missed, lateness percentiles
        over the same period), and start a new one — so a benchmark can time one phase."""
        reply = await self.status(reset_timing=True)
        return reply["timing"]

    async def watchdog(
        self, action: str, timeout_ms: float = 100.0, arm: int | str | None = None
    ) -> dict[str, Any]:
        """What the firmware does after `timeout_ms` without real-time inputs: hold, idle, error."""
        return await self.call("watchdog", action=action, timeout_ms=timeout_ms, arm=arm)

    async def next_event(self, type_: str | None = None, timeout_s: float = 5.0) -> dict[str, Any]:
        """The next subscription sample of `type_` (others are dropped), or asyncio.TimeoutError."""
        async with timeout(timeout_s):
            while True:
                event = await self.events.get()
                if type_ is None or event.get("type") == type_:
                    return event

    def drain_events(self, type_: str | None = None) -> list[dict[str, Any]]:
        """Every sample already received (of `type_`; the others are kept), oldest first."""
        out: list[dict[str, Any]] = []
        keep: list[dict[str, Any]] = []
        while not self.events.empty():
            event = self.events.get_nowait()
            (out if type_ is None or event.get("type") == type_ else keep).append(event)
        for event in keep:
            self.events.put_nowait(event)
        return out

    async def advance(
        self, dt_s: float, expect_inputs: int | None = None, arm: int | str | None = None
    ) -> dict[str, Any]:
        return await self.call("advance", dt_s=dt_s, expect_inputs=expect_inputs, arm=arm)

    async def set_impairment(
        self,
        spec: ImpairmentSpec | dict[str, Any],
        direction: str = "both",
        arm: int | str | None = None,
    ) -> dict[str, Any]:
        body = spec.to_dict() if isinstance(spec, ImpairmentSpec) else spec
        return await self.call("set_impairment", impairment=body, direction=direction, arm=arm)

    async def get_impairment(self, arm: int | str | None = None) -> dict[str, Any]:
        return await self.call("get_impairment", arm=arm)

    async def fault(
        self,
        kind: str,
        joint: int | None = None,
        action: str = "inject",
        arm: int | str | None = None,
        **params: float,
    ) -> dict[str, Any]:
        return await self.call(
            "fault", kind=kind, joint=joint, action=action, params=params or None, arm=arm
        )

    async def payload(self, kg: float, arm: int | str | None = None) -> dict[str, Any]:
        return await self.call("payload", kg=kg, arm=arm)

    async def disturbance(
        self,
        efforts: list[float] | None = None,
        joint: int | None = None,
        effort: float = 0.0,
        arm: int | str | None = None,
    ) -> dict[str, Any]:
        """An external effort on the physics (7 values, or one joint), held until changed."""
        if efforts is not None:
            return await self.call("disturbance", efforts=list(efforts), arm=arm)
        return await self.call("disturbance", joint=joint, effort=effort, arm=arm)

    async def reset(self, arm: int | str | None = None) -> dict[str, Any]:
        return await self.call("reset", arm=arm)

    async def subscribe(
        self, rate_hz: float, topics: list[str] | None = None, arm: int | str | None = None
    ) -> dict[str, Any]:
        return await self.call("subscribe", rate_hz=rate_hz, topics=topics, arm=arm)
