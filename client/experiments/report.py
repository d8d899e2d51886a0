"""Where an experiment's output goes, for `python -m client` and its `arm` experiments.

stdout carries the product: the table, or with `--json -` the JSON alone (the table then goes
to stderr with the status lines), so `python -m client sweep --json - | jq` reads pure JSON.
Status lines (`traces: …`, `rerun: …`, progress) and failed checks always go to stderr.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TextIO

from ..driver import ConnectionLost
from ..settings import EXIT_USAGE, ConfigError
from .checks import failed, format_failures, format_summary
from .session import SessionError, Unreachable

EXIT_CHECKS_FAILED = 1
"""The experiment ran to its end and one of its own checks failed."""
EXIT_UNREACHABLE = 3
"""The controller (or the emulator's lab) did not answer, or stopped answering."""
STDOUT = "-"


def json_to_stdout(path: Path | str | None) -> bool:
    return path is not None and str(path) == STDOUT


def table_stream(path: Path | str | None) -> TextIO:
    """Where the table goes: stdout, unless the JSON takes it."""
    return sys.stderr if json_to_stdout(path) else sys.stdout


def _strict(value: Any) -> Any:
    """JSON has no inf or NaN (`jq` and browsers reject Python's `Infinity`): a figure that
    does not exist, such as the settling time of a step that never settles, is null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    return value


def write_json(path: Path | str | None, result: Mapping[str, Any]) -> None:
    if path is None:
        return
    text = json.dumps(_strict(result), indent=1, allow_nan=False) + "\n"
    if json_to_stdout(path):
        sys.stdout.write(text)
        sys.stdout.flush()
        return
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)


def status(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def exit_status(experiment: str, result: Mapping[str, Any], table: TextIO) -> int:
    """The checks' line under the table, the failed ones in one block on stderr; 0 or 1."""
    checks = result.get("checks")
    if not checks:
        return 0
    print(format_summary(checks), file=table, flush=True)
    if not failed(result):
        return 0
    sys.stdout.flush()
    print(format_failures(experiment, checks), file=sys.stderr, flush=True)
    return EXIT_CHECKS_FAILED


def one_line_errors(prog: str, call: Callable[[], int]) -> int:
    """Run an experiment's command; what ends it early is one line on stderr and its status.

    Never a traceback for what a person can act on: nothing answered or the controller stopped
    answering mid-run (3: the session had already held and idled what it could), a setting
    refused (the command line parsed inside `call`, so before any connection) or a target that
    cannot do what was asked (2).
    """
    try:
        return call()
    except ConfigError as exc:  # a refused setting (the command line's included): usage
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except Unreachable as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_UNREACHABLE
    except ConnectionLost as exc:
        print(f"{prog}: error: the controller stopped answering: {exc}", file=sys.stderr)
        return EXIT_UNREACHABLE
    except SessionError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
