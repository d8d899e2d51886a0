"""The real-time port: the handshaken driver has a kernel queue of its own.

Nothing is drained while the datagrams are sent, so the open socket's queue overflows for
certain; what the driver sent is then counted on the other side.
"""

from __future__ import annotations

import socket
from collections.abc import Iterator

import pytest

from emulator.io.udp import Address, DriverSockets, UdpEndpoint
from hostio.ports import free_loopback

STRANGER_DATAGRAMS = 20_000  # 20 000 × 200 B is far past the 1 MiB receive buffer
DRIVER_DATAGRAMS = 200
Port = tuple[UdpEndpoint, list[tuple[bytes, Address]]]


@pytest.fixture
def port() -> Iterator[Port]:
    got: list[tuple[bytes, Address]] = []
    endpoint = UdpEndpoint(free_loopback(), 0, lambda d, a: got.append((d, a)), lambda: None)
    yield endpoint, got
    endpoint.close()


def client() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    return sock


def flood_then_drive(endpoint: UdpEndpoint, driver: socket.socket) -> None:
    to = (endpoint.ip, endpoint.port)
    with client() as stranger:
        for _ in range(STRANGER_DATAGRAMS):
            stranger.sendto(b"s" * 200, to)
    for k in range(DRIVER_DATAGRAMS):
        driver.sendto(k.to_bytes(4, "big"), to)


def drain_all(endpoint: UdpEndpoint) -> None:
    while endpoint.drain(4096):
        pass


def test_a_flood_from_a_stranger_costs_the_driver_nothing(port: Port) -> None:
    endpoint, got = port
    with client() as driver:
        me = driver.getsockname()
        endpoint.follow(me)
        flood_then_drive(endpoint, driver)
        drain_all(endpoint)
    mine = [d for d, a in got if a == me]
    assert [int.from_bytes(d, "big") for d in mine] == list(range(DRIVER_DATAGRAMS))
    strangers = len(got) - len(mine)
    assert 0 < strangers < STRANGER_DATAGRAMS, "the open queue did not overflow"


def test_without_a_socket_of_its_own_the_driver_loses_with_everyone(port: Port) -> None:
    endpoint, got = port  # the control: what the connected socket prevents
    with client() as driver:
        me = driver.getsockname()
        flood_then_drive(endpoint, driver)
        drain_all(endpoint)
    assert sum(a == me for _, a in got) < DRIVER_DATAGRAMS


def test_the_driver_is_read_first(port: Port) -> None:
    endpoint, got = port
    with client() as driver, client() as stranger:
        endpoint.follow(driver.getsockname())
        stranger.sendto(b"first", (endpoint.ip, endpoint.port))
        driver.sendto(b"second", (endpoint.ip, endpoint.port))
        while len(got) < 2:
            endpoint.drain(1)
    assert [d for d, _ in got] == [b"second", b"first"]


def test_a_new_endpoint_moves_the_socket_and_none_drops_it(port: Port) -> None:
    endpoint, got = port
    with client() as a, client() as b:
        endpoint.follow(a.getsockname())
        endpoint.follow(b.getsockname())
        assert endpoint.peer == b.getsockname()
        a.sendto(b"from a", (endpoint.ip, endpoint.port))  # now on the open socket
        b.sendto(b"from b", (endpoint.ip, endpoint.port))
        while len(got) < 2:
            endpoint.drain()
        assert sorted(d for d, _ in got) == [b"from a", b"from b"]
        endpoint.follow(None)
        assert endpoint.peer is None
        b.sendto(b"again", (endpoint.ip, endpoint.port))
        while len(got) < 3:
            endpoint.drain()
        assert got[-1] == (b"again", b.getsockname())


def test_replies_come_from_the_port_the_driver_sent_to(port: Port) -> None:
    endpoint, _ = port
    with client() as driver:
        endpoint.follow(driver.getsockname())
        endpoint.sendto(b"out", driver.getsockname())
        driver.settimeout(2.0)
        data, source = driver.recvfrom(100)
    assert (data, source) == (b"out", (endpoint.ip, endpoint.port))


def test_a_second_daemon_on_the_same_address_still_cannot_bind(port: Port) -> None:
    endpoint, _ = port
    with pytest.raises(OSError, match="in use"):
        UdpEndpoint(endpoint.ip, endpoint.port, lambda d, a: None, lambda: None)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as plain, pytest.raises(OSError):
        plain.bind((endpoint.ip, endpoint.port))


def test_the_driver_socket_alone_can_be_read(port: Port) -> None:
    endpoint, got = port  # what the connected socket's own wake-up does
    with client() as driver, client() as stranger:
        endpoint.follow(driver.getsockname())
        stranger.sendto(b"stranger", (endpoint.ip, endpoint.port))
        driver.sendto(b"driver", (endpoint.ip, endpoint.port))
        while not got:
            endpoint.drain(open_socket=False)
        assert endpoint.drain(open_socket=False) == 0
        assert got == [(b"driver", driver.getsockname())]
        while len(got) < 2:
            endpoint.drain()
        assert got[1] == (b"stranger", stranger.getsockname())


def test_the_drivers_sockets_say_in_one_poll_what_the_driver_sent() -> None:
    """Before a handshake the open socket is the driver's; after it, the connected one, and a
    stranger's datagram waits for the open socket's own reader. No `on_batch`: the daemon
    sends the replies itself between a tick's steps."""
    drivers, got, batches = DriverSockets(), [], []
    endpoint = UdpEndpoint(
        free_loopback(), 0, lambda d, a: got.append(d), lambda: batches.append(1), drivers
    )
    to = (endpoint.ip, endpoint.port)
    try:
        with client() as driver, client() as stranger:
            assert drivers.drain_waiting() == 0
            driver.sendto(b"before", to)
            assert drivers.drain_waiting() == 1 and got == [b"before"]
            endpoint.follow(driver.getsockname())
            stranger.sendto(b"stranger", to)
            driver.sendto(b"after", to)
            assert drivers.drain_waiting() == 1 and got[-1] == b"after"
            assert endpoint.drain() == 1 and got[-1] == b"stranger", "left to the open reader"
            endpoint.follow(None)
            driver.sendto(b"again", to)
            assert drivers.drain_waiting() == 1 and got[-1] == b"again"
            assert batches == [1], "only the open reader's drain announced a batch"
    finally:
        endpoint.close()
    assert drivers.drain_waiting() == 0
    drivers.close()
    assert drivers.closed
