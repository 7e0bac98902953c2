"""Headset benchmarks: ray engines, one virtual-LiDAR update, and the full projection.

One JSON object per line: {"bench", "value", "unit", "peer", "ratio", ...}. Every figure is
measured in this run, on the real copyroom scan (30,947 faces) and its real camera path:

- ``hmd_rays_per_s_<engine>``: first-hit rays per second of each available engine on the rays
  of full 360 x 90 sweeps from real head poses; peer: embree (the core dependency);
  ratio = ours / peer (higher is better). The numpy engine runs on a subset (it is the small-mesh
  reference, not a contender).
- ``hmd_update_ms_<engine>``: wall time of one ``VirtualLidar.observe`` (cast 32,400 rays, the
  per-sweep update with band gating, height spans and joined hits) at 5 cm; target <= 20 ms
  (30 Hz as the wearer looks around); peer: the same rays applied as independent beams with the
  foundation's ``OccupancyLayer.update_beams`` (the paper's per-ray update, no per-sweep
  merging), with the same engine; ratio = ours / peer (lower is better).
- ``hmd_update_ms_cone60``: the same update in auto-mapping mode, casting only the rays inside
  a 60 degree gaze cone (the default engine); peer: the full sweep with that engine.
- ``hmd_full_projection_ms``: ``full_projection`` of the whole mesh at 5 cm; peer: the
  straightforward Python loop that clips each triangle to the band and fills it with
  ``cv2.fillPoly``; ratio = ours / peer. ``agree`` is the fraction of cells both call occupied
  the same way.
- ``hmd_rays_vs_full_iou``: occupied-cell IoU of rays mode (112 sweeps along the real path)
  against the full projection (quality, not speed).
- ``hmd_warehouse_false_free_m2``: a generated 30 x 20 m warehouse (closed racks, open shelving
  with boards at 0.15 / 0.85 / 1.55 m, pallets, hanging ducts); the simulator's wearer walks the
  aisles for 90 s while the spatial mesh grows as the headset sees it (faces it never saw are
  missing), and the simulator's virtual LiDAR maps; value: area the headset layer calls free
  where the ground truth holds an obstacle in the robot's band (m^2); peer: the same sweeps with
  every ray clearing up to its hit (``shadows`` and ``back_faces`` off, the paper's rule);
  ratio = ours / peer (lower is better). ``free_recall`` is the share of the truly free floor
  found free (ours and the peer's).

Run: ``.venv/bin/python bench/hmd.py [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from augmap.datasets import dataset_path
from augmap.geometry import Pose2
from augmap.grid.occupancy import OccupancyLayer
from augmap.hmd.mesh import available_backends, estimate_floor_z, load_mesh, make_engine
from augmap.hmd.poses import read_poses, transform_poses
from augmap.hmd.project import grid_for_mesh
from augmap.hmd.sensor import HmdSensorConfig, VirtualLidar, full_projection, optical_to_head
from augmap.sim.agents import Wearer
from augmap.sim.sensors import HmdMeshConfig, Labels, SpatialMeshSensor
from augmap.sim.world import Door, RobotSetup, WearerSetup, World, WorldObject

UP = (-0.005, -0.804, -0.595)  # copyroom's up vector in mesh coordinates (SOURCES.md)


def emit(**kw: object) -> None:
    print(json.dumps(kw), flush=True)


def up_to_z(up: tuple[float, float, float]) -> npt.NDArray[np.float64]:
    u = np.asarray(up, dtype=float)
    u /= np.linalg.norm(u)
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(u, z)
    s, c = np.linalg.norm(v), float(u @ z)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    m = np.eye(4)
    m[:3, :3] = np.eye(3) + k + k @ k * ((1 - c) / s**2)
    return m


def _clip(poly: npt.NDArray[np.float64], level: float, below: bool) -> npt.NDArray[np.float64]:
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ina = a[2] <= level if below else a[2] >= level
        inb = b[2] <= level if below else b[2] >= level
        if ina:
            out.append(a)
        if ina != inb:
            t = (level - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.asarray(out).reshape(-1, 3)


def peer_full_projection(mesh, spec, z_lo: float, z_hi: float) -> npt.NDArray[np.uint8]:  # type: ignore[no-untyped-def]
    """Per-triangle Python loop: clip to the band, cv2.fillPoly (+ polylines for slivers)."""
    v = np.asarray(mesh.vertices)
    g = spec.world_to_grid(v[:, :2])
    pts = np.column_stack([g, v[:, 2]])
    img = np.zeros(spec.shape, dtype=np.uint8)
    for f in np.asarray(mesh.faces):
        tri = pts[f]
        if tri[:, 2].max() < z_lo or tri[:, 2].min() > z_hi:
            continue
        poly = _clip(_clip(tri, z_lo, False), z_hi, True)
        if len(poly) < 2:
            continue
        xy = np.floor(poly[:, :2]).astype(np.int32).reshape(-1, 1, 2)
        cv2.fillPoly(img, [xy], 1)
        cv2.polylines(img, [xy], True, 1)
    return img


def warehouse() -> World:
    """A 30 x 20 m warehouse: rows of closed racks and open shelving, pallets, hanging ducts,
    and a wearer walking every aisle."""
    objs: list[WorldObject] = []

    def add(cls: str, x: float, y: float, size: tuple[float, float, float], z: float = 0.0) -> None:
        objs.append(WorldObject(f"{cls}_{len(objs)}", cls, "box", Pose2(x, y, 0.0), size, z=z))

    rng = np.random.default_rng(0)
    aisles = []
    y, row = 2.0, 0
    while y < 17.5:
        for x in np.arange(2.0, 27.0, 2.5):
            if row % 2:  # open shelving: uprights and three boards, 1 m deep
                for ux in (x + 0.04, x + 2.36):
                    for uy in (y + 0.04, y + 0.96):
                        add("upright", ux, uy, (0.08, 0.08, 2.2))
                for bz in (0.15, 0.85, 1.55):
                    add("shelf_board", x + 1.2, y + 0.5, (2.4, 1.0, 0.05), z=bz)
            else:
                add("rack", x + 1.2, y + 0.5, (2.4, 1.0, float(rng.uniform(1.8, 2.6))))
        if row % 2 == 0:
            aisles.append(y + 2.3)
        y += 3.6 if row % 2 == 0 else 1.1
        row += 1
    for _ in range(6):
        add("pallet", float(rng.uniform(3, 27)), float(rng.uniform(1, 19)), (1.2, 0.8, 0.15))
    for _ in range(3):
        add("duct", float(rng.uniform(5, 25)), float(rng.uniform(2, 18)), (3.0, 0.3, 0.2), 1.05)
    path: list[tuple[float, float]] = []
    for i, a in enumerate(a for a in aisles if a < 19.5):
        path += [(1.0, a), (29.0, a)] if i % 2 == 0 else [(29.0, a), (1.0, a)]
    return World(
        name="warehouse",
        size=(30.0, 20.0),
        height=4.0,
        wall_thickness=0.2,
        doors=(Door("south", 15.0, 2.0, 2.5),),
        objects=tuple(objs),
        robot=RobotSetup(Pose2(1.0, 1.0, 0.0), 0.25, (), ()),
        hmd=WearerSetup(tuple(path), speed=0.7),
    )


def headset_walk(world: World, cfg: HmdSensorConfig, seconds: float) -> npt.NDArray[np.int8]:
    """The headset layer after the wearer walked ``seconds`` (the simulator's mesh and rates)."""
    mesh_sensor = SpatialMeshSensor(world, HmdMeshConfig(), labels=Labels.of_world(world), seed=2)
    wearer = Wearer(world.hmd)
    lidar = VirtualLidar(world.grid_spec(0.05, margin=0.5), cfg)
    engine = None
    version = -1
    for k in range(int(seconds / 0.5)):
        h = wearer.head_pose(0.5 * k)
        mesh_sensor.observe(h)
        if k % 2 == 0 and mesh_sensor.version != version and mesh_sensor.seen_faces:
            engine, version = make_engine(mesh_sensor.mesh(), "embree"), mesh_sensor.version
        if engine is not None:
            lidar.observe(engine, h)
    return lidar.layer_int8()


def warehouse_figure(seconds: float) -> None:
    world = warehouse()
    spec = world.grid_spec(0.05, margin=0.5)
    truth = world.ground_truth(spec, None, (0.05, 1.3))
    sim = {  # the simulator's headset (augmap.sim.mapping)
        "z_min": 0.05,
        "z_max": 1.3,
        "floor_z": 0.0,
        "max_distance": 4.0,
        "pitch_step": np.radians(1.5),
        "heading_cone": np.radians(100.0),
    }
    out = {}
    for name, extra in (("ours", {}), ("peer", {"shadows": False, "back_faces": False})):
        layer = headset_walk(world, HmdSensorConfig(**sim, **extra), seconds)
        free = (layer >= 0) & (layer <= 25) & truth.region
        wrong = free & (truth.occupancy == 100)
        right = free & (truth.occupancy == 0)
        out[name] = (
            float(wrong.sum() * spec.resolution**2),
            float(right.sum() / ((truth.occupancy == 0) & truth.region).sum()),
        )
    emit(
        bench="hmd_warehouse_false_free_m2",
        value=round(out["ours"][0], 2),
        unit="m^2",
        peer="every ray clears to its hit (shadows, back faces off)",
        ratio=round(out["ours"][0] / max(out["peer"][0], 1e-9), 4),
        peer_value=round(out["peer"][0], 2),
        free_recall=round(out["ours"][1], 4),
        peer_free_recall=round(out["peer"][1], 4),
        walked_s=seconds,
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = ap.parse_args()
    warehouse_figure(45.0 if args.quick else 90.0)
    mesh_path = dataset_path("meshes", "copyroom", "copyroom_c2000_opt.ply")
    zip_path = dataset_path("meshes", "copyroom", "copyroom_gt_poses.zip")
    if mesh_path is None or zip_path is None:
        print("copyroom data absent (../shared/datasets/meshes/copyroom)", file=sys.stderr)
        return 1
    m = up_to_z(UP)
    with tempfile.TemporaryDirectory() as tmp:
        tf = Path(tmp) / "up.txt"
        np.savetxt(tf, m)
        mesh = load_mesh(mesh_path, transform=tf)
    heads = optical_to_head(transform_poses(m, read_poses(zip_path).poses))
    floor = estimate_floor_z(mesh)
    spec = grid_for_mesh(mesh, 0.05)
    cfg = HmdSensorConfig(floor_z=floor)
    reps = 20 if args.quick else 60
    poses = heads[:: max(1, len(heads) // reps)][:reps]

    # -- ray engines ------------------------------------------------------------------------
    probe = VirtualLidar(spec, cfg)
    rays = [probe.rays(h)[:2] for h in poses]
    n_rays = sum(len(d) for _, d in rays)
    rates: dict[str, float] = {}
    engines = {b: make_engine(mesh, b) for b in available_backends() if b != "numpy"}
    for name, eng in engines.items():
        eng.intersect(*rays[0])  # warm up
        best = []
        for _ in range(3):
            t0 = time.perf_counter()
            for o, d in rays:
                eng.intersect(o, d)
            best.append(time.perf_counter() - t0)
        rates[name] = n_rays / min(best)
    np_eng = make_engine(mesh, "numpy")
    o, d = rays[0]
    sub = d[:: max(1, len(d) // 300)]
    t0 = time.perf_counter()
    np_eng.intersect(o, sub)
    rates["numpy"] = len(sub) / (time.perf_counter() - t0)
    base = rates.get("embree")
    for name, rate in rates.items():
        emit(
            bench=f"hmd_rays_per_s_{name}",
            value=round(rate),
            unit="rays/s",
            peer="embree",
            ratio=round(rate / base, 3) if base else None,
            faces=len(mesh.faces),
        )

    # -- one update ---------------------------------------------------------------------------
    for name, eng in engines.items():
        lidar = VirtualLidar(spec, cfg)
        lidar.observe(eng, poses[0])  # compile / warm up
        ours = []
        for h in poses:
            t0 = time.perf_counter()
            lidar.observe(eng, h)
            ours.append(time.perf_counter() - t0)
        layer = OccupancyLayer(spec, cfg.params)
        peer = []
        for h in poses:
            t0 = time.perf_counter()
            p, dd, _ = probe.rays(h)
            hits = eng.intersect(p, dd)
            hit = hits.hit
            horiz = np.where(
                hit, hits.distance * np.cos(np.arcsin(np.clip(dd[:, 2], -1, 1))), np.inf
            )
            ok = hit & (horiz <= cfg.max_distance)
            hz = hits.points[:, 2] - floor
            mark = ok & (hz >= cfg.z_min) & (hz <= cfg.z_max)
            layer.update_beams(p[:2], hits.points[ok, :2], mark[ok])
            peer.append(time.perf_counter() - t0)
        med, pmed = statistics.median(ours), statistics.median(peer)
        emit(
            bench=f"hmd_update_ms_{name}",
            value=round(med * 1e3, 2),
            unit="ms",
            peer="per-beam OccupancyLayer.update_beams",
            ratio=round(med / pmed, 3),
            peer_value=round(pmed * 1e3, 2),
            p95=round(float(np.percentile(ours, 95)) * 1e3, 2),
            target_ms=20.0,
            rays=cfg.ray_count,
            resolution=spec.resolution,
        )

    # -- auto-mapping: only the gaze cone is cast ------------------------------------------------
    cone_cfg = HmdSensorConfig(floor_z=floor, heading_cone=np.radians(60.0))
    eng = make_engine(mesh)
    lidar = VirtualLidar(spec, cone_cfg)
    lidar.observe(eng, poses[0])
    cone = []
    n_cast = []
    for h in poses:
        t0 = time.perf_counter()
        lidar.observe(eng, h)
        cone.append(time.perf_counter() - t0)
        n_cast.append(lidar.last.rays if lidar.last else 0)
    emit(
        bench="hmd_update_ms_cone60",
        value=round(statistics.median(cone) * 1e3, 2),
        unit="ms",
        peer="full 360 x 90 sweep",
        ratio=round(statistics.median(cone) / med, 3),
        rays=int(statistics.median(n_cast)),
        engine=eng.name,
        target_ms=20.0,
    )

    # -- full projection ------------------------------------------------------------------------
    full_projection(mesh, spec, cfg.z_min, cfg.z_max, floor_z=floor)  # compile
    times = []
    for _ in range(10 if args.quick else 30):
        t0 = time.perf_counter()
        full = full_projection(mesh, spec, cfg.z_min, cfg.z_max, floor_z=floor)
        times.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    peer_img = peer_full_projection(mesh, spec, floor + cfg.z_min, floor + cfg.z_max)
    t_peer = time.perf_counter() - t0
    agree = float(((full == 100) == (peer_img > 0)).mean())
    emit(
        bench="hmd_full_projection_ms",
        value=round(min(times) * 1e3, 2),
        unit="ms",
        peer="python loop + cv2.fillPoly",
        ratio=round(min(times) / t_peer, 4),
        peer_value=round(t_peer * 1e3, 1),
        agree=round(agree, 4),
        faces=len(mesh.faces),
        resolution=spec.resolution,
        cells=spec.width * spec.height,
    )

    # -- quality: rays mode vs full projection ----------------------------------------------------
    lidar = VirtualLidar(spec, cfg)
    eng = make_engine(mesh)
    for h in heads[::40]:
        lidar.observe(eng, h)
    tri = lidar.layer_trinary()
    occ_r, occ_f = tri == 100, full == 100
    iou = float((occ_r & occ_f).sum() / (occ_r | occ_f).sum())
    emit(
        bench="hmd_rays_vs_full_iou",
        value=round(iou, 4),
        unit="IoU",
        peer="full projection",
        ratio=round(iou, 4),
        sweeps=len(heads[::40]),
        free_on_geometry=int(((tri == 0) & occ_f).sum()),
        occupied_cells=int(occ_f.sum()),
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
