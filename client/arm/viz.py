"""The arm in 3D in rerun, from the controller's description, animated by the recorded q.

The entity tree is the kinematic tree (rerun facts §6, route A): /arm/base_link/link_1/…/link_6,
each link's Transform3D relative to its parent is the joint's origin (translation, roll-pitch-
yaw) followed by the joint's rotation about its axis by q_j — exactly how `protocol.model`
places the MuJoCo bodies, so the picture is the model's, not a drawing of it. Each link carries
a line from its origin to the next joint (the palm's to the tool frame). The reference pose is
drawn beside it as a second, translucent arm (/arm_ref), so a tracking error is visible.

With the link meshes installed (`meshes`), both arms are drawn in them instead: the model's
MJCF dressed in the meshes, through `rerun.mjcf`; the stick figure is the fallback.

`ArmTraceSink` is the client's `TraceSink` with the arm added to every recording: the loop's
signals as the sweep logs them, the reported efforts, and the two arms, on the same `t` and
`tick` timelines, with a blueprint that shows the 3D view beside the plots.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from protocol.description import ARM_JOINTS, ArmDescription

from ..control._validation import FloatArray
from ..rerun_args import Target
from ..trace_views import GROUPS, log_meta, log_rows, log_trace
from ..traces import TraceSink
from .meshes import ARM_RGBA, REFERENCE_RGBA, MeshArm, mesh_folder
from .metrics import ArmRun

LINK_PATHS = tuple(
    "/".join(["base_link", *(f"link_{i}" for i in range(1, j + 1))]) for j in range(ARM_JOINTS + 1)
)
"""Entity paths under an arm root: base_link, base_link/link_1, …, …/link_6."""
ARM_COLOUR = (230, 140, 30, 255)
REFERENCE_COLOUR = (80, 160, 255, 110)
EYE_POSITION = (0.9, -1.1, 0.7)
EYE_TARGET = (0.1, 0.0, 0.25)
"""A three-quarter view of the whole arm from its front-right (metres, base frame, z up)."""


def rpy_matrix(rpy: Sequence[float]) -> FloatArray:
    """URDF roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll) (fixed axes x, y, z)."""
    r, p, y = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return np.asarray(rz @ ry @ rx, dtype=float)


def axis_angle_matrix(axis: Sequence[float], angle: float) -> FloatArray:
    """Rodrigues: R = I + sin θ [k]× + (1 − cos θ) [k]×², k the unit axis."""
    k = np.asarray(axis, dtype=float)
    k = k / np.linalg.norm(k)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.asarray(np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx, dtype=float)


@dataclass(frozen=True)
class Chain:
    """The arm's kinematic chain from the description: joint origins, rotations and axes."""

    origins: FloatArray
    """(6, 3) joint origins in their parent link's frame."""
    rotations: FloatArray
    """(6, 3, 3) the joints' fixed roll-pitch-yaw rotations."""
    axes: FloatArray
    """(6, 3) rotation axes in the joint frame."""
    tool: FloatArray
    """The tool frame's origin in the palm (link_6) frame."""

    @classmethod
    def of(cls, description: ArmDescription) -> Chain:
        joints = description.joints[:ARM_JOINTS]
        tool = list(description.tool_frame[:3]) or [0.0, 0.0, 0.0]
        return cls(
            np.array([j.origin_xyz for j in joints], dtype=float),
            np.array([rpy_matrix(j.origin_rpy) for j in joints]),
            np.array([j.axis[:3] for j in joints], dtype=float),
            np.array(tool, dtype=float),
        )

    def local(self, q: ArrayLike) -> list[tuple[FloatArray, FloatArray]]:
        """Per joint j: (translation, rotation) of link j+1 in link j: R_rpy,j · R(axis_j, q_j)."""
        angles = np.asarray(q, dtype=float)
        return [
            (self.origins[j], self.rotations[j] @ axis_angle_matrix(self.axes[j], angles[j]))
            for j in range(ARM_JOINTS)
        ]

    def forward(self, q: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """World positions of link_1 … link_6 origins (6, 3) and of the tool point (3,)."""
        pos, rot = np.zeros(3), np.eye(3)
        points = []
        for t, r in self.local(q):
            pos = pos + rot @ t
            rot = rot @ r
            points.append(pos)
        return np.array(points), pos + rot @ self.tool


def _quaternions(rotations: FloatArray) -> FloatArray:
    """(n, 3, 3) rotation matrices → (n, 4) quaternions, (x, y, z, w) as rerun takes them."""
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_matrix(rotations).as_quat(), dtype=float)


def log_arm_geometry(rec: Any, root: str, chain: Chain, colour: Sequence[int]) -> None:
    """Static geometry: in each link's frame, a line to the next joint (palm: to the tool)."""
    import rerun as rr

    ends = [*chain.origins, chain.tool]
    for j, path in enumerate(LINK_PATHS):
        rec.log(
            f"{root}/{path}/geom",
            rr.LineStrips3D(
                [[[0.0, 0.0, 0.0], list(map(float, ends[j]))]], radii=[0.008], colors=[list(colour)]
            ),
            static=True,
        )
    rec.log(
        f"{root}/{LINK_PATHS[-1]}/tool",
        rr.Points3D([list(map(float, chain.tool))], radii=[0.015], colors=[list(colour)]),
        static=True,
    )


def log_arm_motion(
    rec: Any, root: str, chain: Chain, t: FloatArray, q: FloatArray, start: int = 0
) -> None:
    """Per tick from `start`, each link's Transform3D in its parent (as columns: one chunk per
    link)."""
    import rerun as rr

    ticks = np.arange(start, start + len(t))
    times = [rr.TimeColumn("t", duration=t), rr.TimeColumn("tick", sequence=ticks)]
    for j in range(ARM_JOINTS):
        rotations = np.array(
            [chain.rotations[j] @ axis_angle_matrix(chain.axes[j], float(qk[j])) for qk in q]
        )
        rec.send_columns(
            f"{root}/{LINK_PATHS[j + 1]}",
            indexes=times,
            columns=rr.Transform3D.columns(
                translation=np.tile(chain.origins[j], (len(t), 1)),
                quaternion=_quaternions(rotations),
            ),
        )


def blueprint() -> Any:
    import rerun.blueprint as rrb

    plots = [rrb.TimeSeriesView(name=g, origin=f"/signals/{g}") for g in (*GROUPS, "effort")]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(
                name="arm (orange) and its reference (blue)",
                origin="/",
                contents=["/arm/**", "/arm_ref/**", "/arm_mesh/**", "/arm_ref_mesh/**"],
                eye_controls=rrb.EyeControls3D(
                    position=EYE_POSITION, look_target=EYE_TARGET, eye_up=(0.0, 0.0, 1.0)
                ),
            ),
            rrb.Grid(*plots, grid_columns=2),
            column_shares=[2, 3],
        ),
        rrb.TimePanel(timeline="t"),
        collapse_panels=True,
    )


@dataclass
class ArmFigures:
    """The two arms a recording shows: meshes when installed (`meshes`), else stick figures."""

    chain: Chain
    meshes: tuple[MeshArm, MeshArm] | None = None
    """(measured, reference), or None: the stick figure."""

    @classmethod
    def of(cls, description: ArmDescription, meshes: bool = True) -> ArmFigures:
        chain = Chain.of(description)
        if not meshes or mesh_folder() is None:
            return cls(chain)
        return cls(
            chain,
            (
                MeshArm(description, "/arm_mesh", ARM_RGBA),
                MeshArm(description, "/arm_ref_mesh", REFERENCE_RGBA),
            ),
        )

    def log_start(self, rec: Any) -> None:
        import rerun as rr

        rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        if self.meshes is not None:
            for arm in self.meshes:
                arm.log_model(rec)
        else:
            log_arm_geometry(rec, "/arm", self.chain, ARM_COLOUR)
            log_arm_geometry(rec, "/arm_ref", self.chain, REFERENCE_COLOUR)

    def log_motion(
        self, rec: Any, reference: bool, t: FloatArray, q: FloatArray, start: int = 0
    ) -> None:
        if self.meshes is not None:
            self.meshes[reference].log_motion(rec, t, q, start)
        else:
            root = "/arm_ref" if reference else "/arm"
            log_arm_motion(rec, root, self.chain, t, q, start)


def log_arm_start(rec: Any, figures: ArmFigures) -> None:
    """What an arm recording holds before its first tick: axes, the two arms, styles."""
    import rerun as rr

    rec.log("/signals/effort", rr.SeriesLines(names=[f"j{j}" for j in range(7)]), static=True)
    figures.log_start(rec)


def log_arm_rest(rec: Any, run: ArmRun, figures: ArmFigures, meta: dict[str, Any]) -> None:
    """What only the finished run has: the run's table, the efforts and the reference arm."""
    import rerun as rr

    log_meta(rec, meta)
    times = [
        rr.TimeColumn("t", duration=run.t),
        rr.TimeColumn("tick", sequence=np.arange(len(run.t))),
    ]
    rec.send_columns(
        "/signals/effort", indexes=times, columns=rr.Scalars.columns(scalars=run.effort)
    )
    figures.log_motion(rec, True, run.t, run.q_ref)


def log_arm_run(rec: Any, run: ArmRun, figures: ArmFigures, meta: dict[str, Any]) -> None:
    """Everything of one arm run in one recording."""
    log_trace(rec, run.trace, meta)
    log_arm_start(rec, figures)
    figures.log_motion(rec, False, run.t, run.q)
    log_arm_rest(rec, run, figures, meta)


class ArmTraceSink(TraceSink):
    """`TraceSink` whose recordings also show the arm in 3D (same targets, same threading).

    An arm run is several loop traces (segments) joined: streamed live as one recording, the
    arm moving with the measured q; the reference arm and the efforts follow when it ends.
    With `meshes` (and the meshes installed) the arms are the model dressed in its link meshes.
    """

    joins_traces = True

    def __init__(
        self,
        target: Target | None,
        experiment: str,
        description: ArmDescription,
        meshes: bool = True,
    ) -> None:
        # Before the worker starts: it draws the arm. Built only when traces go somewhere.
        self.figures = ArmFigures.of(description, meshes and target is not None)
        super().__init__(target, experiment)

    def layout(self) -> Any:
        return blueprint()

    def log_live_start(self, rec: Any) -> None:
        log_arm_start(rec, self.figures)

    def log_live_rows(self, rec: Any, rows: dict[str, np.ndarray], start: int) -> None:
        log_rows(rec, rows, start)
        self.figures.log_motion(rec, False, rows["t"], rows["q"][:, :ARM_JOINTS], start)

    def record_run(self, run: ArmRun, meta: dict[str, Any] | None = None) -> None:
        """Hand a finished arm run to the worker (the arrays are not modified afterwards)."""
        meta = {"run": run.name, **(meta or {})}
        figures = self.figures
        self.submit(
            run.name,
            len(run.t),
            lambda rec: log_arm_run(rec, run, figures, meta),
            blueprint(),
            rest=lambda rec: log_arm_rest(rec, run, figures, meta),
        )
