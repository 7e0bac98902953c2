"""The virtual 3D LiDAR: a headset mesh seen from the wearer's head, projected to a 2D layer.

(Over 800 lines on purpose: Algorithm 1 end to end, ray sets, casting, classification, the
update, and the mapper's sweep log with its replay, reads in the paper's order.)

This is Algorithm 1 of the collaborative human-augmented SLAM paper. Rays leave the head in
*sets*: set k is rotated by ``yaw_k`` about the vertical through the head (relative to the
wearer's heading); ray j of a set is tilted by ``pitch_j`` (up positive). Each ray is cast into
the mesh; on a hit q at horizontal distance d <= ``max_distance``:

* q's height above the floor inside the band [z_min, z_max] marks q's cell occupied;
* the cells along the ray's horizontal projection up to q are cleared, *whether or not* q is in
  the band (a floor hit where a chair used to stand must clear the chair's ghost).

Clearing does stop where the ray climbs above the band's top (``clear_above_band=False``, the
default): a ray passing over a table at 2 m height says nothing about the table, and letting it
clear would erase table tops seen from the other side of the room. A hit beyond ``max_distance``
clears up to ``max_distance``; a miss (a hole in the mesh) clears nothing unless
``clear_on_miss``.

A 2D cell is free when its whole band column is free, and one ray sees the column at one height
only. So, set by set (one yaw, all pitches), a cell is cleared only where the set looked through
the band (``shadows``, see :mod:`augmap.hmd.sweep`): not behind a surface it hit (where the
hit ray would have crossed the band had it gone on: under the first beam of a shelf, behind a
table top), not between a surface's hit and where the neighbouring ray shows the surface may
begin (a board seen at a grazing angle), not below the set's lowest ray nor above its highest
(the wearer's feet, the edge of the gaze cone). And a ray whose hit is on the *back* of a face
(``back_faces``: it reached the face from inside or behind geometry, through a face the mesh
never saw) clears nothing; the stretch from where it likely entered the solid (the farthest
surface a lower ray of its set hit in front of it, or the head) to the back face is cleared by
no ray of the set. On a generated warehouse the old rule cleared 29 m^2 of rack interiors and
shelf bays in two minutes of walking; these rules leave under 1 m^2 (``bench/hmd.py``).
Faces are oriented by their winding (right hand, outwards), as every loader here keeps it.

Each sweep updates a cell at most once, and a cell both hit and crossed in the same sweep counts
as hit (octomap's rule), so the log-odds do not depend on how many rays of one sweep cross a cell.

With ``heading_cone`` set, only rays within that cone about the wearer's gaze are cast
(auto-mapping: what the wearer looks at enters the map). :func:`full_projection` is the other
mode: every triangle's part inside the band is rasterised at once, as octomap_server's projected
map, and cells where only geometry below the band (the floor) lies are free.

Frames: the mesh (and the head pose given with it) may be in the headset's own world frame; a
``frame_to_map`` transform (rotation about z + translation, from :mod:`augmap.hmd.alignment`)
places the 2D result on the robot map's :class:`~augmap.grid.spec.GridSpec`. Heights are measured
in the mesh frame, above its floor.
"""

from __future__ import annotations

import math
import time
import weakref
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt
import trimesh
from numba import njit

from augmap.errors import InputError, StateError
from augmap.grid.occupancy import LogOddsParams, OccupancyLayer, logit
from augmap.grid.spec import GridSpec, Window, embed
from augmap.hmd.alignment import HmdAlignment
from augmap.hmd.mesh import RayEngine, RayHits, estimate_floor_z
from augmap.hmd.registration import MapMatch, match_to_map, mesh_slice_points
from augmap.hmd.sweep import (
    LogOddsStep,
    SetLines,
    SweepRays,
    classify_rays,
    link_segments,
    sweep_update,
)
from augmap.typing import FloatArray, I8Array

#: Default log-odds model of the headset layer. The mesh is already a fused surface (the headset
#: integrated many depth frames into it), and a sweep updates each cell once, so one sweep is
#: strong evidence: a single sweep makes a cell occupied (p 0.9) or free (p 0.24) in the trinary
#: export, and four contrary sweeps overturn a saturated cell (a moved chair). Hits weigh more
#: than misses (log-odds 2.2 vs -1.15): on the copyroom scan this keeps the cells wrongly cleared
#: at surface edges to about 2 % of the in-band cells.
HMD_LOGODDS = LogOddsParams(p_hit=0.9, p_miss=0.24, p_min=0.12, p_max=0.97)


def _angles(lo: float, hi: float, step: float, full_circle_ok: bool) -> FloatArray:
    span = hi - lo
    if full_circle_ok and span >= 2.0 * math.pi - 1e-9:
        n = round(2.0 * math.pi / step)
        return lo + step * np.arange(n, dtype=np.float64)
    n = math.floor(span / step + 1e-9) + 1
    return lo + step * np.arange(n, dtype=np.float64)


@dataclass(frozen=True, slots=True)
class HmdSensorConfig:
    """Parameters of the virtual 3D LiDAR (angles in radians, distances in metres).

    Attributes:
        yaw_min, yaw_max, yaw_step: yaw of the ray sets about the vertical, relative to the
            wearer's heading. A full circle ([-pi, pi]) gives round(2 pi / step) sets.
        pitch_min, pitch_max, pitch_step: elevation of the rays in each set (up positive),
            both ends included. The defaults give 360 x 90 rays.
        max_distance: maximum *horizontal* distance of a hit that is used.
        z_min, z_max: the obstacle band, heights above the floor.
        floor_z: the floor's height in the mesh frame; None = estimate it from the mesh
            (the dominant up-facing surface).
        heading_cone: full apex angle of the gaze cone; only rays inside it are cast.
            None casts every ray (a full sweep).
        clear_above_band: let the parts of rays above z_max clear cells too (the paper's
            literal rule; see the module docstring for why it is off).
        clear_on_miss: rays that leave the mesh clear up to max_distance.
        link_distance: neighbouring rays (next pitch, next yaw set) whose in-band hits lie
            closer than this (m) also mark the cells between the two hits: the sweep's samples
            are joined into surface strips, as a depth camera's pixels are, so sparse rays on a
            far wall or a table top seen at a grazing angle leave no cleared holes in it.
            0 disables.
        hit_margin: a ray that flies over an in-band hit of another ray of its set does not
            clear within this horizontal distance (m) of that hit: the surface hit (a table top
            seen from above) likely goes on a little beyond the last ray that touched it.
        back_face_tolerance: a hit is on the back of its face when the ray meets the face's
            normal (right-hand winding, outwards) at more than this angle past grazing (rad).
            Such a ray reached the face from inside or behind geometry (through a hole in the
            mesh, or the head is inside an object): it clears nothing. The tolerance keeps
            grazing hits on faces whose normals are a few degrees off (a reconstructed mesh's
            noise: 5 mm on 15 cm triangles tilts them by about 3 degrees) as front hits.
        back_faces: apply the back-face rule (off: every hit counts as a front hit).
        shadows: clear a cell only where the ray set looked through its band (the module
            docstring); off: every ray clears up to its hit, as the paper's rule.
        params: the log-odds sensor model of the layer.
    """

    yaw_min: float = -math.pi
    yaw_max: float = math.pi
    yaw_step: float = math.radians(1.0)
    pitch_min: float = math.radians(-60.0)
    pitch_max: float = math.radians(29.0)
    pitch_step: float = math.radians(1.0)
    max_distance: float = 5.0
    z_min: float = 0.05
    z_max: float = 1.8
    floor_z: float | None = None
    heading_cone: float | None = None
    clear_above_band: bool = False
    clear_on_miss: bool = False
    link_distance: float = 0.25
    hit_margin: float = 0.1
    back_face_tolerance: float = math.radians(5.0)
    back_faces: bool = True
    shadows: bool = True
    params: LogOddsParams = field(default_factory=lambda: HMD_LOGODDS)

    def __post_init__(self) -> None:
        for name in ("yaw_min", "yaw_max", "pitch_min", "pitch_max", "z_min", "z_max"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise InputError(f"HmdSensorConfig.{name} must be finite, got {v!r}")
        if not (math.isfinite(self.link_distance) and self.link_distance >= 0):
            raise InputError(
                f"HmdSensorConfig.link_distance must be >= 0, got {self.link_distance!r}"
            )
        if not (math.isfinite(self.hit_margin) and self.hit_margin >= 0):
            raise InputError(f"HmdSensorConfig.hit_margin must be >= 0, got {self.hit_margin!r}")
        if not (0 <= self.back_face_tolerance < math.pi / 2):
            raise InputError(
                "HmdSensorConfig.back_face_tolerance must be in [0, pi/2), "
                f"got {self.back_face_tolerance!r}"
            )
        for name in ("yaw_step", "pitch_step", "max_distance"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"HmdSensorConfig.{name} must be > 0, got {v!r}")
        if self.yaw_max < self.yaw_min:
            raise InputError(f"yaw_max {self.yaw_max} < yaw_min {self.yaw_min}")
        if self.yaw_max - self.yaw_min > 2 * math.pi + 1e-9:
            raise InputError(f"yaw range {self.yaw_max - self.yaw_min:.4f} rad exceeds 2 pi")
        if self.pitch_max < self.pitch_min:
            raise InputError(f"pitch_max {self.pitch_max} < pitch_min {self.pitch_min}")
        if self.pitch_min < -math.pi / 2 - 1e-9 or self.pitch_max > math.pi / 2 + 1e-9:
            raise InputError(
                f"pitch range must lie in [-pi/2, pi/2], got [{self.pitch_min}, {self.pitch_max}]"
            )
        if self.z_max <= self.z_min:
            raise InputError(f"band z_max {self.z_max} must be above z_min {self.z_min}")
        if self.floor_z is not None and not math.isfinite(self.floor_z):
            raise InputError(f"floor_z must be finite or None, got {self.floor_z!r}")
        if self.heading_cone is not None and not (0 < self.heading_cone <= 2 * math.pi):
            raise InputError(f"heading_cone must be in (0, 2 pi], got {self.heading_cone!r}")

    def yaws(self) -> FloatArray:
        """Yaw offsets of the ray sets (rad, relative to the heading)."""
        return _angles(self.yaw_min, self.yaw_max, self.yaw_step, True)

    def pitches(self) -> FloatArray:
        """Pitch of the rays within a set (rad, up positive)."""
        return _angles(self.pitch_min, self.pitch_max, self.pitch_step, False)

    @property
    def ray_count(self) -> int:
        """Rays in one sweep (ray sets by yaw x rays by pitch)."""
        return len(self.yaws()) * len(self.pitches())


# ------------------------------------------------------------------------------------------------
# full projection kernels


@njit(cache=True, inline="always")
def _clip_poly(
    px: npt.NDArray[np.float64],
    py: npt.NDArray[np.float64],
    pz: npt.NDArray[np.float64],
    n: int,
    level: float,
    keep_below: bool,
    qx: npt.NDArray[np.float64],
    qy: npt.NDArray[np.float64],
    qz: npt.NDArray[np.float64],
) -> int:
    """Sutherland-Hodgman clip of polygon p (n vertices) against z <= level (or z >= level)."""
    m = 0
    for i in range(n):
        j = (i + 1) % n
        zi = pz[i]
        zj = pz[j]
        ini = zi <= level if keep_below else zi >= level
        inj = zj <= level if keep_below else zj >= level
        if ini:
            qx[m] = px[i]
            qy[m] = py[i]
            qz[m] = zi
            m += 1
        if ini != inj:
            t = (level - zi) / (zj - zi)
            qx[m] = px[i] + t * (px[j] - px[i])
            qy[m] = py[i] + t * (py[j] - py[i])
            qz[m] = level
            m += 1
    return m


@njit(cache=True, inline="always")
def _fill_convex(
    out: npt.NDArray[np.uint8], qx: npt.NDArray[np.float64], qy: npt.NDArray[np.float64], m: int
) -> None:
    """Set every cell a convex polygon (cell coordinates) touches, degenerate ones included."""
    h, w = out.shape
    ymin = qy[0]
    ymax = qy[0]
    for i in range(1, m):
        ymin = min(ymin, qy[i])
        ymax = max(ymax, qy[i])
    r0 = max(0, int(math.floor(ymin)))
    r1 = min(h - 1, int(math.floor(ymax)))
    for r in range(r0, r1 + 1):
        s0 = max(float(r), ymin)
        s1 = min(float(r + 1), ymax)
        if s1 < s0:
            continue
        xmin = math.inf
        xmax = -math.inf
        for i in range(m):
            j = (i + 1) % m
            ya = qy[i]
            yb = qy[j]
            xa = qx[i]
            xb = qx[j]
            lo = min(ya, yb)
            hi = max(ya, yb)
            if hi < s0 or lo > s1:
                continue
            if hi == lo:
                xmin = min(xmin, xa, xb)
                xmax = max(xmax, xa, xb)
                continue
            ca = max(lo, s0)
            cb = min(hi, s1)
            xa2 = xa + (ca - ya) * (xb - xa) / (yb - ya)
            xb2 = xa + (cb - ya) * (xb - xa) / (yb - ya)
            xmin = min(xmin, xa2, xb2)
            xmax = max(xmax, xa2, xb2)
        if xmin > xmax:
            continue
        c0 = max(0, int(math.floor(xmin)))
        c1 = min(w - 1, int(math.floor(xmax)))
        for c in range(c0, c1 + 1):
            out[r, c] = 1


@njit(cache=True)
def _rasterise_band(
    gx: npt.NDArray[np.float64],
    gy: npt.NDArray[np.float64],
    hz: npt.NDArray[np.float64],
    faces: npt.NDArray[np.int64],
    z_lo: float,
    z_hi: float,
    occ: npt.NDArray[np.uint8],
    below: npt.NDArray[np.uint8],
) -> None:
    """Rasterise each triangle's part with z_lo <= hz <= z_hi into ``occ`` and its part with
    hz < z_lo into ``below`` (vertex coordinates already in cells, heights above the floor)."""
    px = np.empty(3)
    py = np.empty(3)
    pz = np.empty(3)
    ax = np.empty(8)
    ay = np.empty(8)
    az = np.empty(8)
    bx = np.empty(8)
    by = np.empty(8)
    bz = np.empty(8)
    h, w = occ.shape
    for f in range(faces.shape[0]):
        zmin = math.inf
        zmax = -math.inf
        xmin = math.inf
        xmax = -math.inf
        ymin = math.inf
        ymax = -math.inf
        for k in range(3):
            v = faces[f, k]
            px[k] = gx[v]
            py[k] = gy[v]
            pz[k] = hz[v]
            zmin = min(zmin, pz[k])
            zmax = max(zmax, pz[k])
            xmin = min(xmin, px[k])
            xmax = max(xmax, px[k])
            ymin = min(ymin, py[k])
            ymax = max(ymax, py[k])
        if xmax < 0 or ymax < 0 or xmin >= w or ymin >= h:
            continue
        if zmax >= z_lo and zmin <= z_hi:
            m = _clip_poly(px, py, pz, 3, z_lo, False, ax, ay, az)
            if m > 0:
                m = _clip_poly(ax, ay, az, m, z_hi, True, bx, by, bz)
                if m > 0:
                    _fill_convex(occ, bx, by, m)
        if zmin < z_lo:
            m = _clip_poly(px, py, pz, 3, z_lo, True, ax, ay, az)
            if m > 0:
                _fill_convex(below, ax, ay, m)


# ------------------------------------------------------------------------------------------------
# frames


def check_vertical_transform(
    frame_to_map: npt.ArrayLike | None, where: str = "frame_to_map"
) -> FloatArray:
    """A 4x4 mesh-frame -> map transform that keeps +z vertical (rotation about z + translation)."""
    if frame_to_map is None:
        return np.eye(4)
    t = np.asarray(frame_to_map, dtype=np.float64)
    if t.shape != (4, 4) or not np.isfinite(t).all():
        raise InputError(f"{where} must be a finite 4x4 matrix, got shape {t.shape}")
    r = t[:3, :3]
    if not (np.allclose(r.T @ r, np.eye(3), atol=1e-6) and abs(r[2, 2] - 1.0) < 1e-6):
        raise InputError(f"{where} must be a rotation about z plus a translation (gravity kept)")
    return t


def head_heading(head_pose: npt.ArrayLike) -> tuple[FloatArray, FloatArray, float]:
    """(position (3,), gaze unit vector (3,), heading yaw) of a 4x4 head pose (x forward, z up).

    When the gaze is vertical the heading comes from the head's up axis (the top of the head
    points where the wearer faces when looking down).
    """
    m = np.asarray(head_pose, dtype=np.float64)
    p = m[:3, 3].copy()
    fwd = m[:3, 0] / max(float(np.linalg.norm(m[:3, 0])), 1e-12)
    if math.hypot(fwd[0], fwd[1]) > 1e-6:
        yaw = math.atan2(fwd[1], fwd[0])
    else:
        up = m[:3, 2] * (-1.0 if fwd[2] > 0 else 1.0)
        yaw = math.atan2(up[1], up[0]) if math.hypot(up[0], up[1]) > 1e-9 else 0.0
    return p, fwd, yaw


#: Head frame (x forward, y left, z up) expressed in a camera optical frame (z forward, x right,
#: y down): T_cam_head, so T_world_head = T_world_cam @ OPTICAL_TO_HEAD.
OPTICAL_TO_HEAD = np.array(
    [[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)


def optical_to_head(poses: npt.ArrayLike) -> FloatArray:
    """Camera-optical poses (..., 4, 4) (z forward, y down) -> head poses (x forward, z up)."""
    return np.asarray(np.asarray(poses, dtype=np.float64) @ OPTICAL_TO_HEAD, dtype=np.float64)


_NORMALS: weakref.WeakKeyDictionary[RayEngine, FloatArray] = weakref.WeakKeyDictionary()


def face_normals(engine: RayEngine) -> FloatArray:
    """Unit normals (F, 3) of the faces of an engine's mesh (right-hand winding), computed once
    per engine; degenerate faces get a zero normal (never a back face)."""
    n = _NORMALS.get(engine)
    if n is None:
        tri = np.asarray(engine.mesh.vertices, dtype=np.float64)[
            np.asarray(engine.mesh.faces, dtype=np.int64)
        ]
        c = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(c, axis=1, keepdims=True)
        n = np.ascontiguousarray(np.divide(c, norm, out=np.zeros_like(c), where=norm > 0))
        _NORMALS[engine] = n
    return n


# ------------------------------------------------------------------------------------------------
# the sensor


@dataclass(frozen=True, slots=True)
class ClassifiedSweep:
    """A sweep after the height-band classification, ready for the update.

    Attributes:
        rays: per-ray clearing stretches and marks.
        lines: the yaw sets' horizontal lines on the layer's cells.
        links: (L, 4) segments joining neighbouring in-band hits (cell coordinates).
        head_h: the head's height above the floor (m).
        hits: how many rays hit the mesh.
    """

    rays: SweepRays
    lines: SetLines
    links: FloatArray
    head_h: float
    hits: int


@dataclass(frozen=True, slots=True)
class SweepStats:
    """What one :meth:`VirtualLidar.observe` did."""

    rays: int
    hits: int
    marked: int
    cells: int
    window: Window


class VirtualLidar:
    """The headset layer on the robot map's spec, updated by sweeps of virtual rays.

    Example::

        lidar = VirtualLidar(robot_map_spec, HmdSensorConfig(heading_cone=math.radians(60)))
        window = lidar.observe(make_engine(mesh), head_pose_in_map)
        data = lidar.layer_int8()
    """

    def __init__(
        self,
        spec: GridSpec,
        config: HmdSensorConfig | None = None,
        layer: OccupancyLayer | None = None,
    ) -> None:
        self.config = config or HmdSensorConfig()
        if layer is not None and layer.spec != spec:
            raise InputError("layer spec differs from the sensor's spec")
        self.layer = layer or OccupancyLayer(spec, self.config.params)
        self._yaws = self.config.yaws()
        self._pitches = self.config.pitches()
        yy, pp = np.meshgrid(self._yaws, self._pitches, indexing="ij")
        self._ray_yaw = yy.reshape(-1)
        self._ray_pitch = pp.reshape(-1)
        self._ray_set = np.repeat(np.arange(len(self._yaws), dtype=np.int64), len(self._pitches))
        self._tan_pitch = np.tan(self._ray_pitch)
        self._cos_pitch = np.cos(self._ray_pitch)
        cp = self._cos_pitch
        self._base = np.stack(
            [cp * np.cos(self._ray_yaw), cp * np.sin(self._ray_yaw), np.sin(self._ray_pitch)],
            axis=1,
        )
        self._floor_cache: dict[int, float] = {}
        self.last: SweepStats | None = None
        # Height span (above the floor, m) of the hits that marked each cell; NaN = none.
        self.span_lo = np.full(spec.shape, np.nan, dtype=np.float32)
        self.span_hi = np.full(spec.shape, np.nan, dtype=np.float32)

    @property
    def spec(self) -> GridSpec:
        """The grid the layer lives on."""
        return self.layer.spec

    def reset(self) -> None:
        """Forget everything (all cells back to unknown)."""
        self.layer.logodds[:] = 0.0
        self.span_lo[:] = np.nan
        self.span_hi[:] = np.nan

    def grow_to(self, spec: GridSpec, offset: tuple[int, int]) -> None:
        """Re-home the layer on a larger spec (from :meth:`GridSpec.grow`)."""
        self.layer.grow_to(spec, offset)
        self.span_lo = embed(self.span_lo, offset, spec.shape, np.nan)  # type: ignore[assignment]
        self.span_hi = embed(self.span_hi, offset, spec.shape, np.nan)  # type: ignore[assignment]

    def floor_for(self, mesh: trimesh.Trimesh, floor_z: float | None = None) -> float:
        """The floor height used for ``mesh``: the argument, the config, or the estimate."""
        if floor_z is not None:
            return float(floor_z)
        if self.config.floor_z is not None:
            return float(self.config.floor_z)
        key = id(mesh)
        if key not in self._floor_cache:
            self._floor_cache[key] = estimate_floor_z(mesh)
        return self._floor_cache[key]

    def rays(
        self, head_pose: npt.ArrayLike
    ) -> tuple[FloatArray, FloatArray, npt.NDArray[np.int64]]:
        """(origin (3,), unit directions (N, 3), ray indices) cast from a head pose.

        Ray indices refer to the full (yaw set x pitch) grid, so cone-gated sweeps keep the set
        structure. Frames: the head pose's.
        """
        p, fwd, yaw = head_heading(head_pose)
        c, s = math.cos(yaw), math.sin(yaw)
        rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # row vectors: d @ rot
        d = self._base @ rot
        idx = np.arange(len(d), dtype=np.int64)
        cone = self.config.heading_cone
        if cone is not None and cone < 2 * math.pi:
            keep = d @ fwd >= math.cos(cone / 2.0)
            d = d[keep]
            idx = idx[keep]
        return p, d, idx

    def observe(
        self,
        engine: RayEngine,
        head_pose: npt.ArrayLike,
        frame_to_map: npt.ArrayLike | None = None,
        floor_z: float | None = None,
    ) -> Window:
        """Cast one sweep from ``head_pose`` and update the layer.

        The sweep's steps (see :mod:`augmap.hmd.sweep`): ray generation (:meth:`rays`),
        casting (``engine.intersect``), height-band classification (:meth:`classify`) and the
        free/occupied update (:meth:`update`).

        Args:
            engine: ray engine on the mesh.
            head_pose: 4x4 head pose (x forward, y left, z up) in the mesh's frame.
            frame_to_map: mesh frame -> map frame (rotation about z + translation); None when the
                mesh is already in the map frame.
            floor_z: floor height in the mesh frame (overrides the config and the estimate).
        Returns:
            The window of cells that changed (empty when nothing did).
        """
        t = check_vertical_transform(frame_to_map)
        head = np.asarray(head_pose, dtype=np.float64)
        if head.shape != (4, 4) or not np.isfinite(head).all():
            raise InputError(f"head pose must be a finite 4x4 matrix, got shape {head.shape}")
        floor = self.floor_for(engine.mesh, floor_z)
        p, d, idx = self.rays(head)
        if len(d) == 0:
            self.last = SweepStats(0, 0, 0, 0, Window(0, 0, 0, 0))
            return self.last.window
        hits = engine.intersect(p, d)
        sweep = self.classify(head, t, floor, d, idx, hits, face_normals(engine))
        return self.update(sweep)

    def classify(
        self,
        head: FloatArray,
        frame_to_map: FloatArray,
        floor: float,
        directions: FloatArray,
        idx: npt.NDArray[np.int64],
        hits: RayHits,
        normals: FloatArray,
    ) -> ClassifiedSweep:
        """Step 3: the height-band classification of a cast sweep, on the layer's cells.

        ``normals`` (F, 3) are the unit normals of the mesh's faces (:func:`face_normals`).
        """
        cfg = self.config
        t = frame_to_map
        p = head[:3, 3]
        head_h = float(p[2] - floor)
        spec = self.spec
        # mesh-frame xy -> map xy -> cell coordinates, as one 2x3 affine
        co, so = math.cos(spec.origin[2]), math.sin(spec.origin[2])
        to_grid = np.array([[co, so], [-so, co]]) / spec.resolution
        aff = np.empty((2, 3))
        aff[:, :2] = to_grid @ t[:2, :2]
        aff[:, 2] = to_grid @ (t[:2, 3] - np.asarray(spec.origin[:2]))
        n = len(directions)
        nan = np.full(n, np.nan)
        rays = SweepRays(
            np.ascontiguousarray(self._ray_set[idx]),
            np.ascontiguousarray(self._tan_pitch[idx]),
            np.empty(n),
            np.empty(n),
            np.empty(n),
            np.zeros(n, dtype=np.bool_),
            nan.copy(),
            nan.copy(),
            nan,
            np.empty(n),
            np.empty(n),
            np.zeros(n, dtype=np.bool_),
            np.empty(n),
            np.empty(n),
            np.empty(n),
        )
        n_hits = classify_rays(
            np.ascontiguousarray(hits.distance, dtype=np.float64),
            np.ascontiguousarray(hits.points, dtype=np.float64),
            np.ascontiguousarray(hits.triangle, dtype=np.int64),
            np.ascontiguousarray(p, dtype=np.float64),
            np.ascontiguousarray(directions, dtype=np.float64),
            normals,
            math.sin(cfg.back_face_tolerance) if cfg.back_faces else 2.0,
            math.sin(cfg.back_face_tolerance),
            np.ascontiguousarray(self._cos_pitch[idx]),
            head_h,
            float(floor),
            float(cfg.max_distance),
            float(cfg.z_min),
            float(cfg.z_max),
            bool(cfg.clear_above_band),
            bool(cfg.clear_on_miss),
            aff,
            rays,
        )
        og = aff[:, :2] @ p[:2] + aff[:, 2]
        set_yaw = self._yaws + head_heading(head)[2] + math.atan2(t[1, 0], t[0, 0]) - spec.origin[2]
        inv_res = 1.0 / spec.resolution
        lines = SetLines(
            float(og[0]), float(og[1]), np.cos(set_yaw) * inv_res, np.sin(set_yaw) * inv_res
        )
        mark_xy = np.stack([rays.mark_x, rays.mark_y], axis=1)
        links = self._links(idx, rays.mark, hits.points, mark_xy)
        return ClassifiedSweep(rays, lines, links, head_h, int(n_hits))

    def update(self, sweep: ClassifiedSweep) -> Window:
        """Step 4: apply a classified sweep to the layer; the window of cells that changed."""
        cfg = self.config
        p_ = cfg.params
        out = np.zeros(4, dtype=np.int64)
        n_cells = sweep_update(
            self.layer.logodds,
            self.span_lo,
            self.span_hi,
            sweep.rays,
            sweep.lines,
            sweep.links,
            sweep.head_h,
            float(cfg.hit_margin),
            float(cfg.z_min),
            float(cfg.z_max),
            float(cfg.max_distance),
            bool(cfg.shadows),
            LogOddsStep(p_.l_free, p_.l_occ, p_.l_min, p_.l_max, float(logit(p_.free_thresh))),
            out,
        )
        win = Window(int(out[0]), int(out[1]), int(out[2]), int(out[3]))
        n = len(sweep.rays.set)
        self.last = SweepStats(n, sweep.hits, int(sweep.rays.mark.sum()), int(n_cells), win)
        return win

    def _links(
        self,
        idx: npt.NDArray[np.int64],
        mark: npt.NDArray[np.bool_],
        points: FloatArray,
        mark_g: FloatArray,
    ) -> FloatArray:
        """Segments (L, 4) in cell coordinates joining in-band hits of neighbouring rays.

        Neighbours are the next pitch in a set and the same pitch in the next set (wrapping
        around a full circle); a pair is joined when its hits lie within ``link_distance``.
        """
        ld = self.config.link_distance
        ns, npch = len(self._yaws), len(self._pitches)
        if ld <= 0 or not mark.any():
            return np.zeros((0, 4))
        full = np.full(ns * npch, -1, dtype=np.int64)
        full[idx[mark]] = np.flatnonzero(mark)
        wrap = self._yaws[-1] + self.config.yaw_step - self._yaws[0] >= 2 * math.pi - 1e-9
        return link_segments(
            full.reshape(ns, npch),
            np.ascontiguousarray(points),
            np.ascontiguousarray(mark_g),
            float(ld),
            bool(wrap),
        )

    def layer_int8(self) -> I8Array:
        """ROS int8 values (-1 unknown, 0..100 probability) of the layer."""
        return self.layer.to_int8()

    def layer_trinary(self) -> I8Array:
        """-1 / 0 / 100 by the layer's thresholds."""
        return self.layer.to_trinary()


def full_projection(
    mesh: trimesh.Trimesh,
    spec: GridSpec,
    z_min: float = 0.05,
    z_max: float = 1.8,
    floor_z: float | None = None,
    frame_to_map: npt.ArrayLike | None = None,
) -> I8Array:
    """Project the whole mesh at once: int8 [iy, ix] on ``spec``.

    100 where any triangle has a part with height above the floor in [z_min, z_max]; 0 where
    only geometry below the band (the floor) lies; -1 where the mesh has nothing. Heights are in
    the mesh frame; ``frame_to_map`` places the mesh on the map (rotation about z + translation).
    """
    if z_max <= z_min:
        raise InputError(f"band z_max {z_max} must be above z_min {z_min}")
    t = check_vertical_transform(frame_to_map)
    floor = estimate_floor_z(mesh) if floor_z is None else float(floor_z)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    vm = v @ t[:3, :3].T + t[:3, 3]
    g = spec.world_to_grid(vm[:, :2])
    occ = np.zeros(spec.shape, dtype=np.uint8)
    below = np.zeros(spec.shape, dtype=np.uint8)
    _rasterise_band(
        np.ascontiguousarray(g[:, 0]),
        np.ascontiguousarray(g[:, 1]),
        np.ascontiguousarray(v[:, 2] - floor),
        np.ascontiguousarray(np.asarray(mesh.faces, dtype=np.int64)),
        float(z_min),
        float(z_max),
        occ,
        below,
    )
    out = np.full(spec.shape, -1, dtype=np.int8)
    out[below > 0] = 0
    out[occ > 0] = 100
    return out


# ------------------------------------------------------------------------------------------------
# alignment-aware mapping with a replayable observation log


@dataclass(frozen=True, slots=True)
class HmdObservation:
    """One sweep as recorded: the head pose in the headset frame and the epoch it was made in.

    Attributes:
        epoch: alignment epoch (see :class:`augmap.hmd.alignment.HmdAlignment`).
        head_pose: 4x4 head pose in the headset frame, row-major nested tuples.
        stamp: time of the sweep (s).
        engine: index of the ray engine (mesh version) it was cast into.
    """

    epoch: int
    head_pose: tuple[tuple[float, ...], ...]
    stamp: float
    engine: int

    def matrix(self) -> FloatArray:
        """The head pose as a 4x4 float64 matrix (headset frame)."""
        return np.asarray(self.head_pose, dtype=np.float64)


class HmdMapper:
    """The headset layer as the session keeps it: sweeps under an alignment, re-projectable.

    Observations are refused (:class:`~augmap.errors.StateError`, with the reason) while the
    alignment is not tracking. Each accepted sweep is recorded with its epoch, so when an
    epoch's alignment is refined or corrected, :meth:`sync` rebuilds the layer from the log
    with the new transforms instead of stacking the old, misplaced evidence under the new.
    """

    def __init__(
        self,
        spec: GridSpec,
        engine: RayEngine | None,
        alignment: HmdAlignment,
        config: HmdSensorConfig | None = None,
    ) -> None:
        self.lidar = VirtualLidar(spec, config)
        self.alignment = alignment
        self.engines: list[RayEngine] = [] if engine is None else [engine]
        self.observations: list[HmdObservation] = []
        self._used: dict[int, int] = {}  # epoch -> alignment version the layer was built with
        #: per observation (index): a 4x4 map-frame correction applied on top of its epoch's
        #: alignment when the layer is rebuilt (sweeps riding the robot's pose graph)
        self.corrections: dict[int, FloatArray] = {}

    @property
    def spec(self) -> GridSpec:
        """The grid the layer lives on."""
        return self.lidar.spec

    @property
    def config(self) -> HmdSensorConfig:
        """The virtual LiDAR's configuration."""
        return self.lidar.config

    def set_engine(self, engine: RayEngine, supersede: bool = False) -> None:
        """A new mesh (the headset refined its spatial map): used by later sweeps.

        With ``supersede`` the new mesh replaces the earlier ones for replays too (a mesh that
        only grew: re-projecting old sweeps into it is better, and the old meshes are freed).
        """
        if supersede:
            self.engines = [engine]
            self.observations = [replace(o, engine=0) for o in self.observations]
        else:
            self.engines.append(engine)

    def observe(self, head_pose: npt.ArrayLike, stamp: float | None = None) -> Window:
        """One sweep from a head pose in the headset frame; the changed window.

        Raises :class:`~augmap.errors.StateError` unless the alignment is tracking and a mesh
        has been given.
        """
        a = self.alignment.require_tracking()
        if not self.engines:
            raise StateError("no headset mesh yet: give one before sweeping")
        head = np.asarray(head_pose, dtype=np.float64)
        if head.shape != (4, 4) or not np.isfinite(head).all():
            raise InputError(f"head pose must be a finite 4x4 matrix, got shape {head.shape}")
        win = self.sync()
        obs = HmdObservation(
            a.epoch,
            tuple(tuple(float(v) for v in row) for row in head),
            time.time() if stamp is None else float(stamp),
            len(self.engines) - 1,
        )
        w = self.lidar.observe(self.engines[obs.engine], head, frame_to_map=a.matrix())
        self.observations.append(obs)
        self._used[a.epoch] = a.version
        return w.union(win)

    def stale(self) -> bool:
        """Whether some epoch's alignment changed since the layer was built."""
        eps = self.alignment.epochs
        return any(eps[e].version != v for e, v in self._used.items())

    def sync(self) -> Window:
        """Rebuild the layer if an epoch's alignment changed; the window that changed."""
        if not self.stale():
            return Window(0, 0, 0, 0)
        return self.rebuild()

    def correct(self, corrections: dict[int, FloatArray]) -> Window:
        """Move recorded sweeps by map-frame corrections (observation index -> 4x4, replacing
        earlier ones) and rebuild; the window that changed."""
        n = len(self.observations)
        for k, m in corrections.items():
            if not 0 <= int(k) < n:
                raise InputError(f"correction for sweep {k}: there are {n} sweeps")
            self.corrections[int(k)] = check_vertical_transform(m)
        return self.rebuild()

    def rebuild(self) -> Window:
        """Replay every recorded sweep with its epoch's current alignment."""
        before = self.lidar.layer.logodds.copy()
        self.lidar.reset()
        eps = self.alignment.epochs
        for k, obs in enumerate(self.observations):
            to_map = eps[obs.epoch].matrix()
            fix = self.corrections.get(k)
            if fix is not None:
                to_map = fix @ to_map
            self.lidar.observe(self.engines[obs.engine], obs.matrix(), frame_to_map=to_map)
        self._used = {e: eps[e].version for e in {o.epoch for o in self.observations}}
        diff = np.argwhere(before != self.lidar.layer.logodds)
        if len(diff) == 0:
            return Window(0, 0, 0, 0)
        lo = diff.min(axis=0)
        hi = diff.max(axis=0) + 1
        return Window(int(lo[1]), int(lo[0]), int(hi[1]), int(hi[0]))

    def grow_to(self, spec: GridSpec, offset: tuple[int, int]) -> None:
        """Move the layer onto a grown ``spec`` (old cell (ix, iy) is new (ix + dx, iy + dy))."""
        self.lidar.grow_to(spec, offset)

    def layer_int8(self) -> I8Array:
        """The layer as ROS int8 values."""
        return self.lidar.layer_int8()

    def register_to_map(
        self,
        robot: npt.ArrayLike,
        scan_band: tuple[float, float] = (0.1, 0.4),
        stamp: float | None = None,
    ) -> MapMatch:
        """Match the latest mesh's slice in ``scan_band`` (heights above the floor, where the
        robot's LiDAR scans) against the robot map (int8 on this mapper's spec) near the current
        alignment; an accepted match is fused into the alignment (which may refuse it as
        inconsistent: then the result says so). See :mod:`augmap.hmd.registration`.

        Raises :class:`~augmap.errors.StateError` unless tracking with a mesh.
        """
        a = self.alignment.require_tracking()
        if not self.engines:
            raise StateError("no headset mesh yet: give one before registering it")
        est = self.alignment.estimate()
        if est is None:  # a manual alignment: trust it to a few centimetres and a degree
            x, y, yaw, cov = a.x, a.y, a.yaw, np.diag([0.05**2, 0.05**2, math.radians(1.0) ** 2])
        else:
            x, y, yaw, cov = est
        mesh = self.engines[-1].mesh
        floor = self.lidar.floor_for(mesh)
        pts = mesh_slice_points(mesh, scan_band, floor, self.spec.resolution / 2)
        m = match_to_map(pts, robot, self.spec, (x, y, yaw), cov)
        if not m.accepted:
            return m
        try:
            self.alignment.measure(m.x, m.y, m.yaw, m.cov, "map", stamp=stamp)
        except InputError as e:
            return replace(m, accepted=False, reason=str(e))
        return m
