"""Render a sweep's traces in rerun's headless viewer and write a PNG (docs/images/sweep.png).

    .venv/bin/python scripts/render_sweep_screenshot.py                 # runs the sweep if needed
    .venv/bin/python scripts/render_sweep_screenshot.py --rrd runs/demo --view run

The picture is of real traces: every sample was recorded by `python -m client sweep` over UDP
against the emulator. Without `--rrd`, or if the file is missing, the script first runs that
sweep itself in virtual time (an emulator subprocess on its own loopback address), so a clean
checkout reproduces the image. Two views:

* `overview` (default): the sweep in one recording — joint 0's position and command of each
  R's step response, and of the run at its measured critical delay, read from the .rrd with
  rerun's own API and logged again side by side, plus the printed table;
* `run`: one run (`--run R=0.015625/step`) exactly as it was recorded, in the client's
  blueprint (what a student sees on opening the .rrd; the viewer shows one recording at a time).

The viewer needs a Vulkan adapter. A box without a GPU gets Mesa's lavapipe (a CPU Vulkan
driver): `apt-get download libvulkan1 mesa-vulkan-drivers`, `dpkg -x` into
~/.cache/inerve-hil/lavapipe (no install; only `apt-get update` needs root), and
LD_LIBRARY_PATH / VK_ICD_FILENAMES point the spawned viewer at it (rerun facts sheet §7).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import uuid
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # run from a checkout without installing

from client.trace_views import blueprint  # noqa: E402
from client.traces import APP_ID  # noqa: E402
from hostio.ports import free_port  # noqa: E402

LAVAPIPE_PACKAGES = ("libvulkan1", "mesa-vulkan-drivers")
ARM_IP = "127.0.0.40"
"""The sweep's emulator, on a loopback address of its own (the driver's ports are fixed)."""
COLORS = {"0.25": (76, 158, 255), "0.015625": (255, 170, 60), "0.000976562": (232, 72, 85)}


# --- Vulkan without a GPU ----------------------------------------------------------------


def lavapipe(cache: Path) -> tuple[Path, Path]:
    """Mesa's CPU Vulkan driver unpacked under `cache`: (library dir, ICD manifest)."""
    found = sorted(cache.glob("usr/lib/*/libvulkan_lvp.so"))
    if not found:
        cache.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory() as tmp:
            download = ["apt-get", "download", *LAVAPIPE_PACKAGES]
            if subprocess.run(download, cwd=tmp, capture_output=True).returncode != 0:
                if os.geteuid() != 0:
                    raise SystemExit("apt-get download failed: run `sudo apt-get update` first")
                subprocess.run(["apt-get", "update", "-qq"], check=True)
                subprocess.run(download, cwd=tmp, check=True, capture_output=True)
            for deb in Path(tmp).glob("*.deb"):
                subprocess.run(["dpkg", "-x", str(deb), str(cache)], check=True)
        found = sorted(cache.glob("usr/lib/*/libvulkan_lvp.so"))
        if not found:
            raise SystemExit(f"no libvulkan_lvp.so in {', '.join(LAVAPIPE_PACKAGES)}")
    library = found[0]
    # The packaged manifest names /usr/lib/...: point it at the unpacked copy.
    packaged = next(cache.glob("usr/share/vulkan/icd.d/lvp_icd.*.json"))
    manifest = json.loads(packaged.read_text())
    manifest["ICD"]["library_path"] = str(library)
    icd = cache / "lvp_icd.json"
    icd.write_text(json.dumps(manifest, indent=1))
    return library.parent, icd


def use_lavapipe(cache: Path) -> None:
    libs, icd = lavapipe(cache)
    previous = os.environ.get("LD_LIBRARY_PATH")
    os.environ["LD_LIBRARY_PATH"] = f"{libs}:{previous}" if previous else str(libs)
    os.environ["VK_ICD_FILENAMES"] = str(icd)


# --- the sweep, when there is no .rrd yet ----------------------------------------------------


@contextlib.contextmanager
def emulator(lab_port: int) -> Iterator[None]:
    """A virtual-clock double-integrator emulator, up until its start event is logged."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "emulator", "--plant", "double-integrator", "--clock", "virtual",
         "--arm-ip", ARM_IP, "--lab-port", str(lab_port)],
        stderr=subprocess.PIPE, text=True, cwd=ROOT,
    )  # fmt: skip
    assert proc.stderr is not None
    try:
        deadline = time.monotonic() + 30.0
        while '"event": "start"' not in (line := _line(proc, deadline)):
            if not line and proc.poll() is not None:
                raise SystemExit(f"the emulator exited with {proc.returncode}")
        yield
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()


def _line(proc: subprocess.Popen[str], deadline: float) -> str:
    assert proc.stderr is not None
    if time.monotonic() > deadline:
        raise SystemExit("the emulator did not start")
    ready, _, _ = select.select([proc.stderr], [], [], 0.5)
    return proc.stderr.readline() if ready else " "


def run_sweep(rrd: Path, table: Path) -> None:
    from client.__main__ import main as client_main

    lab_port = free_port()
    with emulator(lab_port):
        client_main(
            ["sweep", "--host", ARM_IP, "--lab-port", str(lab_port), "--clock", "virtual",
             "--json", str(table), "--save", str(rrd)]
        )  # fmt: skip


# --- reading the runs back -------------------------------------------------------------------


@dataclass
class Run:
    name: str
    """`R=<r>/step` or `R=<r>/delay=<ms>ms`, as the sweep named it."""
    path: Path
    """The run's own .rrd (the sweep writes one per run)."""
    store: Any
    t: np.ndarray
    q: np.ndarray
    command: np.ndarray


def read_runs(rrd: Path) -> list[Run]:
    import pyarrow as pa
    from rerun.chunk import RrdReader

    runs = []
    for path in sorted(rrd.glob("*.rrd")):
        reader = RrdReader(str(path))
        (store,) = reader.recordings()
        (doc,) = (
            reader.stream(store=store)
            .filter(content="/run", is_static=True, components="TextDocument:text")
            .to_chunks()
        )
        text = doc.to_record_batch().column("TextDocument:text").to_pylist()[0][0]
        name = text.splitlines()[0].removeprefix("run: ")  # the run's table starts with its name
        signals = {}
        for entity in ("/signals/position", "/signals/command"):
            chunks = (
                reader.stream(store=store)
                .filter(content=entity, is_static=False, components="Scalars:scalars")
                .to_chunks()
            )
            table = pa.Table.from_batches([c.to_record_batch() for c in chunks]).sort_by("tick")
            values = table.column("Scalars:scalars").combine_chunks().flatten().to_numpy()
            t = table.column("t").to_numpy().astype("timedelta64[ns]").astype(np.int64) / 1e9
            signals[entity] = (t, values.reshape(len(table), -1)[:, 0])
        t, q = signals["/signals/position"]
        runs.append(Run(name, path, store, t, q, signals["/signals/command"][1]))
    return runs


def label(r: str) -> str:
    inverse = 1.0 / float(r)
    return f"R = 1/{round(inverse)}" if abs(inverse - round(inverse)) < 1e-3 else f"R = {r}"


# --- what the viewer is sent -----------------------------------------------------------------


def overview_blueprint() -> Any:
    import rerun.blueprint as rrb

    def view(origin: str, name: str) -> Any:
        return rrb.TimeSeriesView(
            name=name, origin=origin, plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.RightTop)
        )

    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Grid(
                view("/step/position", "step response: position (rad)"),
                view("/step/command", "step response: command (rad/s²)"),
                view("/critical/position", "at the measured critical delay: position (rad)"),
                view("/critical/command", "at the measured critical delay: command (rad/s²)"),
                grid_columns=2,
            ),
            rrb.TextDocumentView(name="sweep over the socket", origin="/table"),
            row_shares=[4, 1],
        ),
        rrb.TimePanel(timeline="t", state="collapsed"),
        collapse_panels=True,
    )


def send_overview(rec: Any, runs: list[Run], table: str | None) -> None:
    import rerun as rr

    for run in runs:
        r, kind = run.name.split("/")
        r = r.removeprefix("R=")
        group = "step" if kind == "step" else "critical"
        name = label(r) if group == "step" else f"{label(r)}, {kind.removeprefix('delay=')}"
        color = COLORS.get(r, (200, 200, 200))
        for signal_name, values in (("position", run.q), ("command", run.command)):
            path = f"/{group}/{signal_name}/{r}"
            rec.log(path, rr.SeriesLines(names=[name], colors=[color], widths=[2.0]), static=True)
            rec.send_columns(
                path,
                indexes=[rr.TimeColumn("t", duration=run.t)],
                columns=rr.Scalars.columns(scalars=values),
            )
    if table:
        rec.log(
            "/table", rr.TextDocument(f"```\n{table}\n```", media_type="text/markdown"), static=True
        )


def rendered(viewer: Any, max_size: int, attempts: int = 20) -> bytes:
    """A screenshot once drawing has settled: two in a row alike (lavapipe draws slowly)."""
    previous = b""
    for _ in range(attempts):
        time.sleep(1.0)
        png: bytes = viewer.take_screenshot(max_size=max_size)
        if png == previous:
            return png
        previous = png
    return previous


def render(rrd: Path, out: Path, view: str, run_name: str, table: str | None, size: int) -> None:
    import rerun as rr
    from rerun.experimental import ViewerClient

    runs = read_runs(rrd)
    if not runs:
        raise SystemExit(f"{rrd}: no sweep runs in it")
    executable = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    with ViewerClient.spawn(
        headless=True, port=free_port(), hide_welcome_screen=True, executable_path=executable
    ) as viewer:
        rec = rr.RecordingStream(APP_ID, recording_id=f"screenshot-{uuid.uuid4().hex[:8]}")
        if view == "overview":
            rec.connect_grpc(viewer.url, default_blueprint=overview_blueprint())
            send_overview(rec, runs, table)
        else:
            chosen = next((r for r in runs if r.name == run_name), None)
            if chosen is None:
                raise SystemExit(f"no run {run_name!r}; runs: {', '.join(r.name for r in runs)}")
            from rerun.chunk import RrdReader

            rec.connect_grpc(viewer.url, default_blueprint=blueprint())
            rec.send_chunks(RrdReader(str(chosen.path)).stream(store=chosen.store))
        rec.flush(timeout_sec=30.0)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_bytes(rendered(viewer, size))
        rec.disconnect()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument(
        "--rrd", type=Path, default=ROOT / "runs" / "sweep", help="the sweep's --save folder"
    )
    p.add_argument("--json", type=Path, help="the sweep's JSON, for the table (default: beside)")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "images" / "sweep.png")
    p.add_argument("--view", choices=("overview", "run"), default="overview")
    p.add_argument("--run", default="R=0.015625/step", help="--view run: which run")
    p.add_argument("--size", type=int, default=1600, help="longest side of the PNG, pixels")
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    p.add_argument("--lavapipe", type=Path, default=cache / "inerve-hil" / "lavapipe")
    p.add_argument("--gpu", action="store_true", help="use the system's Vulkan, not lavapipe")
    args = p.parse_args(argv)
    table_json = args.json or args.rrd.with_name(args.rrd.name + ".json")
    if not args.rrd.exists():
        print(f"{args.rrd} does not exist: running the sweep in virtual time", file=sys.stderr)
        args.rrd.parent.mkdir(parents=True, exist_ok=True)
        run_sweep(args.rrd, table_json)
    table = None
    if table_json.exists():
        from client.experiments.sweep import format_table

        table = format_table(json.loads(table_json.read_text()))
    if not args.gpu:
        use_lavapipe(args.lavapipe)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # rerun.chunk is marked experimental
        render(args.rrd, args.out, args.view, args.run, table, args.size)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
