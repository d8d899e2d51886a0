"""Render the arm with its meshes in rerun's headless viewer and write a PNG (docs/images/arm.png).

```sh
.venv/bin/pip install '.[meshes]'                      # the link meshes (trossen-arm-sim)
.venv/bin/python scripts/render_arm_screenshot.py      # → docs/images/arm.png
```

The model is `protocol.model`'s MJCF of the standard WidowX AI description, dressed in the
link meshes (`client.arm.meshes`), logged by `rerun.mjcf`: the arm (orange) at the hover pose
the arm experiments use, and the reference arm (blue, translucent) 0.3 rad further round the
base and 0.2 rad further at the shoulder, as a tracking error would show. It is a posed
picture, not a run. The viewer needs Vulkan; without a GPU the sweep script's lavapipe is used.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from render_sweep_screenshot import rendered, use_lavapipe  # noqa: E402

from client.arm.meshes import ARM_RGBA, REFERENCE_RGBA, MeshArm, mesh_folder  # noqa: E402
from client.arm.viz import EYE_TARGET  # noqa: E402
from hostio.ports import free_port  # noqa: E402
from protocol.description import standard_wxai_v0  # noqa: E402

EYE = (0.55, -0.7, 0.5)
"""Closer than the live view's eye: the picture is of the arm alone (metres, base frame)."""
HOVER = np.array([0.0, 1.0, 1.0, 0.0, 0.0, 0.0])
OFFSET = np.array([0.3, 0.2, 0.0, 0.0, 0.0, 0.0])


def layout() -> Any:
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Spatial3DView(
            name="arm (orange) and its reference (blue), meshes",
            origin="/",
            eye_controls=rrb.EyeControls3D(
                position=EYE, look_target=EYE_TARGET, eye_up=(0.0, 0.0, 1.0)
            ),
        ),
        collapse_panels=True,
    )


def log_pose(rec: Any) -> None:
    import rerun as rr

    description = standard_wxai_v0()
    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for root, rgba, q in (
        ("/arm_mesh", ARM_RGBA, HOVER),
        ("/arm_ref_mesh", REFERENCE_RGBA, HOVER + OFFSET),
    ):
        arm = MeshArm(description, root, rgba)
        arm.log_model(rec)
        arm.log_motion(rec, np.array([0.0]), q[None, :])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "images" / "arm.png")
    p.add_argument("--size", type=int, default=1280, help="longest side of the PNG, pixels")
    cache = Path.home() / ".cache"
    p.add_argument("--lavapipe", type=Path, default=cache / "inerve-hil" / "lavapipe")
    p.add_argument("--gpu", action="store_true", help="use the system's Vulkan, not lavapipe")
    args = p.parse_args(argv)
    if mesh_folder() is None:
        p.error("no arm meshes: pip install '.[meshes]' (trossen-arm-sim)")
    if not args.gpu:
        use_lavapipe(args.lavapipe)
    import rerun as rr
    from rerun.experimental import ViewerClient

    executable = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    with ViewerClient.spawn(
        headless=True, port=free_port(), hide_welcome_screen=True, executable_path=executable
    ) as viewer:
        rec = rr.RecordingStream("inerve-arm-meshes", recording_id="arm-meshes")
        rec.connect_grpc(viewer.url, default_blueprint=layout())
        log_pose(rec)
        rec.flush(timeout_sec=30.0)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_bytes(rendered(viewer, args.size))
        rec.disconnect()
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
