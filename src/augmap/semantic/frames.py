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
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from augmap.errors import InputError
from augmap.grid.mapio import check_image_header
from augmap.grid.spec import GridSpec
from augmap.semantic.camera import Intrinsics, depth_from_millimetres
from augmap.semantic.fusion import FusionParams, SemanticFusion
from augmap.semantic.masks import MaskSource
from augmap.semantic.projection import MapPoints, Model, project
from augmap.streams import check_text_head, decode_text
from augmap.typing import FloatArray

_NAME = re.compile(r"^(frame-\d+)\.depth\.png$")


@dataclass(frozen=True)
class FrameFiles:
    """The files of one frame (``pose`` is None when the poses come from elsewhere)."""

    name: str
    depth: Path
    pose: Path | None
    color: Path | None


SMALL_TEXT_MAX_BYTES = 1 << 16  # a matrix or vector file is < 1 KB; larger is not one


def _small_text(p: Path, what: str) -> str:
    try:
        size = p.stat().st_size
        if size > SMALL_TEXT_MAX_BYTES:
            raise InputError(f"{p}: {size:,} bytes, too large to be a {what} file")
        raw = p.read_bytes()
        article = "an" if what[:1] in "aeiou" else "a"
        check_text_head(p, raw, f"{article} {what} file (text)")
        return raw.decode("utf-8", errors="replace")
    except OSError as e:
        raise InputError(f"{p}: cannot read the {what} file ({e.strerror})") from e


def read_matrix(path: str | Path, rows: int = 4, cols: int = 4, what: str = "matrix") -> FloatArray:
    """A whitespace-separated numeric matrix; errors name the file, line and value."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: {what} file does not exist")
    vals: list[list[float]] = []
    for lineno, line in enumerate(_small_text(p, what).splitlines(), 1):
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
    if not vals:
        raise InputError(f"{p}: the {what} file is empty; expected {rows} rows of {cols} numbers")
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
    return _rigid(read_matrix(path, what="pose"), str(path))


def _rigid(m: FloatArray, where: str) -> FloatArray:
    r = m[:3, :3]
    if np.abs(r).max() > 1.001 or not np.allclose(r @ r.T, np.eye(3), atol=1e-3):
        raise InputError(f"{where}: pose rotation is not a proper rotation matrix")
    if np.linalg.det(r) < 0:
        raise InputError(f"{where}: pose rotation is not a proper rotation matrix")
    if not np.allclose(m[3], (0, 0, 0, 1), atol=1e-6):
        raise InputError(f"{where}: pose last row must be 0 0 0 1, got {m[3].tolist()}")
    u, _, vt = np.linalg.svd(r)
    m = m.copy()
    m[:3, :3] = u @ vt
    m[3] = (0.0, 0.0, 0.0, 1.0)
    return m


def read_gravity(path: str | Path) -> FloatArray:
    """A gravity direction (3 numbers, any layout) in world coordinates, normalised."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: gravity file does not exist")
    try:
        g = np.asarray([float(v) for v in _small_text(p, "gravity").replace(",", " ").split()])
    except ValueError as e:
        raise InputError(f"{p}: gravity direction must be 3 numbers: {e}") from e
    if g.size == 3 and np.isfinite(g).all() and np.abs(g).max() > 0:
        g = g / np.abs(g).max()  # a direction: scale first so the norm cannot overflow
    n = float(np.linalg.norm(g)) if g.size == 3 and np.isfinite(g).all() else 0.0
    if g.size != 3 or not math.isfinite(n) or n < 1e-9:
        raise InputError(
            f"{p}: gravity direction must be 3 numbers, not all zero, got {g.tolist()}"
        )
    return np.asarray(g / n, dtype=np.float64)


def list_frames(folder: str | Path, need_poses: bool = True) -> list[FrameFiles]:
    """The frames of a 7-Scenes style folder, by name.

    Args:
        folder: the frames folder.
        need_poses: every frame must have its ``.pose.txt`` (else poses come from a trajectory
            file or a fixed camera, and pose files are not looked for).
    """
    d = Path(folder)
    if not d.is_dir():
        raise InputError(f"{d}: frames folder does not exist")
    out = []
    for f in sorted(d.iterdir()):
        m = _NAME.match(f.name)
        if not m:
            continue
        name = m.group(1)
        pose: Path | None = d / f"{name}.pose.txt"
        if not need_poses:
            pose = None
        elif pose is not None and not pose.is_file():
            raise InputError(
                f"{f}: no pose file {pose.name} beside it (give --poses FILE, or "
                "--camera-height/--camera-pitch for a fixed camera)"
            )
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


def read_trajectory(path: str | Path) -> list[FloatArray]:
    """Camera-to-world poses, one per line, in frame order.

    A line is one of: ``t tx ty tz qx qy qz qw`` (TUM RGB-D), ``tx ty tz qx qy qz qw``,
    12 numbers (a 3x4 matrix row by row, KITTI) or 16 (a 4x4 matrix row by row). Blank lines and
    ``#`` comments are skipped; commas may separate the numbers. Rotations are checked and
    made exactly orthonormal (see :func:`read_pose`).
    """
    from augmap.geometry import pose3_matrix

    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: poses file does not exist")
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise InputError(f"{p}: cannot read the poses file ({e.strerror})") from e
    text = decode_text(p, raw, "a poses file (text)")
    out: list[FloatArray] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        try:
            v = [float(x) for x in s.replace(",", " ").split()]
        except ValueError:
            raise InputError(f"{p}:{lineno}: not a number in pose line {s[:60]!r}") from None
        if not all(math.isfinite(x) for x in v):
            raise InputError(f"{p}:{lineno}: pose line has a non-finite number")
        if len(v) in (7, 8):
            t, q = v[-7:-4], v[-4:]
            if math.fsum(x * x for x in q) < 1e-12:
                raise InputError(f"{p}:{lineno}: the quaternion qx qy qz qw is zero")
            m = pose3_matrix(t, q)
        elif len(v) in (12, 16):
            m = np.eye(4)
            m[: len(v) // 4] = np.asarray(v).reshape(-1, 4)
        else:
            raise InputError(
                f"{p}:{lineno}: a pose line has 7 or 8 (TUM: [t] tx ty tz qx qy qz qw), 12 (3x4) "
                f"or 16 (4x4) numbers, got {len(v)}"
            )
        out.append(_rigid(m, f"{p}:{lineno}"))
    if not out:
        raise InputError(f"{p}: no poses")
    return out


def read_depth(
    path: str | Path, scale: float = 0.001, invalid: int = 65535
) -> npt.NDArray[np.float32]:
    """A 16-bit depth PNG -> float32 metres, 0 invalid.

    Args:
        path: the PNG.
        scale: metres per depth unit: 0.001 for millimetres (Kinect, 7-Scenes, most
            RealSense), 0.0002 for TUM RGB-D (1/5000), 0.00025 for a RealSense L515.
        invalid: the raw value that means no reading (besides 0).
    """
    import cv2

    p = Path(path)
    check_image_header(p, str(p))
    raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise InputError(
            f"{p}: cannot decode the depth image: it is damaged, truncated or not a PNG"
        )
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise InputError(
            f"{p}: depth image must be single-channel 16-bit, got {raw.dtype} {raw.shape}"
        )
    return depth_from_millimetres(raw, invalid, scale)


def read_color(path: str | Path) -> npt.NDArray[np.uint8]:
    """A colour image as RGB uint8."""
    import cv2

    check_image_header(Path(path), str(path))
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"{path}: cannot decode the colour image: it is damaged or truncated")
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


@dataclass(frozen=True)
class CameraSetup:
    """How a frame folder's depth and poses are to be read.

    Attributes:
        depth_scale: metres per depth unit (see :func:`read_depth`).
        depth_invalid: raw depth value meaning no reading (besides 0).
        poses: camera-to-world poses in frame order (from :func:`read_trajectory`) instead of
            the per-frame ``.pose.txt`` files.
        camera_height, camera_pitch: a camera mount (m above the floor, radians down). Without
            poses every frame is taken from this fixed camera; with poses it is the first
            frame's camera, which fixes the map frame (the floor at z = 0 below the first
            camera, x along its view).
        max_depth: depth beyond this is ignored (m).
    """

    depth_scale: float = 0.001
    depth_invalid: int = 65535
    poses: list[FloatArray] | None = None
    camera_height: float | None = None
    camera_pitch: float = 0.0
    max_depth: float = 8.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.depth_scale) and self.depth_scale > 0):
            raise InputError(f"depth scale must be > 0 metres per unit, got {self.depth_scale}")
        if not 0 <= int(self.depth_invalid) <= 65535:
            raise InputError(f"depth invalid value must be in 0..65535, got {self.depth_invalid}")
        if self.camera_height is not None and not (
            math.isfinite(self.camera_height) and self.camera_height > 0
        ):
            raise InputError(f"camera height must be > 0 m, got {self.camera_height}")
        if not (math.isfinite(self.camera_pitch) and abs(self.camera_pitch) < math.pi / 2):
            raise InputError(
                f"camera pitch must be within +-90 degrees, got {math.degrees(self.camera_pitch)}"
            )
        if not (math.isfinite(self.max_depth) and self.max_depth > 0):
            raise InputError(f"max depth must be > 0 m, got {self.max_depth}")

    @property
    def fixed_mount(self) -> FloatArray | None:
        """4x4 map <- camera optical of the fixed (or first) camera, or None."""
        if self.camera_height is None:
            return None
        from augmap.semantic.projection import camera_mount

        return camera_mount(0.0, 0.0, float(self.camera_height), pitch=float(self.camera_pitch))


def _first_shape(files: list[FrameFiles], cam: CameraSetup) -> tuple[int, int]:
    d = read_depth(files[0].depth, cam.depth_scale, cam.depth_invalid)
    return (int(d.shape[0]), int(d.shape[1]))


def project_folder(  # noqa: C901 - one pass per frame: read, align, detect, project, fuse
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
    *,
    masks: MaskSource | None = None,
    camera: CameraSetup | None = None,
    params: FusionParams | None = None,
    actions: Mapping[str, str] | None = None,
    shapes: Mapping[str, str] | None = None,
) -> ProjectionResult:
    """Project a folder of real frames into a map, as obstacle (and with masks or a detector,
    object) evidence.

    Args:
        folder: the frames (7-Scenes layout; see the module docstring).
        spec: the map grid; when None one is made covering the points at ``resolution``.
        intrinsics: the camera; read from ``camera-intrinsics.txt`` beside the frames if None.
        map_from_world: 4x4 map <- world; else from the camera mount of ``camera``, else from
            ``gravity-direction.txt`` (error if none of them is there).
        band: obstacle height band above the floor (m).
        floor: floor height in the gravity-aligned world (m); estimated when None and the
            transform was built from gravity (a given transform or camera mount puts z = 0 on
            the floor already).
        model: projection model.
        stride: project every stride-th pixel row/column.
        every, max_frames: take every n-th frame, at most this many.
        detector: an optional :class:`~augmap.semantic.detectors.Detector` run on each frame
            (with ``masks``, the frame carries the instance image, so
            :class:`~augmap.semantic.detectors.GroundTruthDetector` works on labelled data).
        progress: show progress on stderr (:class:`augmap.progress.Progress`).
        color_intrinsics, color_from_depth: when the colour camera differs from the depth
            camera (its intrinsics, and the 4x4 colour <- depth extrinsics), each depth image
            is aligned to colour (:func:`~augmap.semantic.camera.align_depth_to_color`) before
            fusion, so masks and depth share pixels. The poses stay those of the depth camera.
        masks: per-frame masks (:mod:`augmap.semantic.masks`); without a detector their
            detections are fused as they are.
        camera: depth units, poses from a trajectory or a fixed mount, max depth.
        params: fusion parameters (``band``, ``model``, ``stride`` and ``max_range`` are taken
            from the arguments above and ``camera``).
        actions: class -> action overrides for the fusion.
        shapes: class -> footprint shape overrides (rectangle, hull, cells).
    """
    from dataclasses import replace as dc_replace

    from augmap.geometry import pose3_inverse
    from augmap.semantic.camera import align_depth_to_color
    from augmap.semantic.detectors import RGBDFrame

    cam = camera or CameraSetup()
    d = Path(folder)
    mount = cam.fixed_mount
    static = cam.poses is None and mount is not None
    all_files = list_frames(d, need_poses=cam.poses is None and not static)
    if cam.poses is not None and len(cam.poses) != len(all_files):
        raise InputError(
            f"{d}: {len(all_files)} frames but {len(cam.poses)} poses in the poses file "
            "(one pose per frame, in frame order)"
        )
    take = list(range(len(all_files)))[:: max(1, int(every))]
    if max_frames is not None:
        take = take[: max(1, int(max_frames))]
    files = [all_files[i] for i in take]
    if intrinsics is None:
        ip = find_beside(d, "camera-intrinsics.txt")
        if ip is None:
            raise InputError(f"{d}: no camera-intrinsics.txt beside the frames; pass --intrinsics")
        h0, w0 = _first_shape(files, cam)
        intrinsics = Intrinsics.from_file(ip, w0, h0)
    if static:
        assert mount is not None
        poses = [np.eye(4) for _ in files]
    elif cam.poses is not None:
        poses = [np.asarray(cam.poses[i], dtype=np.float64) for i in take]
    else:
        poses = [read_pose(f.pose) for f in files if f.pose is not None]
    auto_floor = False
    if map_from_world is not None:
        t = np.asarray(map_from_world, dtype=np.float64)
    elif mount is not None:
        t = mount if static else mount @ pose3_inverse(poses[0])
    else:
        gp = find_beside(d, "gravity-direction.txt")
        if gp is None:
            raise InputError(
                f"{d}: no gravity-direction.txt beside the frames; pass --transform, or "
                "--camera-height (and --camera-pitch) for the first camera"
            )
        t = gravity_transform(read_gravity(gp), poses[0][:3, 2])
        auto_floor = floor is None

    def depth_of(f: FrameFiles) -> npt.NDArray[np.float32]:
        dep = read_depth(f.depth, cam.depth_scale, cam.depth_invalid)
        if dep.shape != intrinsics.shape:
            raise InputError(
                f"{f.depth}: depth size {dep.shape[1]}x{dep.shape[0]} != intrinsics size "
                f"{intrinsics.width}x{intrinsics.height}"
            )
        dep[dep > cam.max_depth] = 0.0
        return dep

    fl = float(floor or 0.0)
    if auto_floor or spec is None:  # first pass: the floor height and the extent
        heights = []
        lo: list[float] = [math.inf, math.inf]
        hi: list[float] = [-math.inf, -math.inf]
        for f, pose in zip(files, poses, strict=True):
            pts = _frame_points(depth_of(f), intrinsics, t @ pose, model, 8)
            if len(pts):
                heights.append(pts.z)
                lo = [min(lo[0], float(pts.xy[:, 0].min())), min(lo[1], float(pts.xy[:, 1].min()))]
                hi = [max(hi[0], float(pts.xy[:, 0].max())), max(hi[1], float(pts.xy[:, 1].max()))]
        if not heights:
            raise InputError(f"{d}: no valid depth in any frame")
        if auto_floor:
            fl = estimate_floor(np.concatenate(heights))
        if spec is None:
            spec = GridSpec.covering((lo[0], lo[1], hi[0], hi[1]), resolution, margin=0.25)
    shift = np.eye(4)
    shift[2, 3] = -fl
    t = shift @ t
    base = params or FusionParams()
    fparams = dc_replace(
        base, band=band, model=model, stride=stride, max_range=min(base.max_range, cam.max_depth)
    )
    fusion = SemanticFusion(spec, fparams, actions=actions, shapes=shapes)
    total = 0
    from augmap.progress import Progress

    prog = Progress("semantic project", total=len(files), unit="frames", enabled=progress)
    prog.start()
    align = color_intrinsics is not None or color_from_depth is not None
    ck = color_intrinsics or intrinsics
    cfd = np.eye(4) if color_from_depth is None else np.asarray(color_from_depth, dtype=np.float64)
    depth_from_color = pose3_inverse(cfd)
    cons = []
    n_masks = 0
    prev: tuple[npt.NDArray[np.float32], FloatArray] | None = None
    try:
        for i, f in enumerate(files):
            raw = depth_of(f)
            cam_t = t @ poses[i]
            if prev is not None:
                c = frame_consistency(
                    prev[0], prev[1], raw, cam_t, intrinsics, band, model, stride=4
                )
                if c["shared"] > 0:
                    cons.append(c)
            prev = (raw, cam_t)
            dep = raw
            pose_c = cam_t
            if align:
                dep = align_depth_to_color(raw, intrinsics, ck, cfd)
                pose_c = cam_t @ depth_from_color
            fm = masks.for_frame(f.name, ck.shape) if masks is not None else None
            n_masks += fm is not None
            dets = []
            if detector is not None:
                color = read_color(f.color) if f.color is not None else None
                frame = RGBDFrame(
                    color=color,
                    depth=dep,
                    instance=fm.instance if fm is not None else None,
                    classes=fm.classes if fm is not None else {},
                    stamp=float(i),
                )
                dets = detector.detect(frame)
            elif fm is not None:
                dets = fm.detections
            upd = fusion.integrate(dep, dets, ck, pose_c, None, stamp=float(take[i]))
            total += upd.points
            prog.update(i + 1)
    except BaseException:
        prog.close(failed=True)
        raise
    prog.close()
    if masks is not None and n_masks == 0:
        raise InputError(
            f"{d}: the masks match none of the {len(files)} frames (names like "
            f"{files[0].name}.png, or COCO file_name {files[0].name}.color.jpg)"
        )
    stats: dict[str, Any] = {
        "frames": len(files),
        "points": total,
        "floor_m": fl,
        "map_from_world": t.tolist(),
        "intrinsics": intrinsics.to_dict(),
        "aligned_to_color": align,
        "band": list(band),
        "model": model,
        "depth_scale": cam.depth_scale,
        "observed_cells": int(np.count_nonzero(fusion.hits)),
    }
    if masks is not None:
        stats["frames_with_masks"] = n_masks
    if cons:
        stats["consecutive_consistency"] = {
            "pairs": len(cons),
            "median_m": float(np.median([c["median_m"] for c in cons])),
            "p90_m": float(np.median([c["p90_m"] for c in cons])),
        }
    return ProjectionResult(fusion, t, fl, len(files), total, stats)
