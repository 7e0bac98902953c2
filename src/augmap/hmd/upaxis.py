"""The up axis of a mesh, from its floor: the dominant large horizontal plane.

A headset or RGB-D reconstruction is a surface seen from inside a room: the floor and the tops
of furniture face up, the walls face inwards, the ceiling (when it was scanned at all) faces
down, and the undersides of tables are rarely seen. So the direction holding the most surface
area, counting every face whose normal lies within ``cone_deg`` of it, is the up direction; its
opposite holds only the ceiling and a few undersides, and a wall direction holds one wall, or two
in a room with a recess. :func:`estimate_up`:

1. bins the faces' unit normals on a near-uniform set of directions (a Fibonacci sphere, about
   4 degrees apart), weighted by area, and sums each bin's area over its ``cone_deg`` cone;
2. takes the best cones (local maxima), refines each to the area-weighted mean normal of its
   faces, and keeps the one holding the most area (optionally only those within ``max_angle``
   of a chosen axis: the floor *near* the axis the user gave);
3. finds the floor along it: the lowest height bin of the up-facing faces holding at least half
   the area of the largest bin (a big table top does not win over a partly scanned floor), as
   :func:`augmap.hmd.mesh.estimate_floor_z` does;
4. fits a plane to the floor's faces (area-weighted principal axes of their vertices): the
   normal of the floor itself, not of a noisy normal average, re-selecting the floor's faces
   along the refined normal twice.

The result also tells how sure it is: the area of the best cone against the best cone at least
30 degrees away from it (``runner_up``), so a caller can say when a long corridor's wall holds
nearly as much area as its floor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import trimesh
from scipy.spatial import cKDTree

from augmap.errors import InputError
from augmap.typing import FloatArray

#: directions on the sphere the normals are binned on (about 4 degrees apart)
_N_DIRECTIONS = 2400


@dataclass(frozen=True, slots=True)
class UpEstimate:
    """The floor found in a mesh (see :func:`estimate_up`).

    Attributes:
        up: unit floor normal in the mesh's frame (pointing away from the floor, into the room).
        floor_offset: the floor plane's height along ``up`` (m): ``points @ up - floor_offset``
            is the height above the floor.
        floor_area: area of the floor's faces (m^2).
        up_area: area of every face within the cone around ``up`` (floor, tops, seats).
        runner_up: area of the best cone at least 30 degrees away from ``up``, over ``up_area``
            (near 1: another direction is nearly as plausible).
        runner_up_dir: that cone's direction.
        extent: the floor faces' largest distance from their centroid (m), for the rise a tilt
            makes across the floor.
        score: twice the area facing ``up`` less the area facing away (m^2): what the
            directions are ranked by.
    """

    up: tuple[float, float, float]
    floor_offset: float
    floor_area: float
    up_area: float
    runner_up: float
    runner_up_dir: tuple[float, float, float]
    extent: float
    score: float

    def tilt_from(self, axis: npt.ArrayLike = (0.0, 0.0, 1.0)) -> float:
        """Angle (rad) between the floor normal and ``axis``."""
        a = np.asarray(axis, dtype=np.float64)
        c = float(np.dot(self.up, a / np.linalg.norm(a)))
        return math.acos(max(-1.0, min(1.0, c)))


def _fibonacci(n: int) -> FloatArray:
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _faces(mesh: trimesh.Trimesh) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(triangles (F, 3, 3), unit normals (F, 3), areas (F,)) of the faces with an area."""
    tri = np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces, dtype=np.int64)]
    with np.errstate(invalid="ignore", over="ignore"):
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        a2 = np.linalg.norm(n, axis=1)
    ok = np.isfinite(a2) & (a2 > 0)
    return tri[ok], n[ok] / a2[ok, None], 0.5 * a2[ok]


def _unit(v: FloatArray) -> FloatArray:
    return np.asarray(v / np.linalg.norm(v), dtype=np.float64)


def _lowest_plane(
    tri: FloatArray, normals: FloatArray, area: FloatArray, d: FloatArray, cos_cone: float
) -> tuple[FloatArray, FloatArray]:
    """(triangles, areas) of the lowest large plane along ``d`` among the faces facing ``d``."""
    bin_m = 0.02
    sel = normals @ d >= cos_cone
    t, w = tri[sel], area[sel]
    h = t.mean(axis=1) @ d
    idx = np.floor((h - h.min()) / bin_m).astype(np.int64)
    bins, inv = np.unique(idx, return_inverse=True)
    hist = np.bincount(inv.reshape(-1), weights=w)
    b = int(bins[hist >= 0.5 * hist.max()][0])
    on = np.abs(idx - b) <= 1
    return t[on], w[on]


def _floor_plane(
    tri: FloatArray, normals: FloatArray, area: FloatArray, d: FloatArray, cos_cone: float
) -> tuple[FloatArray, float, float, float]:
    """(normal, offset, area, extent) of the floor: the lowest large plane facing ``d``, its
    normal refitted to its vertices (area-weighted principal axes) twice."""
    for _ in range(3):
        t, w = _lowest_plane(tri, normals, area, d, cos_cone)
        verts = t.reshape(-1, 3)
        vw = np.repeat(w, 3)
        c = np.average(verts, axis=0, weights=vw)
        cov = (verts - c).T @ ((verts - c) * vw[:, None]) / vw.sum()
        vals, vecs = np.linalg.eigh(cov)
        if vals[1] <= 4.0 * max(vals[0], 0.0):  # a strip or a lump, not a plane: keep d
            break
        n = vecs[:, 0] if float(vecs[:, 0] @ d) >= 0 else -vecs[:, 0]
        d = _unit(n)
    t, w = _lowest_plane(tri, normals, area, d, cos_cone)
    cen = t.mean(axis=1)
    offset = float(np.average(cen @ d, weights=w))
    c = np.average(cen, axis=0, weights=w)
    extent = float(np.max(np.linalg.norm(cen - c, axis=1)))
    return d, offset, float(w.sum()), extent


def estimate_up(
    mesh: trimesh.Trimesh,
    near: npt.ArrayLike | None = None,
    max_angle: float = math.radians(45.0),
    cone_deg: float = 10.0,
) -> UpEstimate | None:
    """The floor normal of a mesh (module docstring), in the mesh's frame.

    Args:
        mesh: the surface (any up axis, any tilt).
        near: only directions within ``max_angle`` (rad) of this axis are candidates.
        max_angle: see ``near``.
        cone_deg: faces whose normals lie within this angle of a direction count for it
            (the tilt of a scanned floor's facets; larger than the bin spacing).

    Returns:
        The estimate, or None when no face lies within ``max_angle`` of ``near``.

    Raises:
        InputError: the mesh has no face with an area.
    """
    tri, normals, area = _faces(mesh)
    if len(area) == 0:
        name = mesh.metadata.get("file_name")
        raise InputError(f"{name + ': ' if name else ''}the mesh has no face with an area")
    dirs = _fibonacci(_N_DIRECTIONS)
    tree = cKDTree(dirs)
    _, nearest = tree.query(normals)
    hist = np.bincount(nearest, weights=area, minlength=len(dirs))
    chord = 2.0 * math.sin(math.radians(cone_deg) / 2.0)
    neigh = tree.query_ball_point(dirs, chord)
    cone = np.array([hist[nb].sum() for nb in neigh])
    wide = tree.query_ball_point(dirs, 2.0 * math.sin(math.radians(1.5 * cone_deg) / 2.0))
    peak = np.array([cone[i] >= cone[nb].max() for i, nb in enumerate(wide)]) & (cone > 0)
    cos_cone = math.cos(math.radians(cone_deg))
    if near is not None:
        axis = _unit(np.asarray(near, dtype=np.float64).reshape(3))
        allowed = dirs @ axis >= math.cos(max_angle)
    else:
        allowed = np.ones(len(dirs), dtype=bool)
    # the best peaks, one per direction: a plateau (exact normals fill one bin, seen by every
    # cone around it) must not fill the list with copies of one direction
    sep = math.cos(math.radians(1.5 * cone_deg))
    top: list[int] = []
    n_allowed = 0
    for j in np.flatnonzero(peak)[np.argsort(-cone[peak], kind="stable")]:
        if len(top) >= 12 and (n_allowed >= 4 or not allowed[j]):
            continue
        if all(float(dirs[j] @ dirs[k]) < sep for k in top):
            top.append(int(j))
            n_allowed += bool(allowed[j])
        if len(top) >= 16:
            break
    cands: list[tuple[float, float, FloatArray]] = []  # (score, area facing d, d)
    for j in top:
        d = dirs[j]
        for _ in range(3):  # the cone's area-weighted mean normal
            mean = (normals[normals @ d >= cos_cone] * area[normals @ d >= cos_cone, None]).sum(0)
            if not np.linalg.norm(mean) > 0:
                break
            d = _unit(mean)
        a_up = float(area[normals @ d >= cos_cone].sum())
        a_down = float(area[normals @ -d >= cos_cone].sum())
        cands.append((2.0 * a_up - a_down, a_up, d))  # tops are seen, their undersides not
    ok = [c for c, j in zip(cands, top, strict=True) if allowed[j]]
    if not ok:
        return None
    score, up_area, d = max(ok, key=lambda c: c[0])
    others = [c for c in cands if float(c[2] @ d) < math.cos(math.radians(30.0))]
    runner = max(others, key=lambda c: c[0]) if others else (0.0, 0.0, -d)
    n, offset, floor_area, extent = _floor_plane(tri, normals, area, d, cos_cone)
    return UpEstimate(
        (float(n[0]), float(n[1]), float(n[2])),
        offset,
        floor_area,
        up_area,
        max(runner[0], 0.0) / score if score > 0 else 0.0,
        (float(runner[2][0]), float(runner[2][1]), float(runner[2][2])),
        extent,
        score,
    )


#: a floor tilted more than this from the up axis is worth a warning (degrees): at 3 degrees
#: the floor rises 5 cm (the default obstacle band's bottom) within a metre of where it is
#: level, so it shows up as obstacles in a room of any size
MAX_TILT_DEG = 3.0

#: the best other direction scoring above this share of the floor's makes ``--up auto`` unsure
AMBIGUOUS_SHARE = 0.85


def up_warning(
    mesh: trimesh.Trimesh, chosen: str, max_tilt_deg: float = MAX_TILT_DEG
) -> str | None:
    """A warning about a loaded (z-up) mesh whose floor is not level, or None when it is.

    ``chosen`` names how the up axis was chosen (``--up z``, ``--transform``), for the
    message. A mesh loaded with ``up="auto"`` (it carries ``metadata["up_estimate"]``) is level
    by construction: the warning then says whether another direction was nearly as plausible
    as the floor found.
    """
    name = mesh.metadata.get("file_name") or "mesh"
    est = mesh.metadata.get("up_estimate")
    if isinstance(est, UpEstimate):
        if est.runner_up > AMBIGUOUS_SHARE:
            d = ", ".join(f"{v:.2f}" for v in est.runner_up_dir)
            return (
                f"{name}: the up axis found is uncertain: surfaces facing ({d}) in the file's "
                f"frame score {est.runner_up:.0%} of the floor's; check the map, or give --up "
                "or --transform"
            )
        return None
    est = estimate_up(mesh, near=(0.0, 0.0, 1.0), max_angle=math.radians(45.0))
    if est is None:
        return (
            f"{name}: no surface faces within 45 deg of the up axis ({chosen}): is the up "
            "axis right? try --up auto"
        )
    best = estimate_up(mesh)
    if best is not None and best.tilt_from(est.up) > math.radians(30.0) and best.score > est.score:
        d = ", ".join(f"{v:.2f}" for v in best.up)
        return (
            f"{name}: the surfaces most likely the floor face ({d}), "
            f"{math.degrees(best.tilt_from((0.0, 0.0, 1.0))):.0f} deg from the up axis "
            f"({chosen}): is the up axis right? try --up auto"
        )
    tilt = est.tilt_from((0.0, 0.0, 1.0))
    if math.degrees(tilt) <= max_tilt_deg:
        return None
    rise = est.extent * math.tan(tilt)
    return (
        f"{name}: the floor found is tilted {math.degrees(tilt):.1f} deg from the up axis "
        f"({chosen}; it rises {rise:.2f} m across the floor): try --up auto or --transform"
    )
