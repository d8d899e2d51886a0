"""The client's exit status, which CI gates on: 3 when nothing answers, with one line."""

from __future__ import annotations

import pytest

import client.__main__ as client_main
from hostio.ports import free_port


@pytest.mark.parametrize(
    "argv",
    [
        ["sweep", "--lab-port", "{port}"],  # the emulator's lab: nobody there
        ["latency", "--target", "hardware", "--host", "127.0.0.254"],  # no controller there
    ],
    ids=["no lab", "no controller"],
)
def test_nothing_answering_is_exit_3_with_one_line(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    argv = [a.format(port=free_port()) for a in argv]
    assert client_main.main(argv) == client_main.EXIT_UNREACHABLE == 3
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith("python -m client: error: "), err
