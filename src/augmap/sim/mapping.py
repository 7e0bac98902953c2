"""The collaborative mapping phase of the demo: robot SLAM, the headset, human edits, semantics.

The robot drives its exploration route (pure pursuit on its SLAM pose) and maps with augmap's
own SLAM on the simulated scans; meanwhile the headset wearer walks and looks around, the spatial
mesh grows, and the virtual 3D LiDAR projects what the wearer looks at (auto-mapping) into the
HMD layer; the wearer's scripted edits enter the edit log at their times; the RGB-D camera's
frames go through the ground-truth detector (with noise) into two semantic fusions (pinhole and
the paper's pixel-to-angle projection). Every few simulated seconds the maps are compared with
the ground truth, which gives the time each map needs to reach the target IoU.

Map IoU here is the IoU of the *free* (traversable) cells of a map and of the ground truth
inside the room: a cell is free in a map at or below the merge's free threshold (25) and free in
the truth when nothing lies in the robot's height band there. A table the LiDAR sees through is
free in the robot map and occupied in the truth, so it lowers the IoU; unexplored cells count as
not free, so the IoU grows as mapping proceeds.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from augmap.errors import InputError
from augmap.geometry import Pose2, pose2_to_pose3
from augmap.grid.spec import GridSpec
from augmap.sim.agents import DiffDriveRobot, PathFollower, Polyline, Wearer
from augmap.sim.sensors import (
    CameraConfig,
    HmdMeshConfig,
    Labels,
    Lidar2D,
    LidarConfig,
    RgbdCamera,
    RgbdFrame,
    Scene,
    SpatialMeshSensor,
    head_pose,
)
from augmap.sim.world import GroundTruth, World
from augmap.typing import I8Array

FREE_MAX = 25  # the merge's free threshold (ROS int8)


@dataclass(frozen=True)
class DetectorNoise:
    """Noise of the ground-truth detector (the issue's "semantics with noise")."""

    miss_rate: float = 0.05
    mask_jitter: int = 1
    false_positives: float = 0.05
    confusion: float = 0.0


@dataclass(frozen=True)
class MappingConfig:
    """Parameters of the mapping phase (times in simulated seconds)."""

    dt: float = 0.1
    resolution: float = 0.05
    semantic_resolution: float = 0.05
    semantic_min_points: int = 2
    explore_speed: float = 0.35
    hmd_period: float = 0.5
    hmd_engine_period: float = 1.0
    camera_period: float = 1.0
    eval_period: float = 2.0
    iou_target: float = 0.9
    max_time: float = 240.0
    lidar: LidarConfig = field(default_factory=LidarConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    hmd_mesh: HmdMeshConfig = field(default_factory=HmdMeshConfig)
    hmd_cone_deg: float = 100.0
    hmd_frame: tuple[float, float, float, float] = (7.9, 0.5, 1.6, 2.4)
    marker_on_robot: tuple[float, float, float] = (-0.15, 0.0, 0.45)
    marker_noise: tuple[float, float] = (0.01, 0.5)  # metres, degrees, at 1 m (grows with d)
    marker_period: float = 1.0  # the wearer's headset reports the marker at most this often
    marker_range: float = 3.0  # and only within this distance, facing it, in view
    register_period: float = 10.0  # match the headset's mesh against the robot map
    band: tuple[float, float] = (0.05, 1.3)
    detector: DetectorNoise = field(default_factory=DetectorNoise)
    slam: Any = None  # an augmap.slam.config.SlamConfig; None: the SLAM's defaults


@dataclass
class MappingResult:
    """Everything the mapping phase produced (layers on ``spec``, map frame = world frame)."""

    spec: GridSpec
    truth: GroundTruth
    robot: I8Array
    hmd: I8Array
    edit_codes: npt.NDArray[np.uint8]
    keepout: npt.NDArray[np.bool_]
    session: Any
    fusion: Any
    fusion_angle: Any
    mapper: Any
    robot_agent: DiffDriveRobot
    est_pose: Pose2
    mesh_sensor: SpatialMeshSensor
    alignment: Any
    alignment_error: tuple[float, float]
    true_path: list[tuple[float, float, float]]
    est_path: list[tuple[float, float, float]]
    wearer_path: list[tuple[float, float, float]]
    iou_timeline: list[tuple[float, float, float]]
    mapping_time_s: dict[str, float | None]
    single_view: dict[str, list[float]]
    sim_time: float
    wall_time: float
    steps: int
    frames: list[RgbdFrame]
    labels: Labels
    #: marker sightings fused / rejected and mesh-to-map matches accepted / refused
    alignment_counts: dict[str, int] = field(default_factory=dict)


def free_iou(data: I8Array, truth: GroundTruth) -> float:
    """IoU of free cells of a map and of the ground truth, inside the room."""
    from augmap.eval.metrics import mask_iou

    pred = (data >= 0) & (data <= FREE_MAX)
    ref = truth.occupancy == 0
    r = truth.region
    return float(mask_iou(pred[r], ref[r]))


def slam_layer(mapper: Any, spec: GridSpec) -> I8Array:
    """The SLAM robot map (its nodes' scans at their optimised poses) on the session's spec."""
    _, data = mapper.occupancy(spec=spec)
    return np.asarray(data, dtype=np.int8)


def objects_layer(fusion: Any, spec: GridSpec | None = None) -> I8Array:
    """Occupied footprints of the fused objects whose class blocks the robot (int8 100 / -1).

    On ``spec`` (default: the fusion's own grid), the footprint polygons rasterised.
    """
    from augmap.sim.world import rasterize

    spec = spec or fusion.spec
    out = np.full(spec.shape, -1, dtype=np.int8)
    polys = [o.polygon for o in fusion.objects() if o.action == "occupy"]
    if polys:
        out[rasterize(spec, polys)] = 100
    return out


def merged(
    robot: I8Array | None = None,
    hmd: I8Array | None = None,
    edits: npt.NDArray[np.uint8] | None = None,
    objects: I8Array | None = None,
    policy: str = "default",
) -> I8Array:
    """The augmented map of the given layers under a merge policy."""
    from augmap.merge.policy import Layers, merge_layers

    aug, _ = merge_layers(Layers(robot, hmd, edits, objects), policy=policy)
    return aug


def object_classes(world: World) -> list[str]:
    """Classes the detector reports for the map (objects that depth can see)."""
    return sorted({o.cls for o in world.all_objects() if o.material != "glass"})


def make_detector(noise: DetectorNoise, classes: list[str], seed: int) -> Any:
    """The ground-truth detector with the run's noise over ``classes``."""
    from augmap.semantic.detectors import GroundTruthDetector

    return GroundTruthDetector(
        miss_rate=noise.miss_rate,
        mask_jitter=noise.mask_jitter,
        false_positives=noise.false_positives,
        confusion=noise.confusion,
        classes_of_interest=classes,
        vocabulary=classes,
        seed=seed,
    )


def detector_frame(frame: RgbdFrame, labels: Labels) -> Any:
    """The semantic area's frame type from a simulated frame."""
    from augmap.semantic.detectors import RGBDFrame

    present = np.unique(frame.instance)
    classes = {int(i): labels.classes[int(labels.instance_class[i])] for i in present if i > 0}
    return RGBDFrame(
        color=frame.rgb,
        depth=frame.depth,
        instance=frame.instance,
        classes=classes,
        stamp=frame.stamp,
    )


def camera_mount_matrix(cfg: CameraConfig) -> npt.NDArray[np.float64]:
    """The camera's 4x4 mount on the robot (base <- optical frame)."""
    from augmap.semantic.projection import camera_mount

    return camera_mount(cfg.mount[0], cfg.mount[1], cfg.mount[2], pitch=math.radians(cfg.pitch_deg))


def intrinsics(cfg: CameraConfig) -> Any:
    """The semantic package's intrinsics of the simulated camera."""
    from augmap.semantic.camera import Intrinsics

    return Intrinsics(cfg.fx, cfg.fy, cfg.cx, cfg.cy, cfg.width, cfg.height)


def scan_record(scan: Any, t: float, odom: Pose2, mount_x: float) -> Any:
    """A SLAM scan record of a simulated scan at time ``t`` with odometry ``odom``."""
    from augmap.slam.logs import ScanRecord

    return ScanRecord(
        timestamp=t,
        timestamp_text=f"{t:.6f}",
        ranges=scan.ranges,
        angle_min=scan.angle_min,
        angle_increment=scan.angle_increment,
        range_min=scan.range_min,
        range_max=scan.range_max,
        odom=odom,
        laser_offset=Pose2(mount_x, 0.0, 0.0),
        source="SIM",
    )


def edit_codes(session: Any) -> npt.NDArray[np.uint8]:
    """The session's edit layer as the merge's decision codes (0 none, 1 free, 2 occupied)."""
    from augmap.edits.log import FREE, OCCUPIED

    e = session.layer("edits")
    out = np.zeros(e.shape, dtype=np.uint8)
    out[e == 0] = FREE
    out[e == 100] = OCCUPIED
    return out


def object_footprints(fusion: Any) -> list[Any]:
    """The fused objects as the session's footprints (blocking classes occupy their cells)."""
    return list(fusion.footprints())


def make_session(
    world: World, spec: GridSpec, db: Any = None, inflation_radius: float = 0.45
) -> Any:
    """The session the demo drives (robot radius from the world, nav2-like inflation)."""
    from augmap.merge.costmap import CostmapParams
    from augmap.session import Session

    params = CostmapParams(robot_radius=world.robot.radius, inflation_radius=inflation_radius)
    return Session(spec, db=db, costmap=params)


def run_mapping(
    world: World,
    cfg: MappingConfig,
    seed: int = 0,
    progress: Callable[[float, str], None] | None = None,
    session_factory: Callable[[GridSpec], Any] | None = None,
    observe: Callable[..., None] | None = None,
) -> MappingResult:
    """Run the collaborative mapping phase (see the module docstring).

    ``observe(kind, t, payload)``, when given, is told each step's laser scan with the SLAM
    pose (``"scan"``, ``(scan, pose)``) and the clock (``"tick"``), e.g. to record the run
    (:mod:`augmap.sim.runmcap`).

    The layers live in a :class:`augmap.session.Session` (made by ``session_factory``, in memory
    by default): the robot map, the HMD layer and the objects are pushed to it every
    ``eval_period``, the edits when the wearer makes them.
    """
    from augmap.edits.ops import parse_edit
    from augmap.hmd.alignment import HmdAlignment
    from augmap.hmd.mesh import make_engine
    from augmap.hmd.sensor import HmdMapper, HmdSensorConfig
    from augmap.semantic.fusion import SemanticFusion
    from augmap.slam.mapper import Mapper

    wall0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    spec = world.grid_spec(cfg.resolution, margin=0.5)
    truth = world.ground_truth(spec, None, cfg.band)
    labels = Labels.of_world(world)
    scene = Scene.build(world, labels=labels)
    lidar = Lidar2D(cfg.lidar)
    camera = RgbdCamera(cfg.camera)
    intr = intrinsics(cfg.camera)
    mount = camera_mount_matrix(cfg.camera)
    start = world.robot.start
    robot = DiffDriveRobot(start, rng=np.random.default_rng(seed + 1))
    route = [(start.x, start.y), *world.robot.explore]
    follower = PathFollower(Polyline(route), v_max=cfg.explore_speed)
    mapper = Mapper(cfg.slam)
    wearer = Wearer(world.hmd)
    mesh_sensor = SpatialMeshSensor(world, cfg.hmd_mesh, labels=labels, seed=seed + 2)
    # The headset maps in its own world frame (origin where it started, z up); the wearer
    # aligns it by looking at the marker on the robot (T_map_hmd from the sighting).
    hx, hy, hz, hyaw = cfg.hmd_frame
    T_world_hmd = head_pose(hx, hy, hyaw, 0.0, hz)
    T_hmd_world = np.linalg.inv(T_world_hmd)
    T_robot_marker = np.eye(4)
    T_robot_marker[:3, 3] = cfg.marker_on_robot
    T_robot_marker[:3, :3] = head_pose(0, 0, math.pi, 0.0, 0.0)[:3, :3]  # facing backwards
    align = HmdAlignment(marker_on_robot=T_robot_marker)
    hmd = HmdMapper(
        spec,
        None,
        align,
        HmdSensorConfig(
            z_min=cfg.band[0],
            z_max=cfg.band[1],
            floor_z=-hz,  # the floor in the headset's frame
            max_distance=4.0,
            yaw_step=math.radians(1.0),
            pitch_step=math.radians(1.5),
            heading_cone=math.radians(cfg.hmd_cone_deg),
        ),
    )
    engine_version = -1
    noise_xy, noise_deg = cfg.marker_noise
    sighting = T_hmd_world @ pose2_to_pose3(robot.pose) @ T_robot_marker
    nx, ny, nz = (float(v) for v in rng.normal(0.0, noise_xy, 3))
    sighting = sighting @ head_pose(
        nx, ny, math.radians(float(rng.normal(0.0, noise_deg))), 0.0, nz
    )
    align.from_marker(sighting, start, stamp=0.0)  # the SLAM pose at t = 0
    next_marker = cfg.marker_period
    marker_rng = np.random.default_rng(seed + 5)  # the other sensors' noise stays as it was
    next_register = cfg.register_period
    marker_counts = {"sightings": 1, "rejected": 0, "map_matches": 0, "map_refused": 0}
    session = (session_factory or (lambda s: make_session(world, s)))(spec)
    n_edits = 0
    pending = sorted(world.edits, key=lambda e: float(e.get("time", 0.0)))
    pose_pairs: list[tuple[Pose2, Pose2]] = []  # (true, SLAM) robot poses, for the edits
    classes = object_classes(world)
    detector = make_detector(cfg.detector, classes, seed + 3)
    # objects are polygons in metres: fuse them on a finer grid than the map's
    sem_spec = world.grid_spec(cfg.semantic_resolution, margin=0.5)
    fusion = SemanticFusion(sem_spec, _fusion_params(cfg, "pinhole"), classes=classes)
    fusion_angle = SemanticFusion(sem_spec, _fusion_params(cfg, "angle"), classes=classes)
    single: dict[str, list[float]] = {}
    true_path: list[tuple[float, float, float]] = []
    est_path: list[tuple[float, float, float]] = []
    wearer_path: list[tuple[float, float, float]] = []
    timeline: list[tuple[float, float, float]] = []
    reached: dict[str, float | None] = {"robot_only": None, "collaborative": None}
    frames: list[RgbdFrame] = []

    t = 0.0
    steps = 0
    est = start
    odom0 = start
    next_hmd = next_engine = next_cam = 0.0
    next_eval = cfg.eval_period
    while t < cfg.max_time:
        robot_done = follower.done(est)
        wearer_done = not wearer.active or wearer.finished(t)
        if robot_done and wearer_done:
            break
        # -- robot: control on the SLAM estimate, motion, scan, SLAM
        vl, vr = (0.0, 0.0) if robot_done else follower.command(est)
        robot.step(vl, vr, cfg.dt)
        t += cfg.dt
        steps += 1
        scan = lidar.scan(scene, robot.pose, rng=rng, stamp=t)
        est = mapper.add_scan(scan_record(scan, t, odom0 @ robot.odom, cfg.lidar.mount_x))
        if observe is not None:
            observe("tick", t)
            observe("scan", t, (scan, est))
        true_path.append((t, robot.pose.x, robot.pose.y))
        est_path.append((t, est.x, est.y))
        # -- headset: the spatial mesh grows, the virtual LiDAR projects what the wearer sees
        if wearer.active and not wearer_done and t >= next_hmd:
            next_hmd += cfg.hmd_period
            head = wearer.head_pose(t)
            head_hmd = T_hmd_world @ head  # what the headset reports, in its own frame
            mesh_sensor.observe(head)
            x, y, _, _ = wearer.state(t)
            wearer_path.append((t, x, y))
            if t >= next_engine and mesh_sensor.seen_faces > 0:
                next_engine += cfg.hmd_engine_period
                if mesh_sensor.version != engine_version:
                    mesh = mesh_sensor.mesh()
                    mesh.apply_transform(T_hmd_world)  # the headset's mesh, in its frame
                    hmd.set_engine(make_engine(mesh, "embree"), supersede=True)
                    engine_version = mesh_sensor.version
            if hmd.engines:
                hmd.observe(head_hmd, stamp=t)
            # the wearer sees the marker on the robot now and then: the alignment fuses it
            if t >= next_marker:
                next_marker += cfg.marker_period
                seen = marker_sighting(scene, head, robot.pose, T_robot_marker, cfg, marker_rng)
                if seen is not None:
                    marker_counts["sightings"] += 1
                    try:
                        align.from_marker(T_hmd_world @ seen[0], est, stamp=t, marker_sigma=seen[1])
                    except InputError:
                        marker_counts["rejected"] += 1
        # -- the wearer's edits
        if steps % 10 == 1:
            pose_pairs.append((robot.pose, est))
        while pending and float(pending[0].get("time", 0.0)) <= t:
            e = edit_on_map(dict(pending.pop(0)), pose_pairs)
            e.pop("time", None)
            parsed = parse_edit(e, n_edits, str(world.source or world.name))
            session.apply_edits([parsed], author=parsed.author or "wearer")
            n_edits += 1
        # -- semantics
        if t >= next_cam:
            next_cam += cfg.camera_period
            frame = camera.capture(scene, robot.pose, rng=rng, stamp=t, colour=len(frames) < 4)
            dets = detector.detect(detector_frame(frame, labels))
            fusion.integrate(frame.depth, dets, intr, est, mount, stamp=t)
            fusion_angle.integrate(frame.depth, dets, intr, est, mount, stamp=t)
            _single_views(single, dets, frame, intr, est, mount, sem_spec, truth, labels, cfg)
            if len(frames) < 4 and len(dets) >= 3:
                frames.append(frame)
        # -- compare with the ground truth
        if t >= next_eval:
            next_eval += cfg.eval_period
            if hmd.engines and t >= next_register:
                next_register += cfg.register_period
                match = hmd.register_to_map(session.layer("robot"), stamp=t)
                marker_counts["map_matches" if match.accepted else "map_refused"] += 1
            _push(session, mapper, spec, hmd, fusion, est, wearer.head_pose(t))
            r_iou = free_iou(merged(session.layer("robot"), policy="robot_only"), truth)
            c_iou = free_iou(session.layer("augmented"), truth)
            timeline.append((t, r_iou, c_iou))
            if reached["robot_only"] is None and r_iou >= cfg.iou_target:
                reached["robot_only"] = round(t, 2)
            if reached["collaborative"] is None and c_iou >= cfg.iou_target:
                reached["collaborative"] = round(t, 2)
        if progress is not None:
            progress(
                t,
                f"mapping t={t:5.1f}s  mesh {mesh_sensor.seen_faces} faces  "
                f"objects {len(fusion.objects())}",
            )
    _push(session, mapper, spec, hmd, fusion, est, wearer.head_pose(t))
    err = align.transform() @ T_hmd_world  # identity when the alignment is perfect
    align_err = (
        float(math.hypot(err[0, 3], err[1, 3])),
        float(abs(math.degrees(math.atan2(err[1, 0], err[0, 0])))),
    )
    return MappingResult(
        spec,
        truth,
        session.layer("robot"),
        session.layer("hmd"),
        edit_codes(session),
        session.keepout_mask() >= 50,
        session,
        fusion,
        fusion_angle,
        mapper,
        robot,
        est,
        mesh_sensor,
        align,
        align_err,
        true_path,
        est_path,
        wearer_path,
        timeline,
        reached,
        single,
        t,
        time.perf_counter() - wall0,
        steps,
        frames,
        labels,
        marker_counts,
    )


def edit_on_map(edit: dict[str, Any], pose_pairs: list[tuple[Pose2, Pose2]]) -> dict[str, Any]:
    """A scripted edit (world coordinates) as the wearer draws it: on the map they see.

    The wearer draws relative to what the displayed map shows (this wall, that door); the map
    is the robot's SLAM map, whose frame drifts from the world's. Each point is carried from
    the true pose of the nearest robot pose sample to its SLAM estimate (``E T^-1 p``), so an
    edit lands where the map holds the thing it outlines, not where the world does.
    """
    pts = edit.get("points")
    if not pose_pairs or not isinstance(pts, list) or not pts:
        return edit
    true = np.array([[a.x, a.y] for a, _ in pose_pairs])
    out = []
    for q in pts:
        if not (isinstance(q, list | tuple) and len(q) == 2):
            return edit  # the edit's own validation names what is wrong
        k = int(np.argmin(np.hypot(true[:, 0] - q[0], true[:, 1] - q[1])))
        a, b = pose_pairs[k]
        m = (b @ a.inverse()).apply(np.array([[float(q[0]), float(q[1])]]))[0]
        out.append([round(float(m[0]), 4), round(float(m[1]), 4)])
    return {**edit, "points": out}


def _push(
    session: Any,
    mapper: Any,
    spec: GridSpec,
    hmd: Any,
    fusion: Any,
    est: Pose2,
    head: npt.NDArray[np.float64],
) -> None:
    """Send the current robot map, HMD layer, objects and poses to the session."""
    session.set_robot_map(slam_layer(mapper, spec))
    hmd.sync()  # re-projected if the alignment was refined
    session.set_hmd_layer(hmd.layer_int8())
    session.set_objects(object_footprints(fusion))
    session.set_robot_pose(est)
    session.set_hmd_pose(head)


def marker_sighting(
    scene: Scene,
    head: npt.NDArray[np.float64],
    robot: Pose2,
    marker_on_robot: npt.NDArray[np.float64],
    cfg: MappingConfig,
    rng: np.random.Generator,
) -> tuple[npt.NDArray[np.float64], tuple[float, float]] | None:
    """The marker's pose in the world as the headset measures it (with noise), and the noise
    (m, rad), when the wearer can see it: within ``marker_range``, inside the headset camera's
    view, the marker's face turned to the head (within 60 degrees), nothing in between. The
    noise grows with the distance (``marker_noise`` at 1 m)."""
    marker = pose2_to_pose3(robot) @ marker_on_robot
    v = marker[:3, 3] - head[:3, 3]
    d = float(np.linalg.norm(v))
    if not (0.2 < d <= cfg.marker_range):
        return None
    u = v / d
    view = head[:3, :3].T @ u  # in the head frame: x forward, y left, z up
    h_half = math.radians(cfg.hmd_mesh.hfov_deg) / 2
    v_half = math.radians(cfg.hmd_mesh.vfov_deg) / 2
    if view[0] <= 0 or abs(math.atan2(view[1], view[0])) > h_half:
        return None
    if abs(math.atan2(view[2], view[0])) > v_half:
        return None
    if float(marker[:3, 0] @ -u) < math.cos(math.radians(60.0)):  # the face x axis, seen
        return None
    dist, _ = scene.caster.cast(head[:3, 3][None, :].copy(), u[None, :].copy())
    if float(dist[0]) < d - 0.05:
        return None
    sxy = cfg.marker_noise[0] * max(1.0, d)
    syaw = math.radians(cfg.marker_noise[1]) * max(1.0, d)
    nx, ny, nz = (float(x) for x in rng.normal(0.0, sxy, 3))
    return marker @ head_pose(nx, ny, float(rng.normal(0.0, syaw)), 0.0, nz), (sxy, syaw)


def _fusion_params(cfg: MappingConfig, model: str) -> Any:
    from augmap.semantic.fusion import FusionParams

    params: Any = {"model": model, "band": cfg.band, "min_points": cfg.semantic_min_points}
    return FusionParams(**params)


def _single_views(
    single: dict[str, list[float]],
    dets: list[Any],
    frame: RgbdFrame,
    intr: Any,
    pose: Pose2,
    mount: npt.NDArray[np.float64],
    spec: GridSpec,
    truth: GroundTruth,
    labels: Labels,
    cfg: MappingConfig,
) -> None:
    """Completeness of each object from this one view alone (a fresh fusion per detection)."""
    from augmap.eval.metrics import semantic_completeness
    from augmap.semantic.fusion import SemanticFusion

    for d in dets:
        if d.instance_id <= 0:
            continue
        name = labels.instance_names[d.instance_id]
        if name not in truth.footprints or truth.footprints[name][1].is_empty:
            continue
        cls = truth.footprints[name][0]
        if d.class_name != cls:
            continue
        one = SemanticFusion(spec, _fusion_params(cfg, "pinhole"), classes=[cls])
        one.integrate(frame.depth, [d], intr, pose, mount, stamp=frame.stamp)
        comp = semantic_completeness(spec, one.class_mask(cls), truth.footprints[name][1])
        single.setdefault(name, []).append(float(comp))
