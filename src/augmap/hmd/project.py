"""Project a headset mesh into a 2D layer on a map's grid (the library of ``augmap hmd project``).

``rays`` mode runs the virtual 3D LiDAR from each head pose of a path (the wearer walking and
looking around); ``full`` mode rasterises the whole mesh at once. Either way the result has the
robot map's spec (with ``--map``) or a spec covering the mesh.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import trimesh

from augmap.errors import InputError
from augmap.grid.mapio import cell_counts, write_map
from augmap.grid.render import MapPicture
from augmap.grid.spec import GridSpec
from augmap.hmd.mesh import LoadReport, estimate_floor_z, make_engine, mesh_bounds_xy
from augmap.hmd.sensor import HmdSensorConfig, VirtualLidar, full_projection
from augmap.typing import I8Array

MODES = ("rays", "full")


@dataclass(slots=True)
class ProjectResult:
    """A projected layer and how it was made.

    Attributes:
        spec: the grid.
        data: int8 [iy, ix]: trinary (-1 / 0 / 100) in full mode; in rays mode the layer's
            probabilities (0..100, -1 unknown).
        mode: ``rays`` or ``full``.
        floor_z: floor height used (mesh frame, m).
        sweeps: number of head poses cast from (rays mode).
        seconds: wall time of the projection.
        engine: ray engine used (rays mode).
    """

    spec: GridSpec
    data: I8Array
    mode: str
    floor_z: float
    sweeps: int = 0
    seconds: float = 0.0
    engine: str = ""
    head_path: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))

    def trinary(self, occupied_thresh: float = 0.65, free_thresh: float = 0.25) -> I8Array:
        """The layer as trinary ROS values under map_server-style thresholds (probabilities)."""
        if self.mode == "full":
            return self.data
        d = self.data
        out = np.full(d.shape, -1, dtype=np.int8)
        known = d >= 0
        out[known & (d < free_thresh * 100)] = 0
        out[known & (d > occupied_thresh * 100)] = 100
        return out


def grid_for_mesh(
    mesh: trimesh.Trimesh, resolution: float, margin: float | None = None
) -> GridSpec:
    """An axis-aligned spec covering the mesh's footprint (+ 2 cells unless ``margin``)."""
    if not (math.isfinite(resolution) and resolution > 0):
        raise InputError(f"resolution must be a positive number of metres, got {resolution!r}")
    m = 2 * resolution if margin is None else margin
    try:
        return GridSpec.covering(mesh_bounds_xy(mesh), resolution, margin=m)
    except InputError as e:
        name = mesh.metadata.get("file_name")
        raise type(e)(f"{name}: the mesh's footprint needs {e}" if name else str(e)) from None


def project_mesh(
    mesh: trimesh.Trimesh,
    spec: GridSpec,
    mode: str = "full",
    config: HmdSensorConfig | None = None,
    head_poses: npt.ArrayLike | None = None,
    backend: str = "auto",
    progress: Callable[[int, int], None] | None = None,
) -> ProjectResult:
    """Project ``mesh`` (z up, map frame) onto ``spec``.

    Args:
        mesh: the mesh, already in the map frame.
        spec: the output grid.
        mode: ``full`` (rasterise every triangle's part in the band) or ``rays``.
        config: sensor config (band, floor, angles); its floor_z None = estimated.
        head_poses: (N, 4, 4) head poses in the map frame (rays mode).
        backend: ray engine backend.
        progress: called as progress(done, total) after each sweep.
    """
    if mode not in MODES:
        raise InputError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    cfg = config or HmdSensorConfig()
    floor = estimate_floor_z(mesh) if cfg.floor_z is None else float(cfg.floor_z)
    t0 = time.perf_counter()
    if mode == "full":
        data = full_projection(mesh, spec, cfg.z_min, cfg.z_max, floor_z=floor)
        return ProjectResult(spec, data, mode, floor, 0, time.perf_counter() - t0)
    if head_poses is None:
        raise InputError("rays mode needs head poses (--poses)")
    poses = np.asarray(head_poses, dtype=np.float64).reshape(-1, 4, 4)
    if len(poses) == 0:
        raise InputError("rays mode needs at least one head pose")
    engine = make_engine(mesh, backend)
    lidar = VirtualLidar(spec, cfg)
    for i, h in enumerate(poses):
        lidar.observe(engine, h, floor_z=floor)
        if progress is not None:
            progress(i + 1, len(poses))
    return ProjectResult(
        spec,
        lidar.layer_int8(),
        mode,
        floor,
        len(poses),
        time.perf_counter() - t0,
        engine.name,
        poses[:, :2, 3].copy(),
    )


def write_result(
    result: ProjectResult,
    out_yaml: str | Path,
    map_mode: str = "trinary",
    title: str | None = None,
) -> tuple[Path, Path]:
    """Write the layer as a nav2 map (YAML + image) and a PNG picture; returns both paths."""
    out = Path(out_yaml)
    if out.suffix.lower() not in (".yaml", ".yml"):
        raise InputError(f"{out}: the output must be a .yaml file")
    data = result.trinary() if map_mode == "trinary" else result.data
    yaml_path = write_map(out, data, result.spec, mode=map_mode)
    png = out.with_suffix(".png")
    if map_mode == "scale":  # the map image itself is <stem>.png
        png = out.with_name(out.stem + "_view.png")
    pic = MapPicture.of_layer(result.spec, result.trinary())
    if len(result.head_path) > 1:
        pic.path(result.head_path, colour=(0, 110, 255), width=1, label="head path")
    if title:
        pic.title(title)
    pic.save(png)
    return yaml_path, png


def summary(
    result: ProjectResult, report: LoadReport | None = None, skipped_poses: int = 0
) -> dict[str, Any]:
    """JSON-ready facts about a projection."""
    counts = cell_counts(result.trinary())
    out: dict[str, Any] = {
        "mode": result.mode,
        "width": result.spec.width,
        "height": result.spec.height,
        "resolution": result.spec.resolution,
        "origin": list(result.spec.origin),
        "floor_z": result.floor_z,
        "sweeps": result.sweeps,
        "skipped_poses": skipped_poses,
        "seconds": round(result.seconds, 4),
        **counts,
    }
    if result.engine:
        out["engine"] = result.engine
    if report is not None:
        out["mesh"] = report.as_dict()
    return out
