"""Real RGB-D frame folders (the 7-Scenes layout) and projecting them into a map.

A folder holds ``frame-XXXXXX.color.png|jpg``, ``frame-XXXXXX.depth.png`` (16-bit millimetres,
0 and 65535 invalid) and ``frame-XXXXXX.pose.txt`` (4x4 camera-to-world, metres), optionally with
``camera-intrinsics.txt`` and ``gravity-direction.txt`` beside it (or one folder up).

The 7-Scenes world frame is not gravity-aligned: :func:`gravity_transform` builds map <- world
that turns the measured gravity direction into -z (REP 103: z up), heads the map x axis along
the first camera's horizontal view direction, and :func:`estimate_floor` puts z = 0 on the floor,
so the obstacle height band means heights above the floor.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from augmap.errors import InputError
from augmap.grid.spec import GridSpec
from augmap.semantic.camera import Intrinsics, depth_from_millimetres
from augmap.semantic.fusion import FusionParams, SemanticFusion
from augmap.semantic.projection import MapPoints, Model, project

FloatArray = npt.NDArray[np.float64]
_NAME = re.compile(r"^(frame-\d+)\.depth\.png$")


@dataclass(frozen=True)
class FrameFiles:
    """The files of one frame."""

    name: str
    depth: Path
    pose: Path
    color: Path | None


def read_matrix(path: str | Path, rows: int = 4, cols: int = 4, what: str = "matrix") -> FloatArray:
    """A whitespace-separated numeric matrix; errors name the file, line and value."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: {what} file does not exist")
    vals: list[list[float]] = []
    for lineno, line in enumerate(p.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        try:
            row = [float(v) for v in s.replace(",", " ").split()]
        except ValueError as e:
            raise InputError(f"{p}:{lineno}: not a number in {what} row {s!r}") from e
        if len(row) != cols:
            raise InputError(f"{p}:{lineno}: {what} row has {len(row)} numbers, expected {cols}")
        vals.append(row)
    if len(vals) != rows:
        raise InputError(f"{p}: {what} has {len(vals)} rows, expected {rows}")
    m = np.asarray(vals, dtype=np.float64)
    if not np.isfinite(m).all():
        raise InputError(f"{p}: {what} has non-finite values")
    return m


def read_pose(path: str | Path) -> FloatArray:
    """A 4x4 camera-to-world pose.

    The rotation must be orthonormal to 1e-3 (7-Scenes poses are, to about 1e-4); it is
    replaced by the nearest rotation matrix (SVD) so transforms stay rigid.
    """
    m = read_matrix(path, what="pose")
    r = m[:3, :3]
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-3) or np.linalg.det(r) < 0:
        raise InputError(f"{path}: pose rotation is not a proper rotation matrix")
    if not np.allclose(m[3], (0, 0, 0, 1), atol=1e-6):
        raise InputError(f"{path}: pose last row must be 0 0 0 1, got {m[3].tolist()}")
    u, _, vt = np.linalg.svd(r)
    m[:3, :3] = u @ vt
    m[3] = (0.0, 0.0, 0.0, 1.0)
    return m


def read_gravity(path: str | Path) -> FloatArray:
    """A gravity direction (3 numbers, any layout) in world coordinates, normalised."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: gravity file does not exist")
    try:
        g = np.asarray([float(v) for v in p.read_text().replace(",", " ").split()])
    except ValueError as e:
        raise InputError(f"{p}: gravity direction must be 3 numbers: {e}") from e
    n = float(np.linalg.norm(g)) if g.size == 3 else 0.0
    if g.size != 3 or not math.isfinite(n) or n < 1e-9:
        raise InputError(
            f"{p}: gravity direction must be 3 numbers, not all zero, got {g.tolist()}"
        )
    return np.asarray(g / n, dtype=np.float64)


def list_frames(folder: str | Path) -> list[FrameFiles]:
    """The frames of a 7-Scenes style folder, by name."""
    d = Path(folder)
    if not d.is_dir():
        raise InputError(f"{d}: frames folder does not exist")
    out = []
    for f in sorted(d.iterdir()):
        m = _NAME.match(f.name)
        if not m:
            continue
        name = m.group(1)
        pose = d / f"{name}.pose.txt"
        if not pose.is_file():
            raise InputError(f"{f}: no pose file {pose.name} beside it")
        color = next(
            (
                d / f"{name}.color.{e}"
                for e in ("png", "jpg", "jpeg")
                if (d / f"{name}.color.{e}").is_file()
            ),
            None,
        )
        out.append(FrameFiles(name, f, pose, color))
    if not out:
        raise InputError(f"{d}: no frame-XXXXXX.depth.png files")
    return out


def read_depth(
    path: str | Path, scale: float = 0.001, invalid: int = 65535
) -> npt.NDArray[np.float32]:
    """A 16-bit depth PNG (millimetres by default) -> float32 metres, 0 invalid."""
    import cv2

    p = Path(path)
    raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise InputError(f"{p}: cannot read depth image")
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise InputError(
            f"{p}: depth image must be single-channel 16-bit, got {raw.dtype} {raw.shape}"
        )
    return depth_from_millimetres(raw, invalid, scale)


def read_color(path: str | Path) -> npt.NDArray[np.uint8]:
    """A colour image as RGB uint8."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"{path}: cannot read colour image")
    return np.ascontiguousarray(img[:, :, ::-1])


def find_beside(folder: Path, name: str) -> Path | None:
    """``name`` in the folder or its parent."""
    for c in (folder / name, folder.parent / name):
        if c.is_file():
            return c
    return None


def gravity_transform(gravity: npt.ArrayLike, forward: npt.ArrayLike | None = None) -> FloatArray:
    """4x4 map <- world rotating ``gravity`` (world coordinates) onto -z.

    The map x axis is ``forward`` (e.g. the first camera's optical z axis in the world)
    projected on the horizontal plane; without it, any horizontal axis. No translation.
    """
    g = np.asarray(gravity, dtype=np.float64).reshape(3)
    up = -g / np.linalg.norm(g)
    f = (
        np.asarray(forward, dtype=np.float64).reshape(3)
        if forward is not None
        else np.array([1.0, 0, 0])
    )
    x = f - (f @ up) * up
    if np.linalg.norm(x) < 1e-6:
        x = np.array([0.0, 0.0, 1.0]) - up[2] * up
        if np.linalg.norm(x) < 1e-6:
            x = np.array([1.0, 0.0, 0.0]) - up[0] * up
    x /= np.linalg.norm(x)
    y = np.cross(up, x)
    m = np.eye(4)
    m[:3, :3] = np.stack([x, y, up])  # rows: the map axes in world coordinates
    return m


def estimate_floor(heights: npt.ArrayLike, percentile: float = 0.5) -> float:
    """Floor height: a low percentile of the observed point heights (m).

    Robust to a few points below the floor (depth noise, reflections); needs the floor to be
    visible in some frames, which is the case for a camera carried or driven through a room.
    """
    h = np.asarray(heights, dtype=np.float64)
    h = h[np.isfinite(h)]
    if h.size == 0:
        raise InputError("no valid depth to estimate the floor height from")
    return float(np.percentile(h, percentile))


@dataclass
class ProjectionResult:
    """What :func:`project_folder` produced."""

    fusion: SemanticFusion
    map_from_world: FloatArray
    floor: float
    frames: int
    points: int
    stats: dict[str, Any] = field(default_factory=dict)


def _frame_points(
    depth: npt.NDArray[np.float32],
    intr: Intrinsics,
    t: FloatArray,
    model: Model,
    stride: int,
    band: tuple[float, float] | None = None,
) -> MapPoints:
    return project(depth, intr, t, None, model, band, None, stride)


def frame_consistency(
    depth_a: npt.NDArray[np.float32],
    map_from_cam_a: FloatArray,
    depth_b: npt.NDArray[np.float32],
    map_from_cam_b: FloatArray,
    intr: Intrinsics,
    band: tuple[float, float],
    model: Model = "pinhole",
    stride: int = 2,
    occlusion_tolerance: float = 0.05,
) -> dict[str, float]:
    """How well two overlapping frames agree in the map.

    The band points of A that B also sees (they project inside B's image in front of B's
    depth surface within ``occlusion_tolerance``) are compared with B's band points: the
    horizontal distance to the nearest of them.

    Returns:
        ``shared`` (number of A points seen by B), ``median_m``, ``p90_m``, ``mean_m``.
    """
    from scipy.spatial import cKDTree

    from augmap.geometry import pose3_inverse

    pa = _frame_points(depth_a, intr, map_from_cam_a, model, stride, band)
    pb = _frame_points(depth_b, intr, map_from_cam_b, model, stride, band)
    if len(pa) == 0 or len(pb) == 0:
        return {"shared": 0.0, "median_m": math.nan, "p90_m": math.nan, "mean_m": math.nan}
    xyz = np.column_stack([pa.xy, pa.z])
    cam_b = pose3_inverse(map_from_cam_b)
    q = xyz @ cam_b[:3, :3].T + cam_b[:3, 3]
    front = q[:, 2] > 0.1
    u = np.full(len(q), -1, dtype=np.int64)
    v = np.full(len(q), -1, dtype=np.int64)
    u[front] = np.rint(intr.fx * q[front, 0] / q[front, 2] + intr.cx).astype(np.int64)
    v[front] = np.rint(intr.fy * q[front, 1] / q[front, 2] + intr.cy).astype(np.int64)
    inside = front & (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
    db = np.zeros(len(q))
    db[inside] = depth_b[v[inside], u[inside]]
    visible = inside & (db > 0) & (np.abs(db - q[:, 2]) <= occlusion_tolerance)
    if not visible.any():
        return {"shared": 0.0, "median_m": math.nan, "p90_m": math.nan, "mean_m": math.nan}
    dist, _ = cKDTree(pb.xy).query(pa.xy[visible])
    return {
        "shared": float(visible.sum()),
        "median_m": float(np.median(dist)),
        "p90_m": float(np.percentile(dist, 90)),
        "mean_m": float(dist.mean()),
    }


def project_folder(
    folder: str | Path,
    spec: GridSpec | None = None,
    intrinsics: Intrinsics | None = None,
    map_from_world: FloatArray | None = None,
    band: tuple[float, float] = (0.05, 2.0),
    floor: float | None = None,
    model: Model = "pinhole",
    stride: int = 2,
    resolution: float = 0.05,
    every: int = 1,
    max_frames: int | None = None,
    detector: Any = None,
    progress: bool = False,
    color_intrinsics: Intrinsics | None = None,
    color_from_depth: FloatArray | None = None,
) -> ProjectionResult:
    """Project a folder of real frames into a map, as obstacle (and with a detector, object)
    evidence.

    Args:
        folder: the frames (7-Scenes layout).
        spec: the map grid; when None one is made covering the points at ``resolution``.
        intrinsics: the camera; read from ``camera-intrinsics.txt`` beside the frames if None.
        map_from_world: 4x4 map <- world; built from ``gravity-direction.txt`` if None (error if
            neither is there).
        band: obstacle height band above the floor (m).
        floor: floor height in the gravity-aligned world (m); estimated when None and the
            transform was built from gravity (a given transform is taken to put z = 0 on the
            floor already).
        model: projection model.
        stride: project every stride-th pixel row/column.
        every, max_frames: take every n-th frame, at most this many.
        detector: an optional :class:`~augmap.semantic.detectors.Detector`; without one every
            valid depth point in the band is obstacle evidence only.
        progress: show a rich progress bar.
        color_intrinsics, color_from_depth: when the colour camera differs from the depth
            camera (its intrinsics, and the 4x4 colour <- depth extrinsics), each depth image
            is aligned to colour (:func:`~augmap.semantic.camera.align_depth_to_color`) before
            fusion, so detection masks and depth share pixels. The poses stay those of the
            depth camera.
    """
    from augmap.geometry import pose3_inverse
    from augmap.semantic.camera import align_depth_to_color
    from augmap.semantic.detectors import RGBDFrame

    d = Path(folder)
    files = list_frames(d)[:: max(1, int(every))]
    if max_frames is not None:
        files = files[: max(1, int(max_frames))]
    if intrinsics is None:
        ip = find_beside(d, "camera-intrinsics.txt")
        if ip is None:
            raise InputError(f"{d}: no camera-intrinsics.txt beside the frames; pass --intrinsics")
        first = read_depth(files[0].depth)
        intrinsics = Intrinsics.from_file(ip, first.shape[1], first.shape[0])
    poses = [read_pose(f.pose) for f in files]
    if map_from_world is None:
        gp = find_beside(d, "gravity-direction.txt")
        if gp is None:
            raise InputError(f"{d}: no gravity-direction.txt beside the frames; pass --transform")
        t = gravity_transform(read_gravity(gp), poses[0][:3, 2])
        auto_floor = floor is None
    else:
        t = np.asarray(map_from_world, dtype=np.float64)
        auto_floor = False
    depths: list[npt.NDArray[np.float32]] = []
    heights = []
    lo: list[float] = [math.inf, math.inf]
    hi: list[float] = [-math.inf, -math.inf]
    for f, pose in zip(files, poses, strict=True):
        dep = read_depth(f.depth)
        if dep.shape != intrinsics.shape:
            raise InputError(
                f"{f.depth}: depth size {dep.shape[::-1]} != intrinsics size "
                f"{intrinsics.shape[::-1]}"
            )
        depths.append(dep)
        pts = _frame_points(dep, intrinsics, t @ pose, model, 8)
        if len(pts):
            heights.append(pts.z)
            lo = [min(lo[0], float(pts.xy[:, 0].min())), min(lo[1], float(pts.xy[:, 1].min()))]
            hi = [max(hi[0], float(pts.xy[:, 0].max())), max(hi[1], float(pts.xy[:, 1].max()))]
    if not heights:
        raise InputError(f"{d}: no valid depth in any frame")
    fl = estimate_floor(np.concatenate(heights)) if auto_floor else float(floor or 0.0)
    shift = np.eye(4)
    shift[2, 3] = -fl
    t = shift @ t
    if spec is None:
        spec = GridSpec.covering((lo[0], lo[1], hi[0], hi[1]), resolution, margin=0.25)
    fusion = SemanticFusion(spec, FusionParams(band=band, model=model, stride=stride))
    total = 0
    iterator: Any = range(len(files))
    prog = None
    if progress:
        from rich.progress import Progress

        prog = Progress(transient=True)
        prog.start()
        task = prog.add_task("projecting frames", total=len(files))
    align = color_intrinsics is not None or color_from_depth is not None
    ck = color_intrinsics or intrinsics
    cfd = np.eye(4) if color_from_depth is None else np.asarray(color_from_depth, dtype=np.float64)
    depth_from_color = pose3_inverse(cfd)
    try:
        for i in iterator:
            dep = depths[i]
            cam = t @ poses[i]
            if align:
                dep = align_depth_to_color(dep, intrinsics, ck, cfd)
                cam = cam @ depth_from_color
            dets = []
            if detector is not None:
                color = read_color(files[i].color) if files[i].color is not None else None
                dets = detector.detect(RGBDFrame(color=color, depth=dep))
            upd = fusion.integrate(dep, dets, ck, cam, None, stamp=float(i))
            total += upd.points
            if prog is not None:
                prog.advance(task)
    finally:
        if prog is not None:
            prog.stop()
    cons = []
    for i in range(len(files) - 1):
        c = frame_consistency(
            depths[i],
            t @ poses[i],
            depths[i + 1],
            t @ poses[i + 1],
            intrinsics,
            band,
            model,
            stride=4,
        )
        if c["shared"] > 0:
            cons.append(c)
    stats: dict[str, Any] = {
        "frames": len(files),
        "points": total,
        "floor_m": fl,
        "map_from_world": t.tolist(),
        "intrinsics": intrinsics.to_dict(),
        "aligned_to_color": align,
        "band": list(band),
        "model": model,
        "observed_cells": int(np.count_nonzero(fusion.hits)),
    }
    if cons:
        stats["consecutive_consistency"] = {
            "pairs": len(cons),
            "median_m": float(np.median([c["median_m"] for c in cons])),
            "p90_m": float(np.median([c["p90_m"] for c in cons])),
        }
    return ProjectionResult(fusion, t, fl, len(files), total, stats)
