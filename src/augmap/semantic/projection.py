"""Depth pixels -> map points: the paper's pixel-to-angle model and exact pinhole back-projection.

Frames: the camera optical frame is z forward, x right, y down; ``mount`` is the 4x4 transform
base_link <- camera optical frame (:func:`camera_mount` builds it from x, y, z, roll, pitch, yaw
of the camera body, REP 103); the robot pose is a :class:`~augmap.geometry.Pose2` map <- base_link
with base_link on the floor (z = 0), so a map point's z is its height above the floor.

Two models turn a pixel (u, v) with depth D into a point:

- **pinhole** (exact): X = (u - cx) D / fx, Y = (v - cy) D / fy, Z = D.
- **angle** (Chiang & Huang 2026): A_X = FOV_X / I_X, A_Y = FOV_Y / I_Y (radians per pixel);
  theta = (u - u_c) A_X, phi = (v - v_c) A_Y; R = D cos(phi) is the horizontal range and
  (R, theta) the polar point around the camera; the height below the camera is D sin(phi).
  For a level camera this is exactly the paper's placement; a tilted mount rotates the same
  point. The model is linear in angle and reads D as a range along the ray, while depth cameras
  give z-depth, so it errs towards the image edges: :func:`model_error_profile` measures how much.

Points are kept only inside the obstacle height band [zmin, zmax] (map z) when a band is given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
import numpy.typing as npt
from numba import njit

from augmap.errors import InputError
from augmap.geometry import Pose2, pose2_to_pose3, pose3_matrix
from augmap.semantic.camera import Intrinsics
from augmap.typing import FloatArray, IntArray

Model = Literal["pinhole", "angle"]
MODELS: tuple[str, ...] = ("pinhole", "angle")

# camera_link (x forward, y left, z up) <- optical (z forward, x right, y down)
LINK_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


class _HasMatrix(Protocol):
    def matrix(self) -> npt.ArrayLike: ...


PoseLike = Pose2 | npt.ArrayLike


@dataclass(frozen=True)
class MapPoints:
    """Projected depth pixels.

    Attributes:
        xy: (N, 2) float64 map-frame metres.
        z: (N,) float64 height in the map frame (m).
        pixel: (N,) int64 flat index v * W + u of the source pixel (to look masks up).
        origin: (3,) the camera's optical centre in the map frame.
    """

    xy: FloatArray
    z: FloatArray
    pixel: IntArray
    origin: FloatArray

    def __len__(self) -> int:
        return int(self.z.shape[0])

    def select(self, keep: npt.NDArray[np.bool_]) -> MapPoints:
        """The points where ``keep`` is True."""
        return MapPoints(self.xy[keep], self.z[keep], self.pixel[keep], self.origin)

    def in_band(self, band: tuple[float, float]) -> MapPoints:
        """The points whose height lies in ``band`` (zmin, zmax; m, inclusive)."""
        zmin, zmax = band
        return self.select((self.z >= zmin) & (self.z <= zmax))


def camera_mount(
    x: float = 0.0,
    y: float = 0.0,
    z: float = 0.0,
    roll: float = 0.0,
    pitch: float = 0.0,
    yaw: float = 0.0,
) -> FloatArray:
    """4x4 base_link <- camera optical frame from the camera body's pose on the robot.

    (x, y, z) metres and roll, pitch, yaw radians of the camera body (x forward, y left, z up)
    in base_link, as a URDF joint gives them; positive pitch looks down.
    """
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    m = np.eye(4)
    m[:3, :3] = rz @ ry @ rx @ LINK_FROM_OPTICAL
    m[:3, 3] = (x, y, z)
    return m


def _as_matrix(m: object, what: str) -> FloatArray:
    if hasattr(m, "matrix") and callable(m.matrix):
        m = m.matrix()
    a = np.asarray(m, dtype=np.float64)
    if a.shape != (4, 4) or not np.isfinite(a).all():
        raise InputError(f"{what} must be a finite 4x4 transform, got shape {a.shape}")
    return a


def map_from_camera(
    pose: PoseLike | _HasMatrix, mount: npt.ArrayLike | _HasMatrix | None = None
) -> FloatArray:
    """4x4 map <- camera optical frame from a robot pose (Pose2 or 4x4 map <- base) and a mount.

    Without a mount, a 4x4 ``pose`` is taken as map <- camera optical directly (e.g. a
    7-Scenes camera-to-world pose composed with the world -> map transform).
    """
    t = pose2_to_pose3(pose) if isinstance(pose, Pose2) else _as_matrix(pose, "pose")
    if mount is None:
        if isinstance(pose, Pose2):
            raise InputError("a Pose2 robot pose needs the camera mount (base_link <- optical)")
        return t
    return np.asarray(t @ _as_matrix(mount, "mount"), dtype=np.float64)


@njit(cache=True)
def ray_terms(
    model: int, p: npt.NDArray[np.float64], w: int, h: int, stride: int
) -> tuple[
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
]:
    """Per-column and per-row ray terms, the same arithmetic as per pixel but done once.

    ``p`` = (a0, a1, cx, cy): pinhole (fx, fy, cx, cy) for ``model`` 0, the angle model's
    radians per pixel for 1. Columns are u = j * stride. Returns (ca, cb, ra, rb): pinhole
    (u - cx) / fx, 0, (v - cy) / fy, 0; angle sin / cos of theta and cos / sin of phi.
    """
    a0, a1, cx, cy = p[0], p[1], p[2], p[3]
    nu = (w + stride - 1) // stride
    ca = np.empty(nu)
    cb = np.empty(nu)
    ra = np.empty(h)
    rb = np.empty(h)
    for j in range(nu):
        u = j * stride
        if model == 0:
            ca[j] = (u - cx) / a0
            cb[j] = 0.0
        else:
            theta = (u - cx) * a0
            ca[j] = math.sin(theta)
            cb[j] = math.cos(theta)
    for v in range(h):
        if model == 0:
            ra[v] = (v - cy) / a1
            rb[v] = 0.0
        else:
            phi = (v - cy) * a1
            ra[v] = math.cos(phi)
            rb[v] = math.sin(phi)
    return ca, cb, ra, rb


@njit(cache=True)
def _project_kernel(
    depth: npt.NDArray[np.float32],
    mask: npt.NDArray[np.bool_],
    use_mask: bool,
    model: int,
    p: npt.NDArray[np.float64],
    t: npt.NDArray[np.float64],
    stride: int,
    zmin: float,
    zmax: float,
    max_range: float,
    out_xy: npt.NDArray[np.float64],
    out_z: npt.NDArray[np.float64],
    out_pix: npt.NDArray[np.int64],
) -> int:
    h, w = depth.shape
    ca, cb, ra, rb = ray_terms(model, p, w, h, 1)
    t00, t01, t02, t03 = t[0, 0], t[0, 1], t[0, 2], t[0, 3]
    t10, t11, t12, t13 = t[1, 0], t[1, 1], t[1, 2], t[1, 3]
    t20, t21, t22, t23 = t[2, 0], t[2, 1], t[2, 2], t[2, 3]
    n = 0
    for v in range(0, h, stride):
        rav = ra[v]
        rbv = rb[v]
        for u in range(0, w, stride):
            if use_mask and not mask[v, u]:
                continue
            d = depth[v, u]
            if not (d > 0.0) or not np.isfinite(d) or d > max_range:
                continue
            if model == 0:  # pinhole
                x = ca[u] * d
                y = rav * d
                z = float(d)
            else:  # angle model: r = d cos(phi), x = r sin(theta), y = d sin(phi)
                r = d * rav
                x = r * ca[u]
                y = d * rbv
                z = r * cb[u]
            mz = t20 * x + t21 * y + t22 * z + t23
            if mz < zmin or mz > zmax:
                continue
            out_xy[n, 0] = t00 * x + t01 * y + t02 * z + t03
            out_xy[n, 1] = t10 * x + t11 * y + t12 * z + t13
            out_z[n] = mz
            out_pix[n] = v * w + u
            n += 1
    return n


def project(
    depth: npt.ArrayLike,
    intr: Intrinsics,
    pose: PoseLike | _HasMatrix,
    mount: npt.ArrayLike | _HasMatrix | None = None,
    model: Model = "pinhole",
    band: tuple[float, float] | None = None,
    mask: npt.ArrayLike | None = None,
    stride: int = 1,
    max_range: float = math.inf,
    fov: tuple[float, float] | None = None,
) -> MapPoints:
    """Project valid depth pixels into the map with the chosen model.

    Args:
        depth: (H, W) float32 metres (z-depth, aligned to the camera ``intr`` describes); 0/NaN
            are invalid.
        intr: the camera; the angle model uses its fields of view and principal point unless
            ``fov`` = (hfov, vfov) radians is given.
        pose: robot pose (Pose2 map <- base_link, or 4x4); see :func:`map_from_camera`.
        mount: 4x4 base_link <- optical (:func:`camera_mount`).
        model: "pinhole" (exact) or "angle" (the paper's pixel-to-angle model).
        band: (zmin, zmax) map heights to keep; all heights when None.
        mask: (H, W) bool, project only these pixels.
        stride: take every stride-th row and column.
        max_range: drop depth readings beyond this (m).
    """
    d = np.asarray(depth)
    if d.ndim != 2 or d.shape != intr.shape:
        raise InputError(f"depth image shape {d.shape} != intrinsics image shape {intr.shape}")
    if model not in MODELS:
        raise InputError(f"projection model must be one of {', '.join(MODELS)}, got {model!r}")
    if int(stride) < 1:
        raise InputError(f"stride must be >= 1, got {stride!r}")
    t = map_from_camera(pose, mount)
    if model == "pinhole":
        params = np.array([intr.fx, intr.fy, intr.cx, intr.cy])
    else:
        hfov, vfov = fov if fov is not None else (intr.hfov, intr.vfov)
        params = np.array([hfov / intr.width, vfov / intr.height, intr.cx, intr.cy])
    if mask is None:
        m = np.zeros((1, 1), dtype=np.bool_)
        use_mask = False
    else:
        m = np.ascontiguousarray(mask, dtype=np.bool_)
        if m.shape != d.shape:
            raise InputError(f"mask shape {m.shape} != depth shape {d.shape}")
        use_mask = True
    zmin, zmax = band if band is not None else (-math.inf, math.inf)
    if zmin > zmax:
        raise InputError(f"height band must have zmin <= zmax, got ({zmin}, {zmax})")
    s = int(stride)
    cap = ((d.shape[0] + s - 1) // s) * ((d.shape[1] + s - 1) // s)
    xy = np.empty((cap, 2))
    z = np.empty(cap)
    pix = np.empty(cap, dtype=np.int64)
    n = _project_kernel(
        np.ascontiguousarray(d, dtype=np.float32),
        m,
        use_mask,
        0 if model == "pinhole" else 1,
        params,
        np.ascontiguousarray(t),
        s,
        float(zmin),
        float(zmax),
        float(max_range),
        xy,
        z,
        pix,
    )
    if 2 * n < cap:  # mostly empty: do not keep the full-size buffers alive
        return MapPoints(xy[:n].copy(), z[:n].copy(), pix[:n].copy(), t[:3, 3].copy())
    return MapPoints(xy[:n], z[:n], pix[:n], t[:3, 3].copy())


def project_pinhole(
    depth: npt.ArrayLike,
    intr: Intrinsics,
    pose: PoseLike | _HasMatrix,
    mount: npt.ArrayLike | _HasMatrix | None = None,
    band: tuple[float, float] | None = None,
    mask: npt.ArrayLike | None = None,
    stride: int = 1,
    max_range: float = math.inf,
) -> MapPoints:
    """Exact pinhole back-projection of depth pixels into map points (see :func:`project`)."""
    return project(depth, intr, pose, mount, "pinhole", band, mask, stride, max_range)


def project_angle_model(
    depth: npt.ArrayLike,
    intr: Intrinsics,
    pose: PoseLike | _HasMatrix,
    mount: npt.ArrayLike | _HasMatrix | None = None,
    band: tuple[float, float] | None = None,
    mask: npt.ArrayLike | None = None,
    stride: int = 1,
    max_range: float = math.inf,
    fov: tuple[float, float] | None = None,
) -> MapPoints:
    """The paper's pixel-to-angle model: theta, phi linear in pixels, R = D cos(phi), polar (R,
    theta) placed through the robot pose and mount (see :func:`project`)."""
    return project(depth, intr, pose, mount, "angle", band, mask, stride, max_range, fov)


def model_error_profile(
    depth: npt.ArrayLike,
    intr: Intrinsics,
    mount: npt.ArrayLike | None = None,
    bins: int = 5,
) -> list[dict[str, float]]:
    """Horizontal position error of the angle model against exact pinhole projection.

    The pinhole points are the truth (the depth is z-depth of a pinhole camera). Pixels are
    binned by their normalised distance from the principal point (0 at the centre, 1 at the
    image corner).

    Returns:
        one dict per bin: ``r0, r1`` (normalised radius range), ``mean_m``, ``p95_m``, ``max_m``
        (horizontal error in metres) and ``pixels``.
    """
    mnt = camera_mount(z=1.0) if mount is None else np.asarray(mount, dtype=np.float64)
    ident = pose3_matrix()
    exact = project(depth, intr, ident, mnt, "pinhole")
    approx = project(depth, intr, ident, mnt, "angle")
    if len(exact) != len(approx) or not np.array_equal(exact.pixel, approx.pixel):
        raise InputError("models disagree on valid pixels")  # cannot happen: same depth test
    err = np.hypot(*(exact.xy - approx.xy).T)
    v, u = np.divmod(exact.pixel, intr.width)
    rmax = math.hypot(
        max(intr.cx, intr.width - 1 - intr.cx), max(intr.cy, intr.height - 1 - intr.cy)
    )
    r = np.hypot(u - intr.cx, v - intr.cy) / rmax
    edges = np.linspace(0.0, 1.0, bins + 1)
    out = []
    for i in range(bins):
        sel = (r >= edges[i]) & ((r < edges[i + 1]) if i < bins - 1 else (r <= 1.0 + 1e-9))
        e = err[sel]
        out.append(
            {
                "r0": float(edges[i]),
                "r1": float(edges[i + 1]),
                "pixels": float(e.size),
                "mean_m": float(e.mean()) if e.size else math.nan,
                "p95_m": float(np.percentile(e, 95)) if e.size else math.nan,
                "max_m": float(e.max()) if e.size else math.nan,
            }
        )
    return out
