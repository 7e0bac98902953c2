"""Simulated sensors, by ray casting on the world's mesh: 2D LiDAR, RGB-D camera, HMD mesh.

(Over 800 lines on purpose: every simulated sensor casts into one scene through one ray
caster, and the LiDAR, the RGB-D camera and the headset mesh must agree on it.)

All poses are in the ``map`` frame (REP 103: x forward, y left, z up). Rays are cast in batches
on an Embree BVH (trimesh + embreex); pedestrians are vertical cylinders intersected
analytically, so a moving crowd never forces a BVH rebuild.

- :class:`Lidar2D`: a planar scanner at its mounting height (RPLIDAR A2-like: 360 degrees at 1 or
  0.5 degree steps, 12 m), Gaussian range noise growing with range, random dropouts (NaN), no
  return as +inf (REP 117). Glass is invisible to it.
- :class:`RgbdCamera`: a depth camera (640 x 480, 70 x 43 degrees by default) returning z-depth
  with noise growing as the square of the range (structured light / stereo), a class image, an
  instance image and a shaded colour image. Glass is invisible to depth, so it is absent from all
  three; what lies behind it is seen instead.
- :class:`SpatialMeshSensor`: the headset's spatial mesh as it grows: rays from the head pose
  inside its depth camera's field of view mark the triangles seen so far; :meth:`mesh` returns
  those triangles (glass excluded, a depth sensor sees through it).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
import numpy.typing as npt

from augmap.geometry import Pose2
from augmap.sim.world import STRUCTURE_CLASSES, World, WorldObject
from augmap.typing import FloatArray, IntArray

# Optical frame (z forward, x right, y down) expressed in a body frame (x forward, y left, z up).
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def rotate(v: FloatArray, r: FloatArray) -> FloatArray:
    """Rotate (N, 3) vectors by a 3x3 matrix (v @ r.T) with plain column arithmetic.

    Faster than a BLAS matmul for tall, thin arrays, and independent of BLAS threading.
    """
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    out = np.empty_like(v)
    for i in range(3):
        out[:, i] = r[i, 0] * x + r[i, 1] * y + r[i, 2] * z
    return out


# ----------------------------------------------------------------------------------------------
# Labels and scenes


@dataclass(frozen=True)
class Labels:
    """Stable instance and class ids for one world.

    Instance 0 is nothing; 1..3 are the walls, floor and ceiling; then every object the world
    ever holds (:meth:`World.all_objects`), then the people. ``instance_class[i]`` is the class id
    of instance i and ``classes[c]`` the name of class c.
    """

    classes: tuple[str, ...]
    instance_names: tuple[str, ...]
    instance_class: npt.NDArray[np.int32]

    @staticmethod
    def of_world(world: World) -> Labels:
        """The labels of a world: structure classes first, then one instance per object."""
        classes = world.classes()
        cid = {c: i for i, c in enumerate(classes)}
        names = ["none", *STRUCTURE_CLASSES]
        cls = [0, cid["wall"], cid["floor"], cid["ceiling"]]
        for o in world.all_objects():
            names.append(o.id)
            cls.append(cid[o.cls] if o.cls in cid else cid["none"])
        for v in world.vehicles:
            names.append(v.id)
            cls.append(cid[v.cls] if v.cls in cid else cid["none"])
        for p in world.people:
            names.append(p.id)
            cls.append(cid["person"])
        return Labels(classes, tuple(names), np.asarray(cls, dtype=np.int32))

    def instance(self, name: str) -> int:
        """The instance id of an object (by name)."""
        return self.instance_names.index(name)

    def class_id(self, name: str) -> int:
        """The class id of a class name."""
        return self.classes.index(name)


class RayCaster:
    """First hits of rays on a triangle mesh (Embree through trimesh + embreex).

    Uses :func:`augmap.hmd.mesh.make_engine` when that module provides it, so that augmap has
    one ray engine; falls back to trimesh's Embree intersector otherwise.
    """

    def __init__(self, mesh: Any) -> None:
        self.mesh = mesh
        self._engine: Any = None
        self._embree: Any = None
        if len(mesh.faces) == 0:
            return
        try:
            from augmap.hmd.mesh import make_engine

            self._engine = make_engine(mesh)
        except Exception:
            from trimesh.ray.ray_pyembree import RayMeshIntersector

            self._embree = RayMeshIntersector(mesh)

    def cast(self, origins: FloatArray, dirs: FloatArray) -> tuple[FloatArray, IntArray]:
        """Distances (inf when nothing is hit) and face indices (-1) of the first hits.

        Args:
            origins: (N, 3) ray origins, metres, or (1, 3) shared by every ray.
            dirs: (N, 3) unit directions.
        """
        n = len(dirs)
        dist = np.full(n, np.inf)
        face = np.full(n, -1, dtype=np.int64)
        if n == 0 or (self._engine is None and self._embree is None):
            return dist, face
        if self._engine is not None:
            hit = self._engine.intersect(origins, dirs)
            d = np.asarray(hit.distance, dtype=np.float64)
            f = np.asarray(hit.triangle, dtype=np.int64)
            ok = np.isfinite(d) & (f >= 0)
            dist[ok] = d[ok]
            face[ok] = f[ok]
            return dist, face
        origins = np.broadcast_to(origins, dirs.shape)
        tri, ray, loc = self._embree.intersects_id(
            np.ascontiguousarray(origins), dirs, multiple_hits=False, return_locations=True
        )
        if len(ray):
            dist[ray] = np.linalg.norm(loc - origins[ray], axis=1)
            face[ray] = tri
        return dist, face


@dataclass
class Scene:
    """The triangles of a world state with per-face instance ids, ready for ray casting."""

    mesh: Any
    face_instance: npt.NDArray[np.int32]
    labels: Labels
    caster: RayCaster = field(repr=False)

    @staticmethod
    def build(
        world: World,
        objects: tuple[WorldObject, ...] | None = None,
        *,
        glass: bool = False,
        max_edge: float | None = None,
        labels: Labels | None = None,
        ceiling: bool = True,
    ) -> Scene:
        """Triangulate walls, floor, ceiling and objects.

        Args:
            world: the world.
            objects: the objects present (default: the initial ones).
            glass: include glass objects (False for LiDAR, depth and the spatial mesh).
            max_edge: subdivide so no triangle edge is longer (m), as a spatial mesh would be.
            labels: the world's labels (computed when omitted).
            ceiling: include the ceiling.
        """
        import trimesh

        labels = labels or Labels.of_world(world)
        objs = world.objects if objects is None else objects
        meshes: list[Any] = []
        inst: list[int] = []

        def add(m: Any, instance: int) -> None:
            meshes.append(m)
            inst.append(instance)

        sx, sy = world.size
        t = world.wall_thickness
        for w in world.walls():
            if w.material == "glass" and not glass:
                continue
            pose, size = w.box()
            add(_box_mesh((pose.x, pose.y, w.z + size[2] / 2), size, pose.yaw, max_edge), 1)
        if world.outline is None and not world.holes:
            add(_plane_mesh((-t, -t), (sx + t, sy + t), 0.0, max_edge, up=True), 2)
        else:
            from shapely.ops import unary_union

            plan = world.interior().buffer(t, join_style="mitre")
            holes = unary_union([h.polygon() for h in world.holes]) if world.holes else None
            floor = plan.difference(holes) if holes is not None else plan
            add(_polygon_mesh(floor, 0.0, max_edge, up=True), 2)
            for h in world.holes:
                add(_pit_mesh(h.polygon(), h.depth, max_edge), 2)
        if ceiling:
            if world.outline is None:
                add(_plane_mesh((-t, -t), (sx + t, sy + t), world.height, max_edge, up=False), 3)
            else:
                plan = world.interior().buffer(t, join_style="mitre")
                add(_polygon_mesh(plan, world.height, max_edge, up=False), 3)
        for o in objs:
            if o.material == "glass" and not glass:
                continue
            add(object_mesh(o, max_edge), labels.instance(o.id))
        counts = [len(m.faces) for m in meshes]
        mesh = trimesh.util.concatenate(meshes)
        face_instance = np.repeat(np.asarray(inst, dtype=np.int32), counts)
        return Scene(mesh, face_instance, labels, RayCaster(mesh))

    def cast(
        self, origins: FloatArray, dirs: FloatArray
    ) -> tuple[FloatArray, npt.NDArray[np.int32]]:
        """Distances and instance ids (0 for no hit) of the first hits."""
        dist, face = self.caster.cast(origins, dirs)
        inst = np.where(face >= 0, self.face_instance[np.maximum(face, 0)], 0).astype(np.int32)
        return dist, inst


def _grid_faces(nu: int, nv: int, flip: bool) -> IntArray:
    """Two triangles per cell of an (nu + 1) x (nv + 1) vertex grid (row-major)."""
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a = (i * (nv + 1) + j).ravel()
    b = a + (nv + 1)
    t1 = np.stack([a, b, b + 1], axis=1)
    t2 = np.stack([a, b + 1, a + 1], axis=1)
    f = np.vstack([t1, t2])
    return f[:, ::-1].copy() if flip else f


def _patch(
    origin: FloatArray, du: FloatArray, dv: FloatArray, max_edge: float | None, flip: bool
) -> tuple[FloatArray, IntArray]:
    """A flat rectangle origin + s du + t dv (s, t in [0, 1]) tessellated to max_edge."""
    lu, lv = float(np.linalg.norm(du)), float(np.linalg.norm(dv))
    nu = 1 if max_edge is None else max(1, math.ceil(lu / max_edge))
    nv = 1 if max_edge is None else max(1, math.ceil(lv / max_edge))
    s, t = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
    v = origin + s.reshape(-1, 1) * du + t.reshape(-1, 1) * dv
    return v, _grid_faces(nu, nv, flip)


def _plane_mesh(
    lo: tuple[float, float], hi: tuple[float, float], z: float, max_edge: float | None, up: bool
) -> Any:
    import trimesh

    v, f = _patch(
        np.array([lo[0], lo[1], z]),
        np.array([hi[0] - lo[0], 0, 0.0]),
        np.array([0, hi[1] - lo[1], 0.0]),
        max_edge,
        flip=not up,
    )
    return trimesh.Trimesh(v, f, process=False)


def _polygon_mesh(poly: Any, z: float, max_edge: float | None, up: bool) -> Any:
    """A flat (multi)polygon with holes at height z, triangulated (constrained Delaunay) and
    subdivided so no edge is longer than max_edge; faces up or down."""
    import shapely
    import trimesh

    tris = shapely.constrained_delaunay_triangles(poly)
    verts: list[FloatArray] = []
    for tri in tris.geoms:
        xy = np.asarray(tri.exterior.coords, dtype=np.float64)[:3]
        verts.append(np.column_stack([xy, np.full(3, z)]))
    if not verts:
        return trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), process=False)
    v = np.vstack(verts)
    f = np.arange(len(v)).reshape(-1, 3)
    # orient every triangle: counter-clockwise seen from above faces up
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    flip = (cross < 0) if up else (cross > 0)
    f[flip] = f[flip][:, ::-1]
    if max_edge is not None:
        v, f = trimesh.remesh.subdivide_to_size(v, f, max_edge)
    return trimesh.Trimesh(v, f, process=False)


def _pit_mesh(poly: Any, depth: float, max_edge: float | None) -> Any:
    """The inside of a hole in the floor: its side walls (facing in) and its bottom."""
    import trimesh

    pts = np.asarray(poly.exterior.coords, dtype=np.float64)
    if not poly.exterior.is_ccw:
        pts = pts[::-1]
    parts = [_polygon_mesh(poly, -depth, max_edge, up=True)]
    for (x0, y0), (x1, y1) in itertools.pairwise(pts):
        # walking counter-clockwise, the hole's inside is on the left: the face looks left
        v, f = _patch(
            np.array([x0, y0, -depth]),
            np.array([x1 - x0, y1 - y0, 0.0]),
            np.array([0.0, 0.0, depth]),
            max_edge,
            flip=True,
        )
        parts.append(trimesh.Trimesh(v, f, process=False))
    return trimesh.util.concatenate(parts)


def _box_mesh(
    centre: tuple[float, float, float],
    size: tuple[float, float, float],
    yaw: float,
    max_edge: float | None = None,
) -> Any:
    """A box with outward-facing triangles, each face tessellated to max_edge (m)."""
    import trimesh

    hx, hy, hz = (s / 2 for s in size)
    ex, ey, ez = np.array([2 * hx, 0, 0]), np.array([0, 2 * hy, 0]), np.array([0, 0, 2 * hz])
    lo = np.array([-hx, -hy, -hz])
    faces_def = [  # origin, du, dv with du x dv pointing outwards
        (lo, ey, ex),
        (lo + ez, ex, ey),  # bottom, top
        (lo, ex, ez),
        (lo + ey, ez, ex),  # -y, +y
        (lo, ez, ey),
        (lo + ex, ey, ez),  # -x, +x
    ]
    verts, faces, n = [], [], 0
    for o, du, dv in faces_def:
        v, f = _patch(o, du, dv, max_edge, flip=False)
        verts.append(v)
        faces.append(f + n)
        n += len(v)
    v = np.vstack(verts)
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    v = v @ rot.T + np.asarray(centre)
    return trimesh.Trimesh(v, np.vstack(faces), process=False)


def object_mesh(o: WorldObject, max_edge: float | None = None) -> Any:
    """The object's triangles in the map frame (box faces tessellated to max_edge)."""
    import trimesh

    c, s = math.cos(o.pose.yaw), math.sin(o.pose.yaw)
    parts = []
    for p in o.parts():
        if p.kind == "mesh":
            assert p.vertices is not None and p.faces is not None
            m = trimesh.Trimesh(p.vertices.copy(), p.faces, process=False)
        elif p.kind == "cylinder":
            m = trimesh.creation.cylinder(radius=p.size[0] / 2, height=p.size[2], sections=24)
            m.apply_translation(p.centre)
        else:
            m = _box_mesh(p.centre, p.size, 0.0, max_edge)
        parts.append(m)
    mesh = trimesh.util.concatenate(parts)
    tf = np.eye(4)
    tf[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    tf[:3, 3] = (o.pose.x, o.pose.y, 0.0)
    mesh.apply_transform(tf)
    return mesh


# ----------------------------------------------------------------------------------------------
# People as vertical cylinders


@dataclass(frozen=True)
class Crowd:
    """Moving bodies at one instant as vertical cylinders: centres (P, 2), radii, heights,
    instance ids and velocities. A person is one cylinder; a vehicle a row of them (one
    instance id)."""

    xy: FloatArray
    radius: FloatArray
    height: FloatArray
    instance: npt.NDArray[np.int32]
    velocity: FloatArray

    @staticmethod
    def empty() -> Crowd:
        """A crowd of no one."""
        z = np.zeros(0)
        return Crowd(np.zeros((0, 2)), z, z, np.zeros(0, dtype=np.int32), np.zeros((0, 2)))

    @staticmethod
    def of_world(world: World, t: float, labels: Labels) -> Crowd:
        """Where the world's people and vehicles are ``t`` seconds after the patrol starts
        (walking their scripted paths without giving way)."""
        agents = world.agents
        return Crowd.of_states(agents, [a.state(t) for a in agents], labels)

    @staticmethod
    def of_states(
        people: Sequence[Any],
        states: Sequence[tuple[float, float, float, float] | None],
        labels: Labels,
        headings: Sequence[float] | None = None,
    ) -> Crowd:
        """The agents (people and vehicles) at given states (x, y, vx, vy), None for those not
        in the room; a vehicle's body follows ``headings`` (default: its velocity's)."""
        xy: list[FloatArray] = []
        r: list[float] = []
        h: list[float] = []
        ids: list[int] = []
        vel: list[tuple[float, float]] = []
        for k, (p, st) in enumerate(zip(people, states, strict=True)):
            if st is None:
                continue
            heading = headings[k] if headings is not None else math.atan2(st[3], st[2])
            discs = p.discs(st[0], st[1], heading) if hasattr(p, "discs") else [st[:2]]
            for c in np.asarray(discs, dtype=np.float64).reshape(-1, 2):
                xy.append(c)
                r.append(p.radius)
                h.append(p.height)
                ids.append(labels.instance(p.id))
                vel.append((st[2], st[3]))
        if not xy:
            return Crowd.empty()
        return Crowd(
            np.asarray(xy, dtype=np.float64),
            np.asarray(r, dtype=np.float64),
            np.asarray(h, dtype=np.float64),
            np.asarray(ids, dtype=np.int32),
            np.asarray(vel, dtype=np.float64),
        )

    def __len__(self) -> int:
        return len(self.xy)

    def cast(
        self, origins: FloatArray, dirs: FloatArray
    ) -> tuple[FloatArray, npt.NDArray[np.int32]]:
        """First hits of rays on the cylinders (side and top cap): distance (inf) and instance."""
        n = len(dirs)
        best = np.full(n, np.inf)
        inst = np.zeros(n, dtype=np.int32)
        if len(self) == 0 or n == 0:
            return best, inst
        o = origins[:, None, :]
        d = dirs[:, None, :]
        c = self.xy[None, :, :]
        r = self.radius[None, :]
        h = self.height[None, :]
        ox = o[..., 0] - c[..., 0]
        oy = o[..., 1] - c[..., 1]
        a = d[..., 0] ** 2 + d[..., 1] ** 2
        b = 2 * (ox * d[..., 0] + oy * d[..., 1])
        cc = ox**2 + oy**2 - r**2
        disc = b * b - 4 * a * cc
        with np.errstate(invalid="ignore", divide="ignore"):
            sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
            t_side = (-b - sq) / (2 * a)
            z_side = o[..., 2] + t_side * d[..., 2]
            side_ok = (disc >= 0) & (a > 1e-12) & (t_side > 1e-6) & (z_side >= 0) & (z_side <= h)
            t_side = np.where(side_ok, t_side, np.inf)
            t_top = (h - o[..., 2]) / d[..., 2]
            px = ox + t_top * d[..., 0]
            py = oy + t_top * d[..., 1]
            top_ok = (np.abs(d[..., 2]) > 1e-12) & (t_top > 1e-6) & (px**2 + py**2 <= r**2)
            t_top = np.where(top_ok, t_top, np.inf)
        t = np.minimum(t_side, t_top)
        j = np.argmin(t, axis=1)
        best = t[np.arange(n), j]
        inst = np.where(np.isfinite(best), self.instance[j], 0).astype(np.int32)
        return best, inst


def cast_all(
    scene: Scene, crowd: Crowd, origins: FloatArray, dirs: FloatArray
) -> tuple[FloatArray, npt.NDArray[np.int32]]:
    """Nearest hit among the static scene and the people."""
    d0, i0 = scene.cast(origins, dirs)
    if len(crowd) == 0:
        return d0, i0
    d1, i1 = crowd.cast(origins, dirs)
    closer = d1 < d0
    return np.where(closer, d1, d0), np.where(closer, i1, i0).astype(np.int32)


# ----------------------------------------------------------------------------------------------
# 2D LiDAR


@dataclass(frozen=True)
class LidarConfig:
    """A planar scanner (defaults: RPLIDAR A2M12-like).

    Attributes:
        angle_increment_deg: 1.0 or 0.5 degrees (360 or 720 beams).
        range_min, range_max: metres.
        height: scan plane above the floor (m).
        mount_x: forward offset of the scanner on the robot (m).
        sigma0, sigma_per_m: range noise standard deviation sigma0 + sigma_per_m * range (m).
        dropout: probability that a beam returns nothing valid (reported as NaN).
    """

    angle_increment_deg: float = 1.0
    range_min: float = 0.15
    range_max: float = 12.0
    height: float = 0.2
    mount_x: float = 0.0
    sigma0: float = 0.008
    sigma_per_m: float = 0.002
    dropout: float = 0.01

    @property
    def beams(self) -> int:
        """Beams in a full turn."""
        return round(360.0 / self.angle_increment_deg)

    @property
    def angle_increment(self) -> float:
        """Angle between beams (rad)."""
        return math.radians(self.angle_increment_deg)

    @property
    def angle_min(self) -> float:
        """Angle of the first beam (rad)."""
        return -math.pi

    def angles(self) -> FloatArray:
        """Angles of every beam (rad), from ``angle_min``."""
        return np.asarray(
            self.angle_min + np.arange(self.beams) * self.angle_increment, dtype=np.float64
        )


@dataclass(frozen=True)
class SimScan:
    """One scan as a ROS ``sensor_msgs/LaserScan`` carries it, plus the true sensor pose."""

    stamp: float
    ranges: npt.NDArray[np.float32]
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    true_pose: Pose2
    instance: npt.NDArray[np.int32]

    def points(self, pose: Pose2 | None = None) -> FloatArray:
        """Valid hit points (N, 2) in the map frame through ``pose`` (default: the true pose)."""
        p = pose or self.true_pose
        a = self.angle_min + np.arange(len(self.ranges)) * self.angle_increment
        r = self.ranges.astype(np.float64)
        ok = np.isfinite(r) & (r > self.range_min) & (r < self.range_max)
        local = np.stack([r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok])], axis=1)
        return p.apply(local)


class Lidar2D:
    """A 2D LiDAR mounted on the robot (see :class:`LidarConfig`)."""

    def __init__(self, config: LidarConfig | None = None) -> None:
        self.config = config or LidarConfig()
        a = self.config.angles()
        self._local_dirs = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1)

    def sensor_pose(self, robot: Pose2) -> Pose2:
        """The laser's pose in the world for a robot pose."""
        return robot @ Pose2(self.config.mount_x, 0.0, 0.0)

    def scan(
        self,
        scene: Scene,
        robot: Pose2,
        crowd: Crowd | None = None,
        rng: np.random.Generator | None = None,
        stamp: float = 0.0,
    ) -> SimScan:
        """A scan from the robot's true pose (noise-free when rng is None)."""
        cfg = self.config
        sp = self.sensor_pose(robot)
        c, s = math.cos(sp.yaw), math.sin(sp.yaw)
        rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        dirs = rotate(self._local_dirs, rot)
        origins = np.tile([sp.x, sp.y, cfg.height], (len(dirs), 1))
        dist, inst = cast_all(scene, crowd or Crowd.empty(), origins, dirs)
        r = dist.copy()
        if rng is not None:
            hit = np.isfinite(r)
            r[hit] += rng.normal(0.0, 1.0, int(hit.sum())) * (cfg.sigma0 + cfg.sigma_per_m * r[hit])
            drop = rng.random(len(r)) < cfg.dropout
            r[drop] = np.nan
            inst[drop] = 0
        r[np.isfinite(r) & (r >= cfg.range_max)] = np.inf
        inst[~np.isfinite(r)] = 0
        return SimScan(
            stamp,
            r.astype(np.float32),
            cfg.angle_min,
            cfg.angle_increment,
            cfg.range_min,
            cfg.range_max,
            sp,
            inst,
        )


# ----------------------------------------------------------------------------------------------
# RGB-D camera


@dataclass(frozen=True)
class CameraConfig:
    """An RGB-D camera on the robot (defaults: the paper's 640 x 480 at 70 x 43 degrees).

    Attributes:
        width, height: pixels.
        hfov_deg, vfov_deg: fields of view (degrees); focal lengths follow from them.
        mount: (x, y, z) of the optical centre on the robot (m); the paper's D455 is at ~1 m.
        pitch_deg: downward tilt (degrees).
        range_min, range_max: valid depth (m).
        sigma0, sigma_per_m2: depth noise standard deviation sigma0 + sigma_per_m2 * z^2 (m).
        invalid: fraction of pixels with no depth (NaN).
    """

    width: int = 640
    height: int = 480
    hfov_deg: float = 70.0
    vfov_deg: float = 43.0
    mount: tuple[float, float, float] = (0.1, 0.0, 1.0)
    pitch_deg: float = 15.0
    range_min: float = 0.3
    range_max: float = 6.0
    sigma0: float = 0.001
    sigma_per_m2: float = 0.0025
    invalid: float = 0.005

    @property
    def fx(self) -> float:
        """Focal length along x (px) from the horizontal field of view."""
        return (self.width / 2) / math.tan(math.radians(self.hfov_deg) / 2)

    @property
    def fy(self) -> float:
        """Focal length along y (px) from the vertical field of view."""
        return (self.height / 2) / math.tan(math.radians(self.vfov_deg) / 2)

    @property
    def cx(self) -> float:
        """Principal point x (px), the image centre."""
        return (self.width - 1) / 2

    @property
    def cy(self) -> float:
        """Principal point y (px), the image centre."""
        return (self.height - 1) / 2

    @property
    def K(self) -> FloatArray:
        """The 3x3 camera matrix."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def scaled(self, factor: int) -> CameraConfig:
        """The same camera at 1/factor resolution (same fields of view)."""
        from dataclasses import replace

        return replace(self, width=self.width // factor, height=self.height // factor)


@dataclass(frozen=True)
class RgbdFrame:
    """One RGB-D frame with labels.

    Attributes:
        stamp: seconds.
        depth: (H, W) float32 z-depth in metres along the optical axis, NaN where invalid.
        instance: (H, W) int32 instance ids (see :class:`Labels`), 0 where nothing valid is seen.
        label: (H, W) uint8 class ids.
        rgb: (H, W, 3) uint8 colour (class colour, darker with distance).
        K: 3x3 intrinsics.
        T_map_camera: 4x4 pose of the optical frame (z forward, x right, y down) in the map.
        robot_pose: the robot's true pose when the frame was taken.
    """

    stamp: float
    depth: npt.NDArray[np.float32]
    instance: npt.NDArray[np.int32]
    label: npt.NDArray[np.uint8]
    rgb: npt.NDArray[np.uint8]
    K: FloatArray
    T_map_camera: FloatArray
    robot_pose: Pose2


_STRUCTURE_RGB = {
    "none": (0, 0, 0),
    "wall": (150, 150, 150),
    "floor": (110, 110, 110),
    "ceiling": (190, 190, 190),
}


@lru_cache(maxsize=8)
def class_colours(names: tuple[str, ...]) -> npt.NDArray[np.uint8]:
    """(len(names), 3) a colour per class: the semantic class palette for objects (the colours
    of every other picture and the web UI), greys for the room's structure, black for none."""
    from augmap.semantic.palette import class_colours as palette_colours

    pal = palette_colours(n for n in names if n not in _STRUCTURE_RGB)
    return np.array([_STRUCTURE_RGB.get(n, pal.get(n, (0, 0, 0))) for n in names], np.uint8)


class RgbdCamera:
    """A depth + label camera on the robot (see :class:`CameraConfig`)."""

    def __init__(self, config: CameraConfig | None = None) -> None:
        self.config = config or CameraConfig()
        cfg = self.config
        u, v = np.meshgrid(
            np.arange(cfg.width, dtype=np.float64), np.arange(cfg.height, dtype=np.float64)
        )
        rays = np.stack([(u - cfg.cx) / cfg.fx, (v - cfg.cy) / cfg.fy, np.ones_like(u)], axis=-1)
        rays = rays.reshape(-1, 3)  # z = 1, so z-depth = distance / |ray|
        norm = np.linalg.norm(rays, axis=1)
        self._unit = rays / norm[:, None]
        self._inv_norm = 1.0 / norm

    def camera_pose(self, robot: Pose2) -> FloatArray:
        """4x4 optical-frame pose in the map for a robot pose."""
        cfg = self.config
        p = math.radians(cfg.pitch_deg)
        c, s = math.cos(robot.yaw), math.sin(robot.yaw)
        rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        cp, sp = math.cos(p), math.sin(p)
        ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        m = np.eye(4)
        m[:3, :3] = rz @ ry @ R_BODY_OPTICAL
        mx, my, mz = cfg.mount
        m[:3, 3] = [robot.x + c * mx - s * my, robot.y + s * mx + c * my, mz]
        return m

    def capture(
        self,
        scene: Scene,
        robot: Pose2,
        crowd: Crowd | None = None,
        rng: np.random.Generator | None = None,
        stamp: float = 0.0,
        colour: bool = True,
    ) -> RgbdFrame:
        """Render depth, instances, classes (and colour) from the robot's true pose."""
        cfg = self.config
        T = self.camera_pose(robot)
        dirs = rotate(self._unit, T[:3, :3])
        origin = T[:3, 3].reshape(1, 3)
        dist, inst = cast_all(scene, crowd or Crowd.empty(), origin, dirs)
        z = dist * self._inv_norm
        valid = np.isfinite(z) & (z >= cfg.range_min) & (z <= cfg.range_max)
        if rng is not None:
            zn = z[valid]
            noise = rng.standard_normal(len(zn))
            z[valid] = zn + noise * (cfg.sigma0 + cfg.sigma_per_m2 * zn * zn)
            if cfg.invalid > 0:
                valid &= rng.random(len(z), dtype=np.float32) >= cfg.invalid
        depth = np.where(valid, z, np.nan).astype(np.float32).reshape(cfg.height, cfg.width)
        inst = np.where(valid, inst, 0).astype(np.int32)
        labels = scene.labels.instance_class[inst].astype(np.uint8)
        h, w = cfg.height, cfg.width
        if colour:
            # Class colour, darker with distance (a picture for people, not a photometric model).
            cols = class_colours(scene.labels.classes)[labels].astype(np.float32)
            zz = np.where(valid, z, 0.0).astype(np.float32)
            lum = 0.45 + 0.55 / (1.0 + 0.25 * zz)
            rgb = np.clip(cols * lum[:, None], 0, 255).astype(np.uint8).reshape(h, w, 3)
        else:
            rgb = np.zeros((h, w, 3), dtype=np.uint8)
        return RgbdFrame(
            stamp, depth, inst.reshape(h, w), labels.reshape(h, w), rgb, cfg.K, T, robot
        )


# ----------------------------------------------------------------------------------------------
# The headset's spatial mesh


def head_pose(x: float, y: float, yaw: float, pitch: float = 0.0, z: float = 1.6) -> FloatArray:
    """4x4 head pose in the map (body convention: x forward, z up); pitch > 0 looks down."""
    c, s = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    m = np.eye(4)
    m[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.array(
        [[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]]
    )
    m[:3, 3] = (x, y, z)
    return m


@dataclass(frozen=True)
class HmdMeshConfig:
    """The headset's depth sensing for spatial mapping (HoloLens-like).

    Attributes:
        hfov_deg, vfov_deg: field of view of the mapping camera (degrees).
        range_max: mapping range (m).
        rays_h, rays_v: rays cast per observation.
        max_edge: triangle size of the spatial mesh (m).
        vertex_noise: standard deviation of the mesh's vertex positions (m).
    """

    hfov_deg: float = 75.0
    vfov_deg: float = 60.0
    range_max: float = 3.5
    rays_h: int = 72
    rays_v: int = 54
    max_edge: float = 0.15
    vertex_noise: float = 0.005


class SpatialMeshSensor:
    """The spatial mesh a headset builds as its wearer looks around (what was seen so far)."""

    def __init__(
        self,
        world: World,
        config: HmdMeshConfig | None = None,
        objects: tuple[WorldObject, ...] | None = None,
        seed: int = 0,
        labels: Labels | None = None,
    ) -> None:
        import trimesh

        self.config = config or HmdMeshConfig()
        cfg = self.config
        self.scene = Scene.build(world, objects, glass=False, max_edge=cfg.max_edge, labels=labels)
        rng = np.random.default_rng(seed)
        v = np.asarray(self.scene.mesh.vertices, dtype=np.float64)
        noisy = v + rng.normal(0.0, cfg.vertex_noise, v.shape)
        self._vertices = noisy
        self._faces = np.asarray(self.scene.mesh.faces, dtype=np.int64)
        self.seen = np.zeros(len(self._faces), dtype=bool)
        self.version = 0
        h = math.tan(math.radians(cfg.hfov_deg) / 2)
        vv = math.tan(math.radians(cfg.vfov_deg) / 2)
        a, b = np.meshgrid(np.linspace(-h, h, cfg.rays_h), np.linspace(-vv, vv, cfg.rays_v))
        d = np.stack([np.ones_like(a), -a, -b], axis=-1).reshape(-1, 3)  # body: x fwd, y left
        self._dirs_body = d / np.linalg.norm(d, axis=1, keepdims=True)
        self._trimesh = trimesh

    def observe(self, head: FloatArray) -> int:
        """Cast the mapping rays from a 4x4 head pose; returns how many triangles became seen."""
        dirs = rotate(self._dirs_body, np.asarray(head)[:3, :3])
        origins = np.broadcast_to(np.asarray(head)[:3, 3], dirs.shape).copy()
        dist, face = self.scene.caster.cast(origins, dirs)
        ok = (face >= 0) & (dist <= self.config.range_max)
        new = np.unique(face[ok])
        new = new[~self.seen[new]]
        if len(new):
            self.seen[new] = True
            self.version += 1
        return len(new)

    @property
    def seen_faces(self) -> int:
        """Mesh faces the headset has seen so far."""
        return int(self.seen.sum())

    def mesh(self) -> Any:
        """The spatial mesh seen so far (trimesh.Trimesh, map frame, z up)."""
        faces = self._faces[self.seen]
        return self._trimesh.Trimesh(self._vertices, faces, process=False)

    def face_instance(self) -> npt.NDArray[np.int32]:
        """Instance id of each face of :meth:`mesh`."""
        return self.scene.face_instance[self.seen]
