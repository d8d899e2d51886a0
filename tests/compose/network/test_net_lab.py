"""The lab control plane across the container boundary: token required, then answering."""

from __future__ import annotations

import socket

import msgpack
import pytest
from compose_net import addresses

from client.lab import LabClient

pytestmark = pytest.mark.compose


def raw_request(host: str, request: dict[str, object]) -> dict[str, object]:
    with socket.create_connection((host, 50010), timeout=5) as s:
        s.sendall(msgpack.packb(request, use_bin_type=True))
        unpacker = msgpack.Unpacker(raw=False, strict_map_key=False)
        while chunk := s.recv(65536):
            unpacker.feed(chunk)
            for reply in unpacker:
                return dict(reply)
    raise AssertionError("the lab closed the connection without a reply")


def test_lab_refuses_a_request_without_the_token(emulator_host: str) -> None:
    reply = raw_request(emulator_host, {"op": "status", "id": 1})
    assert reply["ok"] is False and "token" in str(reply["error"]), reply
    reply = raw_request(emulator_host, {"op": "status", "id": 2, "token": "wrong"})
    assert reply["ok"] is False, reply


async def test_lab_answers_with_the_token(emulator_host: str, lab_token: str) -> None:
    async with LabClient(emulator_host, token=lab_token) as lab:
        status = await lab.status()
    assert status["clock"] == "virtual"
    assert len(status["arms"]) == 1 and status["arms"][0]["ip"] in addresses(emulator_host)
