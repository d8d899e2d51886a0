"""The project's commands, as `pip install` puts them beside the interpreter."""

from __future__ import annotations

import subprocess
import sys
from importlib.metadata import entry_points
from pathlib import Path

import pytest

from protocol.compat import tomllib

SCRIPTS = {
    "inerve-emulator": "emulator.__main__:main",
    "inerve-client": "client.__main__:main",
    "inerve-lab": "emulator.lab:main",
}
BIN = Path(sys.executable).parent


def test_pyproject_declares_the_three_commands() -> None:
    pyproject = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert pyproject["project"]["scripts"] == SCRIPTS


def test_installed_entry_points_name_loadable_mains() -> None:
    installed = {ep.name: ep for ep in entry_points(group="console_scripts") if ep.name in SCRIPTS}
    assert {name: ep.value for name, ep in installed.items()} == SCRIPTS, (
        "reinstall the project (make .venv/.installed) after changing [project.scripts]"
    )
    for ep in installed.values():
        assert callable(ep.load())


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_command_is_in_the_venv_and_answers_help(name: str) -> None:
    script = BIN / name
    assert script.is_file(), f"{script} is missing: reinstall the project (make .venv/.installed)"
    done = subprocess.run(
        [str(script), "--help"], capture_output=True, text=True, timeout=60, check=False
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("usage:"), done.stdout[:200]
