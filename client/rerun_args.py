"""rerun's own command-line flags on every experiment, read into one trace `Target`.

`rr.script_add_args` gives the flags rerun's examples share (`--headless`, `--connect`,
`--serve`, `--url`, `--save`, `--stdout`); `--spawn` starts a native viewer. Two departures
from `rr.script_setup`, both because an experiment is a series of runs, each a recording of
its own, and is mostly run unattended:

* no flag means no traces (rerun's examples spawn a viewer), so a CI job never starts one;
* `--save` names a folder that gets one `.rrd` per run (`rerun DIR/*.rrd` opens them all),
  and `--serve` hosts only the gRPC server (the web viewer is `rerun URL`'s job), on the port
  of `--url` when given.

`--stdout` is refused: several recordings would share one stream with the experiment's table.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Literal
from urllib.parse import urlsplit

DEFAULT_GRPC_PORT = 9876
DEFAULT_URL = f"rerun+http://127.0.0.1:{DEFAULT_GRPC_PORT}/proxy"

Kind = Literal["save", "serve", "connect"]


@dataclass(frozen=True)
class Target:
    """Where an experiment's traces go."""

    kind: Kind
    folder: Path | None = None
    """`save`: the folder of per-run .rrd files."""
    url: str = DEFAULT_URL
    """`connect`: the viewer's URL; `serve`: the URL whose port the server binds."""
    spawn: bool = False
    """`connect` to a viewer this process starts first."""

    @classmethod
    def save(cls, folder: Path | str) -> Target:
        return cls("save", folder=Path(folder))

    @property
    def port(self) -> int:
        return urlsplit(self.url.removeprefix("rerun+")).port or DEFAULT_GRPC_PORT


def add_args(parser: argparse.ArgumentParser) -> None:
    """rerun's flags (in a group of their own in --help) plus `--spawn`."""
    import rerun as rr

    group = parser.add_argument_group(
        "rerun traces", "one recording per run, streamed while it runs; no flag: none"
    )
    rr.script_add_args(group)  # type: ignore[arg-type]  # a group takes add_argument too
    group.add_argument("--spawn", action="store_true", help="start a rerun viewer and stream to it")
    # rerun's help texts describe `script_setup`; these say what the flags do here.
    helps = {
        "save": "write one DIR/<experiment>-<n>-<run>.rrd per run as it ends",
        "serve": "host a gRPC server here (port: --url's, default 9876), held for late viewers "
        "until Ctrl-C; view with `rerun URL`",
        "url": f"the viewer's URL for --connect, or where --serve listens (default {DEFAULT_URL})",
        "stdout": "not supported (several recordings would share stdout with the table)",
        "headless": "no viewer and no traces (the default)",
    }
    for action in group._group_actions:
        if action.dest in helps:
            action.help = helps[action.dest]
        if action.dest == "save":
            action.metavar = "DIR"


def target(args: argparse.Namespace) -> Target | None:
    """The target the flags name; ValueError (one line) when they contradict each other."""
    chosen = [
        flag
        for flag, on in (
            ("--save", args.save is not None),
            ("--serve", args.serve),
            ("--connect", args.connect),
            ("--spawn", args.spawn),
            ("--stdout", args.stdout),
        )
        if on
    ]
    if len(chosen) > 1:
        raise ValueError(f"rerun: pick one of {' '.join(chosen)}")
    if args.stdout:
        raise ValueError("rerun: --stdout is not supported (one experiment is many recordings)")
    url = args.url or DEFAULT_URL
    if args.url and not (args.serve or args.connect or args.spawn):
        raise ValueError("rerun: --url needs --connect or --serve")
    if args.save is not None:
        return Target.save(args.save)
    if args.serve:
        return Target("serve", url=url)
    if args.connect or args.spawn:
        return Target("connect", url=url, spawn=args.spawn)
    return None  # --headless, or nothing: no traces


def recording_name(experiment: str, run: str) -> str:
    """The name a run's recording carries in the viewer's list."""
    return f"{experiment} {run}"
