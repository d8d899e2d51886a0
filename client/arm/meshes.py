"""The arm with its meshes in rerun: `protocol.model`'s MJCF of the described arm, dressed in
the WidowX AI's link meshes, logged by `rerun.mjcf` as a kinematic tree.

The meshes come from the `trossen-arm-sim` wheel (its `assets/`: Trossen Robotics' meshes
from trossen_arm_mujoco, BSD-3-Clause), an optional install (`pip install .[meshes]`); without
it `mesh_folder()` is None and the caller keeps the stick figure (`viz`). `mujoco-menagerie`
on PyPI has the same arm but downloads it from the web at first use, which a closed machine
or CI cannot. Each mesh is in its link's frame, the frame `protocol.model` gives the body of
the same name (the description's joint origins), so it sits on the model, not beside it.
"""

from __future__ import annotations

import importlib.resources
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from protocol.description import ARM_JOINTS, ArmDescription
from protocol.model import BODY_NAMES, JOINT_NAMES, build_spec

from ..control._validation import FloatArray

MESH_PACKAGE = "trossen_arm_sim"
ARM_RGBA = (0.95, 0.55, 0.12, 1.0)
REFERENCE_RGBA = (0.3, 0.62, 1.0, 0.35)
"""The reference arm: translucent, so the measured one shows through where they overlap."""


def mesh_folder() -> Path | None:
    """Where the link meshes are installed, or None (the stick figure then)."""
    try:
        assets = Path(str(importlib.resources.files(MESH_PACKAGE) / "assets"))
    except ModuleNotFoundError:
        return None
    return assets if all((assets / f"{b}.stl").is_file() for b in BODY_NAMES) else None


def dressed_mjcf(description: ArmDescription, rgba: tuple[float, ...], folder: Path) -> str:
    """The model's MJCF with a visual mesh on each arm body (no contacts, no mass)."""
    import mujoco

    meshes = mesh_folder()
    if meshes is None:
        raise FileNotFoundError(f"no arm meshes: install {MESH_PACKAGE} (pip install .[meshes])")
    spec = build_spec(description)
    spec.meshdir = str(meshes)
    for body in BODY_NAMES:
        spec.add_mesh(name=body, file=f"{body}.stl")
        spec.body(body).add_geom(
            type=mujoco.mjtGeom.mjGEOM_MESH,
            meshname=body,
            contype=0,
            conaffinity=0,
            mass=0.0,
            density=0.0,
            rgba=list(rgba),
        )
    spec.compile()  # a bad mesh fails here, with MuJoCo's message
    path = folder / f"wxai_{'ref' if rgba[3] < 1.0 else 'arm'}.xml"
    path.write_text(spec.to_xml())
    return str(path)


class MeshArm:
    """One arm of meshes under `root` (/arm_mesh or /arm_ref_mesh), posed by joint angles."""

    def __init__(self, description: ArmDescription, root: str, rgba: tuple[float, ...]) -> None:
        import rerun.mjcf

        with tempfile.TemporaryDirectory(prefix="inerve-mjcf-") as tmp:
            xml = dressed_mjcf(description, rgba, Path(tmp))
            self.tree: Any = rerun.mjcf.MjcfTree.from_file_path(
                xml, entity_path_prefix=root, frame_prefix=f"{root.strip('/')}:"
            )
        self.root = root
        joints = {j.name: j for j in self.tree.joints()}
        self.joints = [joints[name] for name in JOINT_NAMES]

    def log_model(self, rec: Any) -> None:
        import rerun as rr

        self.tree.log_to_recording(rec)
        # The tree hangs from its own world frame; the view's root is the entity tree's.
        rec.log(
            f"{self.root}/mount",
            rr.Transform3D(parent_frame="tf#/", child_frame=f"{self.tree.frame_prefix}world"),
            static=True,
        )

    def log_motion(self, rec: Any, t: FloatArray, q: FloatArray, start: int = 0) -> None:
        """Each joint's transform per tick, as columns (one chunk per joint)."""
        import rerun as rr

        ticks = np.arange(start, start + len(t))
        times = [rr.TimeColumn("t", duration=t), rr.TimeColumn("tick", sequence=ticks)]
        for j, joint in enumerate(self.joints[:ARM_JOINTS]):
            rec.send_columns(
                f"{self.root}/joint_transforms/{joint.name}",
                indexes=times,
                columns=joint.compute_transform_columns(np.asarray(q)[:, j], clamp=False),
            )
