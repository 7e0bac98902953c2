"""The headset's mesh matched against the robot map: a verified correlative registration.

What the robot's 2D LiDAR sees is the mesh's slice at the scan height: the walls, legs and
cabinets that cross it. :func:`mesh_slice_points` takes that slice (points on the mesh's
sections by planes within the scan band, in the headset frame) and :func:`match_to_map` finds the
map <- hmd transform that lays it on the robot map's occupied cells, near a prior (the current
alignment and its covariance):

1. a likelihood field on the robot map: exp(-d^2 / 2 sigma^2) of the distance d to the nearest
   occupied cell, sigma one cell;
2. a correlative search (Olson's real-time correlative scan matching, brute force in numba)
   over yaw and translation, within three prior sigmas, coarse then fine;
3. the match's covariance from its Fisher information: each slice point constrains the pose
   along the local structure of the map at its place (the normal of a wall, both directions at
   a corner; the map's structure tensor), so a single straight wall leaves the pose free along
   it; neighbouring cells of a wall share their rasterisation error, so the information is
   counted once per ``correlation_cells`` cells, and the map's own quantisation (a surface
   anywhere in its cell: res / sqrt(12)) is kept as a floor;
4. verification: enough slice points on cells the robot has mapped, most of them on its
   obstacles, a pose constrained in every direction (its sigmas below ``max_sigma_cells``
   cells at the slice's reach), and no second peak nearly as good that moves the slice by more
   than three cells (a periodic warehouse aisle).

An accepted match is a measurement for :meth:`augmap.hmd.alignment.HmdAlignment.measure`,
which gates it against the prior.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import trimesh
from numba import njit
from scipy import ndimage

from augmap.errors import InputError
from augmap.grid.spec import GridSpec
from augmap.typing import FloatArray


def mesh_slice_points(
    mesh: trimesh.Trimesh,
    band: tuple[float, float],
    floor_z: float,
    spacing: float = 0.025,
    levels: int = 3,
) -> FloatArray:
    """(N, 2) points (mesh frame, m) on the mesh's sections by ``levels`` horizontal planes
    spread over ``band`` (heights above ``floor_z``), every ``spacing`` along the section
    segments: what a 2D LiDAR scanning in that band would see of the mesh. The points lie on
    the surfaces themselves (no rasterisation, so no half-cell bias)."""
    from trimesh.intersections import mesh_plane

    lo, hi = band
    if not (hi > lo):
        raise InputError(f"slice band top {hi} must be above its bottom {lo}")
    out = []
    for z in np.linspace(lo, hi, levels + 2)[1:-1]:
        seg = np.asarray(mesh_plane(mesh, [0.0, 0.0, 1.0], [0.0, 0.0, floor_z + z]))
        if len(seg) == 0:
            continue
        a, b = seg[:, 0, :2], seg[:, 1, :2]
        n = np.maximum(1, np.ceil(np.linalg.norm(b - a, axis=1) / spacing)).astype(np.int64)
        k = np.repeat(np.arange(len(seg)), n)
        t = (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n) + 0.5) / np.repeat(n, n)
        out.append(a[k] + (b[k] - a[k]) * t[:, None])
    return np.concatenate(out) if out else np.zeros((0, 2))


@dataclass(frozen=True, slots=True)
class MapMatch:
    """The result of :func:`match_to_map`.

    Attributes:
        accepted: the match passed every check.
        reason: why it was refused (empty when accepted).
        x, y, yaw: map <- hmd of the best match.
        cov: its covariance (3 x 3, right perturbation, as the alignment filter's).
        points: slice points on cells the robot has mapped.
        inliers: share of those within two cells of a robot obstacle.
        score: mean likelihood of the slice points at the match.
        runner_up: best score of a pose away from the match (a second peak).
    """

    accepted: bool
    reason: str
    x: float
    y: float
    yaw: float
    cov: FloatArray = field(repr=False)
    points: int
    inliers: float
    score: float
    runner_up: float


@njit(cache=True)
def _search(
    px: FloatArray,
    py: FloatArray,
    field_: FloatArray,
    ox: float,
    oy: float,
    oc: float,
    os_: float,
    inv_res: float,
    x0: float,
    y0: float,
    yaws: FloatArray,
    offs: FloatArray,
    out: FloatArray,
) -> None:
    """out[k, i, j]: mean field value (bilinear between cell centres) of the points at yaw
    yaws[k], translation (x0 + offs[i], y0 + offs[j]) (map <- hmd), on a field whose cell
    (0, 0) corner is at (ox, oy) with rotation (oc, os_) = (cos, sin) of the grid's yaw."""
    h, w = field_.shape
    n = px.shape[0]
    rx = np.empty(n)
    ry = np.empty(n)
    for k in range(yaws.shape[0]):
        c = math.cos(yaws[k])
        s = math.sin(yaws[k])
        for p in range(n):
            rx[p] = c * px[p] - s * py[p]
            ry[p] = s * px[p] + c * py[p]
        for i in range(offs.shape[0]):
            tx = x0 + offs[i] - ox
            for j in range(offs.shape[0]):
                ty = y0 + offs[j] - oy
                total = 0.0
                for p in range(n):
                    dx = rx[p] + tx
                    dy = ry[p] + ty
                    # bilinear between cell centres: a score continuous in the pose
                    fx = (oc * dx + os_ * dy) * inv_res - 0.5
                    fy = (-os_ * dx + oc * dy) * inv_res - 0.5
                    gx = int(math.floor(fx))
                    gy = int(math.floor(fy))
                    if 0 <= gx < w - 1 and 0 <= gy < h - 1:
                        ax = fx - gx
                        ay = fy - gy
                        total += (1 - ay) * (
                            (1 - ax) * field_[gy, gx] + ax * field_[gy, gx + 1]
                        ) + ay * ((1 - ax) * field_[gy + 1, gx] + ax * field_[gy + 1, gx + 1])
                out[k, i, j] = total / n


def _grid(
    points: FloatArray,
    field_: FloatArray,
    spec: GridSpec,
    x: float,
    y: float,
    yaws: FloatArray,
    offs: FloatArray,
) -> FloatArray:
    out = np.zeros((len(yaws), len(offs), len(offs)))
    ox, oy, oyaw = spec.origin
    _search(
        np.ascontiguousarray(points[:, 0]),
        np.ascontiguousarray(points[:, 1]),
        field_,
        float(ox),
        float(oy),
        math.cos(oyaw),
        math.sin(oyaw),
        1.0 / spec.resolution,
        float(x),
        float(y),
        np.ascontiguousarray(yaws, dtype=np.float64),
        np.ascontiguousarray(offs, dtype=np.float64),
        out,
    )
    return out


def match_to_map(
    points: npt.ArrayLike,
    robot: npt.ArrayLike,
    spec: GridSpec,
    prior: tuple[float, float, float],
    prior_cov: npt.ArrayLike,
    *,
    occupied: int = 65,
    min_points: int = 80,
    min_inliers: float = 0.6,
    max_sigma_cells: float = 1.0,
    correlation_cells: float = 4.0,
    max_runner_up: float = 0.9,
) -> MapMatch:
    """Match slice points (mesh / headset frame) against a robot map near a prior.

    Args:
        points: (N, 2) slice points in the headset frame (:func:`mesh_slice_points`).
        robot: int8 robot map on ``spec`` (ROS values: -1 unknown, 0..100).
        spec: the robot map's grid.
        prior: map <- hmd (x, y, yaw) to search around.
        prior_cov: its covariance (3 x 3, right perturbation); the search spans three sigmas
            (at least two cells and 0.3 degrees, at most 0.6 m and 4 degrees).
        occupied: robot cells at or above this are obstacles.
        min_points, min_inliers, max_sigma_cells, correlation_cells, max_runner_up: the
            checks (module docstring).
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    grid = np.asarray(robot)
    pc = np.asarray(prior_cov, dtype=np.float64)
    if grid.shape != spec.shape:
        raise InputError(f"robot map shape {grid.shape} differs from its spec {spec.shape}")
    if pc.shape != (3, 3) or not np.isfinite(pc).all():
        raise InputError("prior_cov must be a finite 3 x 3 matrix")
    res = spec.resolution
    x0, y0, yaw0 = (float(v) for v in prior)
    nan3 = np.full((3, 3), np.nan)
    if len(pts) < min_points:
        return MapMatch(
            False,
            f"{len(pts)} slice points (< {min_points})",
            x0,
            y0,
            yaw0,
            nan3,
            len(pts),
            0.0,
            0.0,
            0.0,
        )
    obst = grid >= occupied
    known = (grid >= 0) & (grid <= 100)
    if not obst.any():
        return MapMatch(
            False, "the robot map has no obstacles", x0, y0, yaw0, nan3, 0, 0.0, 0.0, 0.0
        )
    dist = ndimage.distance_transform_edt(~obst) * res
    field_ = np.exp(-0.5 * (dist / res) ** 2)
    field_[~known] = 0.0
    ev = np.linalg.eigvalsh(pc[:2, :2])
    s_xy = math.sqrt(max(float(ev.max()), 0.0))
    s_yaw = math.sqrt(max(float(pc[2, 2]), 0.0))
    r_xy = min(max(3 * s_xy, 2 * res), 0.6)
    r_yaw = min(max(3 * s_yaw, math.radians(0.3)), math.radians(4.0))
    # coarse: a cell and a fifth of a degree; then fine around the best
    yaws = yaw0 + np.arange(-r_yaw, r_yaw + 1e-12, math.radians(0.2))
    offs = np.arange(-r_xy, r_xy + 1e-12, res)
    coarse = _grid(pts, field_, spec, x0, y0, yaws, offs)
    k, i, j = np.unravel_index(int(np.argmax(coarse)), coarse.shape)
    cx, cy, cyaw = x0 + offs[i], y0 + offs[j], yaws[k]
    # a second peak: the best pose that moves the slice by more than 3 cells (RMS) from the best
    ky, ii, jj = np.meshgrid(yaws - cyaw, offs - offs[i], offs - offs[j], indexing="ij")
    q = pts @ np.array([[math.cos(cyaw), math.sin(cyaw)], [-math.sin(cyaw), math.cos(cyaw)]])
    qm = q.mean(axis=0)
    q2 = float(np.mean(np.sum(q * q, axis=1)))
    # RMS of (R(d) - I) q + b over the points: 4 sin^2(d/2) E|q|^2 + 2 b.(R(d) - I) E[q] + |b|^2
    ax = (np.cos(ky) - 1) * qm[0] - np.sin(ky) * qm[1]
    ay = np.sin(ky) * qm[0] + (np.cos(ky) - 1) * qm[1]
    shift2 = 4 * np.sin(ky / 2) ** 2 * q2 + 2 * (ii * ax + jj * ay) + ii**2 + jj**2
    far = shift2 > (3 * res) ** 2
    runner_up = float(coarse[far].max()) if far.any() else 0.0
    fy = cyaw + np.arange(-math.radians(0.2), math.radians(0.2) + 1e-12, math.radians(0.02))
    fo = np.arange(-res, res + 1e-12, res / 5)
    fine = _grid(pts, field_, spec, cx, cy, fy, fo)
    k, i, j = np.unravel_index(int(np.argmax(fine)), fine.shape)
    x, y, yaw = cx + fo[i], cy + fo[j], float(fy[k])
    score = float(fine[k, i, j])
    # the slice at the match, on the robot map
    c, s = math.cos(yaw), math.sin(yaw)
    pm = pts @ np.array([[c, s], [-s, c]]) + (x, y)
    cells = spec.world_to_cell(pm)
    inside = spec.contains(cells)
    on_known = np.zeros(len(pts), dtype=bool)
    on_known[inside] = known[cells[inside, 1], cells[inside, 0]]
    n_known = int(on_known.sum())
    d_at = np.full(len(pts), np.inf)
    d_at[inside] = dist[cells[inside, 1], cells[inside, 0]]
    inl = on_known & (d_at <= 2 * res)
    inliers = float(inl.sum() / max(n_known, 1))
    cov = _covariance(pts[inl], pm[inl], obst, spec, yaw, correlation_cells)
    radius = float(np.sqrt(np.mean(np.sum((pts - pts.mean(axis=0)) ** 2, axis=1))))
    sig_xy = math.sqrt(float(np.linalg.eigvalsh(cov[:2, :2]).max()))
    sig_yaw = math.sqrt(float(cov[2, 2]))

    def result(reason: str) -> MapMatch:
        return MapMatch(reason == "", reason, x, y, yaw, cov, n_known, inliers, score, runner_up)

    if n_known < min_points:
        return result(f"{n_known} slice points on mapped cells (< {min_points})")
    if inliers < min_inliers:
        return result(f"{inliers:.0%} of the slice on the robot's obstacles (< {min_inliers:.0%})")
    if not (sig_xy <= max_sigma_cells * res and sig_yaw * radius <= max_sigma_cells * res):
        return result(
            f"the match is not constrained in every direction (sigma {sig_xy:.3f} m, "
            f"{math.degrees(sig_yaw):.2f} deg)"
        )
    if runner_up > max_runner_up * score:
        return result(f"a second match scores {runner_up / score:.0%} of the best")
    return result("")


def _covariance(
    pts: FloatArray,
    pm: FloatArray,
    obst: npt.NDArray[np.bool_],
    spec: GridSpec,
    yaw: float,
    correlation_cells: float,
) -> FloatArray:
    """Covariance (right perturbation) of the match from the map's local structure at the
    inlier points (module docstring, step 3)."""
    res = spec.resolution
    if len(pts) < 3:
        return np.diag([1e6, 1e6, 1e6])
    occ = ndimage.gaussian_filter(obst.astype(np.float64), 1.0)
    gy, gx = np.gradient(occ)
    jxx = ndimage.gaussian_filter(gx * gx, 1.5)
    jxy = ndimage.gaussian_filter(gx * gy, 1.5)
    jyy = ndimage.gaussian_filter(gy * gy, 1.5)
    cells = spec.world_to_cell(pm)
    ok = spec.contains(cells)
    cells = cells[ok]
    p = pts[ok]
    # structure tensors in the grid's axes, normalised to trace 1, into the map frame
    t = np.stack(
        [
            np.stack([jxx[cells[:, 1], cells[:, 0]], jxy[cells[:, 1], cells[:, 0]]], -1),
            np.stack([jxy[cells[:, 1], cells[:, 0]], jyy[cells[:, 1], cells[:, 0]]], -1),
        ],
        -2,
    )
    tr = np.trace(t, axis1=1, axis2=2)
    t = t[tr > 0] / tr[tr > 0, None, None]
    p = p[tr > 0]
    go = spec.origin[2]
    rg = np.array([[math.cos(go), -math.sin(go)], [math.sin(go), math.cos(go)]])
    t = rg @ t @ rg.T
    c, s = math.cos(yaw), math.sin(yaw)
    r = np.array([[c, -s], [s, c]])
    # d p_map = R dt + R [-p_y, p_x] dtheta
    a = np.zeros((len(p), 2, 3))
    a[:, :, :2] = r
    a[:, :, 2] = (r @ np.stack([-p[:, 1], p[:, 0]], axis=1).T).T
    info = np.einsum("nki,nkl,nlj->ij", a, t, a)
    sigma_p = res / 2.0  # a point is somewhere in its cell
    info = info / (sigma_p**2 * correlation_cells)
    try:
        cov = np.linalg.inv(info + 1e-12 * np.eye(3))
    except np.linalg.LinAlgError:
        return np.diag([1e6, 1e6, 1e6])
    radius = float(np.sqrt(np.mean(np.sum((p - p.mean(axis=0)) ** 2, axis=1)))) or 1.0
    # a map cell places a surface anywhere in it: sigma res / sqrt(12) per axis at least
    q = res / math.sqrt(12.0)
    floor = np.diag([q**2, q**2, (q / radius) ** 2])
    return np.asarray(0.5 * (cov + cov.T) + floor, dtype=np.float64)
