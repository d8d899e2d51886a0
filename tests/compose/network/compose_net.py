"""Helpers of the in-network tests."""

from __future__ import annotations

import socket


def addresses(name: str) -> list[str]:
    """Every IPv4 address behind a service name (one per replica), sorted."""
    infos = socket.getaddrinfo(name, 50001, socket.AF_INET, socket.SOCK_STREAM)
    return sorted({str(info[4][0]) for info in infos}, key=socket.inet_aton)
