"""The compose suite: tests marked `compose`, in two halves that never collect together.

* On the host (`make test`, `pytest tests/compose`): test_compose_stack.py brings the stack of
  docker/compose.yaml up through `docker compose`/`docker-compose`, runs the client's sweep in
  the client container, runs network/ inside the test container (the vendor driver against
  an emulator container, the lab across the boundary, several arms), stops and restarts the
  emulator container under a running client, and takes everything down. Without docker it
  skips with a one-line reason (see compose_harness.py).
* Inside the compose network (the `test` service sets INERVE_COMPOSE_NETWORK=1): only
  network/ is collected; the host half is not.
"""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

IN_NETWORK = os.environ.get("INERVE_COMPOSE_NETWORK") == "1"

collect_ignore = ["test_compose_stack.py"] if IN_NETWORK else ["network"]


@pytest.fixture(scope="module")
def stack() -> Iterator[object]:
    """The project of docker/compose.yaml, built and up: `emulator` and `wxai` healthy."""
    from compose_harness import stack_up

    with stack_up() as s:
        yield s
