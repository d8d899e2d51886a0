"""The compose suite's harness: `docker compose` (or `docker-compose`) driven from the host.

Every session brings up its own project (a unique `-p` name, its own lab token) from
docker/compose.yaml, with the images built from the checkout on BASE_IMAGE, and takes it down
again — also when a test fails or the run is interrupted — sweeping whatever carries the
project's label afterwards.

Prerequisites, checked in order; a missing one skips the suite with a one-line reason, or
fails it when INERVE_COMPOSE_REQUIRED=1 (as .ci/run sets, so CI cannot pass by skipping):
the docker CLI, a reachable daemon, compose (the v2 plugin or docker-compose 1.29). The images
build their wheels from the package index, or from docker/wheelhouse/ when it holds any; such
a wheelhouse older than pyproject.toml is refreshed first with docker/build-wheelhouse.sh,
and an empty one is filled by it when the images' own pip finds no index (a host whose pip
trusts a TLS proxy the containers do not know).
BASE_IMAGE: the environment's, else the local debootstrap image when it exists
(docker/build-base-image.sh), else the Dockerfile's default (the official image, pulled).
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import random
import secrets
import shutil
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
DOCKER = REPO / "docker"
COMPOSE_FILE = DOCKER / "compose.yaml"
WHEELHOUSE = DOCKER / "wheelhouse"
LOCAL_BASE = "inerve/bookworm-python:local"
BUILD_TIMEOUT_S = 1500.0
HEALTHY_TIMEOUT_S = 90.0
# What the `published` profile binds on PUBLISH_IP: the controller's, the lab's, the viewer's.
PUBLISHED_PORTS = (("tcp", 50001), ("udp", 50000), ("tcp", 50010), ("tcp", 9876), ("tcp", 9090))

# Variables compose.yaml reads: the suite sets its own, never inherits a user's.
STACK_VARIABLES = (
    "PLANT",
    "CLOCK",
    "LATENCY_MS",
    "JITTER_MS",
    "LOSS_PCT",
    "PAYLOAD_KG",
    "LOG_LEVEL",
    "LOG_FORMAT",
    "EMULATOR_ARGS",
    "WXAI_LATENCY_MS",
    "WXAI_JITTER_MS",
    "ARM_HOST",
    "ARM_PLANT",
    "PUBLISH_IP",
    "CLIENT_ARGS",
    "LAB_TOKEN",
    "IMAGE_TAG",
    "COMPOSE_PROFILES",
    "COMPOSE_PROJECT_NAME",
    "COMPOSE_FILE",
)


def unavailable(reason: str) -> None:
    """Skip (one line), or fail where the suite is required to run."""
    if os.environ.get("INERVE_COMPOSE_REQUIRED") == "1":
        pytest.fail(f"compose suite required (INERVE_COMPOSE_REQUIRED=1): {reason}", False)
    pytest.skip(reason)


def compose_command() -> list[str]:
    """`docker compose` when the v2 plugin answers, else `docker-compose`; skip otherwise."""
    if shutil.which("docker") is None:
        unavailable("docker is not installed")
    info = subprocess.run(
        ["docker", "info", "--format", "{{.ServerVersion}}"],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    if info.returncode != 0:
        last = (info.stderr.strip().splitlines() or ["no answer"])[-1]
        unavailable(f"the docker daemon is not reachable: {last}")
    v2 = subprocess.run(
        ["docker", "compose", "version"], capture_output=True, text=True, timeout=30, check=False
    )
    if v2.returncode == 0:
        return ["docker", "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    unavailable("neither `docker compose` nor `docker-compose` is installed")
    raise AssertionError("unreachable")


def refresh_wheelhouse(fill: bool = False) -> None:
    """A wheelhouse in use (it holds wheels) gets what pyproject.toml asks for since it was made;
    with `fill`, an empty one is filled.

    The images install from it alone when it holds any wheel, so a dependency added since
    would fail their build; without one they use the index and there is nothing to do.
    """
    if not fill and not any(WHEELHOUSE.glob("*.whl")):
        return
    built = WHEELHOUSE / ".built"
    if built.exists() and built.stat().st_mtime >= (REPO / "pyproject.toml").stat().st_mtime:
        return
    script = DOCKER / "build-wheelhouse.sh"
    done = subprocess.run(
        ["bash", str(script)], capture_output=True, text=True, timeout=900, check=False
    )
    if done.returncode != 0:
        tail = "; ".join(done.stderr.strip().splitlines()[-3:])
        unavailable(
            f"docker/wheelhouse is older than pyproject.toml and {script.name} failed: {tail}"
        )


def publish_address() -> str:
    """A loopback address of this host with every port of the `published` profile free.

    Not 127.0.0.1: an emulator or a viewer of the host may hold those ports there.
    """
    rng = random.Random()
    for _ in range(200):
        ip = f"127.{rng.randrange(200, 254)}.{rng.randrange(0, 256)}.{rng.randrange(2, 254)}"
        try:
            for kind, port in PUBLISHED_PORTS:
                family = socket.SOCK_STREAM if kind == "tcp" else socket.SOCK_DGRAM
                with socket.socket(socket.AF_INET, family) as s:
                    s.bind((ip, port))
        except OSError:
            continue
        return ip
    raise RuntimeError("no loopback address with the published ports free")


def base_image() -> str:
    if os.environ.get("BASE_IMAGE"):
        return os.environ["BASE_IMAGE"]
    local = subprocess.run(
        ["docker", "image", "inspect", LOCAL_BASE], capture_output=True, timeout=30, check=False
    )
    return LOCAL_BASE if local.returncode == 0 else "python:3.11-slim-bookworm"


class LineReader:
    """A process's merged stdout/stderr, line by line, with deadlines (a thread reads)."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.proc = proc
        self.lines: list[str] = []
        self._queue: queue.Queue[str | None] = queue.Queue()
        self._thread = threading.Thread(target=self._pump, daemon=True)
        self._thread.start()

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._queue.put(line.rstrip("\n"))
        self._queue.put(None)

    def wait_for(self, prefix: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self._queue.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                raise AssertionError(f"exited before {prefix!r}:\n{self.text}")
            self.lines.append(line)
            if line.startswith(prefix):
                return line
        raise AssertionError(f"no {prefix!r} within {timeout_s} s:\n{self.text}")

    def finish(self, timeout_s: float) -> int:
        rc = self.proc.wait(timeout=timeout_s)
        self._thread.join(timeout=5)
        while not self._queue.empty():
            line = self._queue.get()
            if line is not None:
                self.lines.append(line)
        return rc

    @property
    def text(self) -> str:
        return "\n".join(self.lines)


@dataclass
class Stack:
    """One compose project: `run(...)` is `docker compose -p <project> <args...>`."""

    command: list[str]
    project: str = field(
        default_factory=lambda: f"inerve-test-{os.getpid()}-{secrets.token_hex(3)}"
    )
    token: str = field(default_factory=lambda: secrets.token_hex(16))
    base_image: str = LOCAL_BASE
    profiles: tuple[str, ...] = ("test",)
    publish_ip: str = field(default_factory=publish_address)
    procs: list[subprocess.Popen[str]] = field(default_factory=list)

    @property
    def env(self) -> dict[str, str]:
        env = {k: v for k, v in os.environ.items() if k not in STACK_VARIABLES}
        env.update(
            BASE_IMAGE=self.base_image,
            LAB_TOKEN=self.token,
            IMAGE_TAG="local",
            LOG_LEVEL="info",
            PUBLISH_IP=self.publish_ip,
        )
        return env

    def argv(self, *args: str, profiles: tuple[str, ...] | None = None) -> list[str]:
        chosen = self.profiles if profiles is None else profiles
        flags = [a for p in chosen for a in ("--profile", p)]
        return [*self.command, "-f", str(COMPOSE_FILE), "-p", self.project, *flags, *args]

    def run(
        self,
        *args: str,
        timeout_s: float = 300.0,
        check: bool = True,
        env: dict[str, str] | None = None,
        profiles: tuple[str, ...] | None = None,
    ) -> subprocess.CompletedProcess[str]:
        argv = self.argv(*args, profiles=profiles)
        done = subprocess.run(
            argv,
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=False,
            env={**self.env, **(env or {})},
            stdin=subprocess.DEVNULL,
        )
        if check and done.returncode != 0:
            raise AssertionError(
                f"{' '.join(argv)} exited {done.returncode}\n"
                f"--- stdout\n{done.stdout[-6000:]}\n--- stderr\n{done.stderr[-6000:]}"
            )
        return done

    def start(self, *args: str, env: dict[str, str] | None = None) -> LineReader:
        """A compose command in the background (stdout and stderr merged, read by lines)."""
        proc = subprocess.Popen(
            self.argv(*args),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**self.env, **(env or {})},
            stdin=subprocess.DEVNULL,
        )
        self.procs.append(proc)
        return LineReader(proc)

    def containers(self, service: str, profiles: tuple[str, ...] | None = None) -> list[str]:
        ids = self.run("ps", "-q", service, check=False, profiles=profiles).stdout.split()
        return [i for i in ids if i]

    def wait_healthy(
        self,
        service: str,
        count: int = 1,
        timeout_s: float = HEALTHY_TIMEOUT_S,
        profiles: tuple[str, ...] | None = None,
    ) -> None:
        deadline = time.monotonic() + timeout_s
        states: dict[str, str] = {}
        while time.monotonic() < deadline:
            ids = self.containers(service, profiles)
            if ids:
                out = subprocess.run(
                    ["docker", "inspect", "--format", "{{json .State}}", *ids],
                    capture_output=True,
                    text=True,
                    timeout=30,
                    check=False,
                ).stdout
                states = {}
                for i, line in zip(ids, out.splitlines(), strict=False):
                    state = json.loads(line)
                    states[i[:12]] = (state.get("Health") or {}).get("Status") or state["Status"]
                if len(ids) == count and all(s == "healthy" for s in states.values()):
                    return
            time.sleep(0.5)
        logs = self.run("logs", "--tail", "30", service, check=False, profiles=profiles)
        raise AssertionError(
            f"{service}: {count} healthy container(s) expected within {timeout_s} s, got {states}\n"
            f"{logs.stdout[-4000:]}{logs.stderr[-2000:]}"
        )

    def down(self) -> None:
        """Everything of the project goes, whatever state it is in."""
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill()
                with contextlib.suppress(Exception):
                    proc.wait(timeout=10)
        with contextlib.suppress(Exception):
            subprocess.run(
                self.argv(
                    "down",
                    "--volumes",
                    "--remove-orphans",
                    "--timeout",
                    "5",
                    profiles=("test", "arms", "rerun", "published"),
                ),
                capture_output=True,
                timeout=120,
                check=False,
                env=self.env,
                stdin=subprocess.DEVNULL,
            )
        label = f"label=com.docker.compose.project={self.project}"
        for kind in ("container", "network", "volume"):
            with contextlib.suppress(Exception):
                every = ["-a"] if kind == "container" else []
                ids = subprocess.run(
                    ["docker", kind, "ls", "-q", "--filter", label, *every],
                    capture_output=True,
                    text=True,
                    timeout=30,
                    check=False,
                ).stdout.split()
                if ids:
                    rm = ["rm", "-f"] if kind == "container" else ["rm"]
                    subprocess.run(
                        ["docker", kind, *rm, *ids], capture_output=True, timeout=60, check=False
                    )


def project_images() -> set[str]:
    """The ids of the images the project's tags name now."""
    out = subprocess.run(
        ["docker", "images", "--quiet", "--filter", "reference=inerve-hil/*"],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    ).stdout
    return set(out.split())


def remove_replaced(before: set[str]) -> None:
    """A build moves the tags to new images and leaves the ones they named untagged, a few
    hundred megabytes per run: remove those (one a container still uses stays)."""
    for image in before - project_images():
        subprocess.run(["docker", "rmi", image], capture_output=True, timeout=60, check=False)


@contextlib.contextmanager
def stack_up(services: tuple[str, ...] = ("emulator", "wxai")) -> Iterator[Stack]:
    """Build the images, start `services` (waiting for their health checks), yield, take down."""
    command = compose_command()
    refresh_wheelhouse()
    stack = Stack(command, base_image=base_image())
    before = project_images()
    try:
        try:
            stack.run("build", timeout_s=BUILD_TIMEOUT_S)
        except AssertionError as exc:
            # The images' pip reached no index (say TLS this host's pip is configured to trust
            # and a container is not): fetch the wheels here, as the registry-less path does.
            if any(WHEELHOUSE.glob("*.whl")) or "No matching distribution" not in str(exc):
                raise
            refresh_wheelhouse(fill=True)
            stack.run("build", timeout_s=BUILD_TIMEOUT_S)
        remove_replaced(before)
        stack.run("up", "-d", *services, timeout_s=300)
        for service in services:
            stack.wait_healthy(service)
        yield stack
    finally:
        stack.down()
