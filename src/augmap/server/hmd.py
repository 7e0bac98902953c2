"""The headset as the server sees it: its spatial mesh, its alignment to the map, its sweeps.

The headset uploads its mesh (``POST /api/hmd/mesh``), aligns itself once by looking at the
marker on the robot (``POST /api/alignment``), then streams head poses (``POST /api/hmd/pose`` or
the rosbridge topic ``/hmd/pose``). Each pose moves the wearer on the map; while the alignment is
tracking and a mesh is loaded, it also runs one virtual-LiDAR sweep (:mod:`augmap.hmd.sensor`)
whose layer replaces the session's HMD layer. The pose may be given in the map frame (then the
head pose in the headset frame is recovered through the alignment) or in the headset's own frame.

Everything here runs on the session thread (see :class:`augmap.server.app.SessionRunner`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from augmap.errors import InputError, StateError
from augmap.geometry import Pose2, pose2_to_pose3, pose3_inverse, pose3_matrix
from augmap.grid.spec import GridSpec
from augmap.typing import FloatArray

if TYPE_CHECKING:
    import trimesh

    from augmap.hmd.mesh import RayEngine
    from augmap.hmd.sensor import HmdMapper, HmdSensorConfig

MAP_FRAMES = ("map", "")


def parse_matrix(v: Any, field: str) -> FloatArray:
    """A 4x4 rigid transform from JSON; InputError names ``field``."""
    try:
        m = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"field '{field}': expected a 4x4 matrix of numbers") from None
    if m.shape != (4, 4):
        raise InputError(f"field '{field}': expected a 4x4 matrix, got shape {list(m.shape)}")
    if not np.isfinite(m).all():
        raise InputError(f"field '{field}': matrix entries must be finite")
    if not np.allclose(m[3], [0, 0, 0, 1], atol=1e-6):
        raise InputError(f"field '{field}': last row must be [0, 0, 0, 1], got {m[3].tolist()}")
    return m


def _num(d: dict[str, Any], key: str, where: str, default: float | None = None) -> float:
    if key not in d:
        if default is None:
            raise InputError(f"{where}: missing field '{key}'")
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
        raise InputError(f"{where}: field '{key}': expected a finite number, got {v!r}")
    return float(v)


def parse_planar(d: Any, where: str) -> Pose2:
    """A planar pose from a JSON object ``{x, y, yaw}`` (m, rad); InputError names ``where``."""
    if not isinstance(d, dict):
        raise InputError(f"{where}: expected {{x, y, yaw}}, got {d!r}")
    extra = set(d) - {"x", "y", "yaw"}
    if extra:
        raise InputError(f"{where}: unknown fields {sorted(extra)}")
    return Pose2(_num(d, "x", where), _num(d, "y", where), _num(d, "yaw", where))


class HmdBridge:
    """Mesh, alignment and virtual LiDAR of one headset.

    Args:
        config: the virtual LiDAR's parameters (``augmap.hmd.sensor.HmdSensorConfig``).
        marker_on_robot: 4x4 pose of the marker in the robot's base frame.
    """

    def __init__(
        self, config: HmdSensorConfig | None = None, marker_on_robot: npt.ArrayLike | None = None
    ) -> None:
        from augmap.hmd.alignment import HmdAlignment
        from augmap.hmd.sensor import HmdSensorConfig

        self.config = config or HmdSensorConfig(heading_cone=math.radians(90.0))
        self.alignment = HmdAlignment(marker_on_robot=marker_on_robot)
        self.mapper: HmdMapper | None = None
        self.engine: RayEngine | None = None
        self.mesh_info: dict[str, Any] | None = None
        self.mesh: trimesh.Trimesh | None = None  # the last mesh given (viewers draw it)

    def status(self) -> dict[str, Any]:
        """The headset's state for the API: alignment state and pose, mesh info, sweeps so far."""
        cur = self.alignment.current
        return {
            "state": self.alignment.state.value,
            "reason": self.alignment.reason,
            "alignment": cur.as_dict() if cur is not None else None,
            "mesh": self.mesh_info,
            "sweeps": len(self.mapper.observations) if self.mapper is not None else 0,
        }

    # -- mesh --
    def set_mesh(self, mesh: trimesh.Trimesh, spec: GridSpec) -> dict[str, Any]:
        """Use a new spatial mesh (a new mapper when the grid changed); returns its load info."""
        from augmap.hmd.mesh import make_engine
        from augmap.hmd.sensor import HmdMapper

        self.engine = make_engine(mesh)
        self.mesh = mesh
        if self.mapper is None or self.mapper.spec != spec:
            self.mapper = HmdMapper(spec, self.engine, self.alignment, self.config)
        else:
            self.mapper.set_engine(self.engine)
        self.mesh_info = {
            "vertices": int(len(mesh.vertices)),
            "faces": int(len(mesh.faces)),
            "bounds": np.asarray(mesh.bounds).tolist(),
        }
        return self.mesh_info

    # -- alignment --
    def align(self, body: Any, robot_pose: Pose2 | None) -> dict[str, Any]:
        """``{"marker_in_hmd": 4x4[, "robot_pose": {x, y, yaw}]}``, ``{"manual": {x, y, yaw,
        z}}`` or ``{"lost": "reason"}``."""
        if not isinstance(body, dict):
            raise InputError("alignment: expected a JSON object")
        keys = set(body)
        if "marker_in_hmd" in body:
            extra = keys - {"marker_in_hmd", "robot_pose", "stamp", "new_epoch"}
            if extra:
                raise InputError(f"alignment: unknown fields {sorted(extra)}")
            marker = parse_matrix(body["marker_in_hmd"], "marker_in_hmd")
            rp = body.get("robot_pose")
            robot = parse_planar(rp, "alignment.robot_pose") if rp is not None else robot_pose
            if robot is None:
                raise StateError(
                    "alignment: no robot pose yet; send 'robot_pose' with the sighting"
                )
            self.alignment.from_marker(marker, robot)
        elif "manual" in body:
            if keys - {"manual"}:
                raise InputError(f"alignment: unknown fields {sorted(keys - {'manual'})}")
            m = body["manual"]
            if not isinstance(m, dict) or set(m) - {"x", "y", "yaw", "z"}:
                raise InputError("alignment.manual: expected {x, y, yaw[, z]}")
            self.alignment.set_manual(
                _num(m, "x", "alignment.manual"),
                _num(m, "y", "alignment.manual"),
                _num(m, "yaw", "alignment.manual"),
                _num(m, "z", "alignment.manual", 0.0),
            )
        elif "lost" in body:
            reason = body["lost"]
            if not isinstance(reason, str):
                raise InputError(
                    f"alignment: field 'lost': expected a reason string, got {reason!r}"
                )
            self.alignment.mark_lost(reason[:200] or "the headset reported lost tracking")
        else:
            raise InputError("alignment: expected 'marker_in_hmd', 'manual' or 'lost'")
        return self.status()

    # -- poses and sweeps --
    def head_in_map(self, head: FloatArray, frame: str) -> FloatArray:
        """4x4 map <- head from a head pose given in ``frame`` ("map" or the headset's)."""
        if frame in MAP_FRAMES:
            return head
        return np.asarray(self.alignment.transform() @ head, dtype=np.float64)

    def sweep(self, head_map: FloatArray, spec: GridSpec) -> npt.NDArray[np.int8] | None:
        """One virtual-LiDAR sweep from a head pose in the map frame; the new HMD layer, or
        None when there is no mesh or the alignment is not tracking (nothing to map)."""
        if self.mapper is None or not self.alignment.tracking:
            return None
        if self.mapper.spec != spec:
            from augmap.hmd.sensor import HmdMapper

            old = self.mapper
            self.mapper = HmdMapper(spec, old.engines[0], self.alignment, self.config)
            self.mapper.engines = list(old.engines)
            self.mapper.observations = list(old.observations)
            self.mapper.corrections = dict(old.corrections)
            self.mapper.rebuild()
        head_hmd = pose3_inverse(self.alignment.transform()) @ head_map
        win = self.mapper.observe(head_hmd)
        if win.empty:
            return None
        return np.asarray(self.mapper.layer_int8(), dtype=np.int8)


def head_matrix(
    pose: Pose2, z: float, quat: tuple[float, float, float, float] | None = None
) -> FloatArray:
    """4x4 head pose from a planar pose and a height (or a full quaternion, x y z w)."""
    if quat is None:
        return pose2_to_pose3(pose, z)
    return pose3_matrix((pose.x, pose.y, z), quat)
