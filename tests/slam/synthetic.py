"""A synthetic 2D world for SLAM tests: wall segments, an exact ray caster, a loop drive."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from augmap.geometry import Pose2
from augmap.slam.logs import ScanRecord
from augmap.slam.mapper import Mapper

F64Array = npt.NDArray[np.float64]


def box(x0: float, y0: float, x1: float, y1: float) -> list[tuple[float, float, float, float]]:
    return [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)]


def loop_world() -> F64Array:
    """A 24 x 16 m ring corridor (about 2.5 m wide) with doors, pillars and alcoves."""
    segs: list[tuple[float, float, float, float]] = []
    segs += box(0, 0, 24, 16)
    segs += box(2.5, 2.5, 21.5, 13.5)
    for x, y in [(6, 0.5), (12, 15.5), (18, 0.5), (0.5, 8), (23.5, 5), (9, 15.5), (15, 0.5)]:
        segs += box(x - 0.2, y - 0.2, x + 0.2, y + 0.2)
    # alcoves / door frames on the inner block
    segs += [
        (7, 2.5, 7, 3.2),
        (8, 2.5, 8, 3.2),
        (14, 13.5, 14, 12.8),
        (16, 13.5, 16, 12.8),
        (21.5, 7, 20.8, 7),
        (2.5, 10, 3.3, 10),
        (11, 2.5, 11, 3.0),
        (19, 13.5, 19, 12.9),
    ]
    return np.array(segs, dtype=np.float64)


def raycast(segs: F64Array, pose: Pose2, angles: F64Array, max_range: float) -> F64Array:
    """Exact ranges of rays from pose (laser frame angles) to the nearest segment (inf if none)."""
    ox, oy = pose.x, pose.y
    a = angles + pose.yaw
    dx, dy = np.cos(a)[:, None], np.sin(a)[:, None]
    sx, sy = segs[:, 0][None, :], segs[:, 1][None, :]
    ex, ey = (segs[:, 2] - segs[:, 0])[None, :], (segs[:, 3] - segs[:, 1])[None, :]
    den = dx * ey - dy * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((sx - ox) * ey - (sy - oy) * ex) / den
        u = ((sx - ox) * dy - (sy - oy) * dx) / den
    ok = (np.abs(den) > 1e-12) & (t > 1e-9) & (u >= 0) & (u <= 1)
    t = np.where(ok, t, np.inf)
    r = t.min(axis=1)
    r[r > max_range] = np.inf
    return r


def loop_path(step: float = 0.1, laps: float = 1.15) -> list[Pose2]:
    """Poses along the centre of the ring corridor, counter-clockwise, with rounded corners."""
    pts = np.array([[1.25, 1.25], [22.75, 1.25], [22.75, 14.75], [1.25, 14.75]])
    total = []
    perim = 2 * (21.5 + 13.5)
    n = int(perim * laps / step)
    for k in range(n):
        s = (k * step) % perim
        for i in range(4):
            a, b = pts[i], pts[(i + 1) % 4]
            seg = float(np.linalg.norm(b - a))
            if s <= seg:
                p = a + (b - a) * (s / seg)
                yaw = math.atan2(b[1] - a[1], b[0] - a[0])
                total.append(Pose2(float(p[0]), float(p[1]), yaw))
                break
            s -= seg
    # smooth the heading through the corners (a robot turns gradually)
    yaws = np.unwrap([p.yaw for p in total])
    k = 7
    sm = np.convolve(np.pad(yaws, (k, k), mode="edge"), np.ones(2 * k + 1) / (2 * k + 1), "valid")
    return [Pose2(p.x, p.y, float(y)) for p, y in zip(total, sm, strict=True)]


def make_scans(
    truth: list[Pose2],
    seed: int = 0,
    odom_drift: float = 0.02,
    odom_noise: tuple[float, float] = (0.005, 0.003),
    range_noise: float = 0.01,
    n_beams: int = 180,
    max_range: float = 30.0,
    with_odom: bool = True,
    dt: float = 0.2,
) -> list[ScanRecord]:
    """Scans along ``truth`` with odometry that drifts (yaw bias ``odom_drift`` rad/m)."""
    rng = np.random.default_rng(seed)
    segs = loop_world()
    angles = -math.pi / 2 + math.pi / n_beams * np.arange(n_beams)
    scans: list[ScanRecord] = []
    odom = truth[0]
    for i, p in enumerate(truth):
        if i > 0:
            d = truth[i - 1].between(p)
            dist = d.translation_norm()
            d = Pose2(
                d.x * (1 + rng.normal(0, odom_noise[0] * 10)) + rng.normal(0, odom_noise[0]),
                d.y + rng.normal(0, odom_noise[0]),
                d.yaw + odom_drift * dist + rng.normal(0, odom_noise[1]),
            )
            odom = odom @ d
        r = raycast(segs, p, angles, max_range)
        r = np.where(np.isfinite(r), r + rng.normal(0, range_noise, r.shape), max_range + 1.0)
        stamp = 1000.0 + dt * i
        scans.append(
            ScanRecord(
                timestamp=stamp,
                timestamp_text=f"{stamp:.6f}",
                ranges=r.astype(np.float32),
                angle_min=-math.pi / 2,
                angle_increment=math.pi / n_beams,
                range_min=0.0,
                range_max=max_range + 1.0,
                odom=odom if with_odom else None,
                index=i,
            )
        )
    return scans


# ----------------------------------------------------------------------------------------------
# Stress worlds: repeated doors along a featureless corridor, glass, people; any laser geometry


def corridor_world(length: float = 30.0, width: float = 2.0, door_every: float = 2.0) -> F64Array:
    """A long corridor whose walls have identical door recesses every ``door_every`` metres, with
    one distinct room at each end (the only features that tell one door from the next)."""
    segs: list[tuple[float, float, float, float]] = []
    h = width / 2.0
    for side in (-1.0, 1.0):
        y = side * h
        x = 0.0
        while x < length:
            d0, d1 = x + 0.6, x + 1.4  # a 0.8 m door, 0.3 m deep
            segs.append((x, y, d0, y))
            segs += [(d0, y, d0, y + side * 0.3), (d0, y + side * 0.3, d1, y + side * 0.3)]
            segs.append((d1, y + side * 0.3, d1, y))
            segs.append((d1, y, min(x + door_every, length), y))
            x += door_every
    # end rooms: an L at the start, a pillar and a slanted wall at the far end
    segs += [(0.0, -h, -3.0, -h), (-3.0, -h, -3.0, h + 2.0), (-3.0, h + 2.0, 0.0, h + 2.0)]
    segs += [(0.0, h + 2.0, 0.0, h)]
    segs += [(length, -h, length + 2.5, -h - 1.0), (length + 2.5, -h - 1.0, length + 3.0, h)]
    segs += [(length + 3.0, h, length, h)]
    segs += box(length + 1.0, -0.3, length + 1.4, 0.1)
    return np.array(segs, dtype=np.float64)


def corridor_path(length: float = 30.0, step: float = 0.1) -> list[Pose2]:
    """Down the corridor's centre line, a turn in the far room, and back to the start."""
    out: list[Pose2] = []
    x = -1.5
    while x < length + 1.0:
        out.append(Pose2(x, 0.0, 0.0))
        x += step
    n_turn = 30
    for k in range(1, n_turn + 1):  # a U-turn on the spot
        out.append(Pose2(x, 0.0, math.pi * k / n_turn))
    while x > -1.5:
        x -= step
        out.append(Pose2(x, 0.0, math.pi))
    return out


def raycast_world(
    segs: F64Array,
    pose: Pose2,
    angles: F64Array,
    max_range: float,
    glass: F64Array | None = None,
    people: F64Array | None = None,
    person_radius: float = 0.2,
) -> tuple[F64Array, npt.NDArray[np.bool_]]:
    """Ranges (inf beyond ``max_range``) and which beams hit glass (no return: a laser sees
    through or is deflected by it). ``people`` are (k, 2) circle centres, opaque."""
    r = raycast(segs, pose, angles, np.inf)
    nor = np.zeros(len(angles), dtype=bool)
    if glass is not None and len(glass):
        rg = raycast(glass, pose, angles, np.inf)
        nor = rg < r
        r = np.minimum(r, rg)
    if people is not None and len(people):
        a = angles + pose.yaw
        d = np.stack([np.cos(a), np.sin(a)], axis=1)
        for cx, cy in people:
            ox, oy = pose.x - cx, pose.y - cy
            b = d[:, 0] * ox + d[:, 1] * oy
            disc = b * b - (ox * ox + oy * oy - person_radius**2)
            t = -b - np.sqrt(np.maximum(disc, 0.0))
            hit = (disc > 0) & (t > 0) & (t < r)
            r = np.where(hit, t, r)
            nor &= ~hit
    r = np.where(r > max_range, np.inf, r)
    return r, nor


def laser_angles(n_beams: int, fov_deg: float = 180.0) -> tuple[float, float]:
    """(angle_min, increment) of an ``n_beams`` laser over ``fov_deg``: an odd count spans the
    field of view end to end (181 beams at 1 deg), an even one in equal steps from -fov/2."""
    fov = math.radians(fov_deg)
    inc = fov / (n_beams - 1) if n_beams % 2 == 1 else fov / n_beams
    return -fov / 2.0, inc


def drive(
    segs: F64Array,
    truth: list[Pose2],
    seed: int = 0,
    n_beams: int = 180,
    fov_deg: float = 180.0,
    max_range: float = 30.0,
    no_return: float = math.inf,
    range_noise: float = 0.01,
    odom_yaw_bias: float = 0.0,
    odom_noise: tuple[float, float] = (0.005, 0.003),
    odom_scale: float = 0.0,
    glass: F64Array | None = None,
    people: list[tuple[tuple[float, float], tuple[float, float]]] | None = None,
    dt: float = 0.2,
    with_odom: bool = True,
) -> list[ScanRecord]:
    """Scans along ``truth`` in the world ``segs``.

    ``no_return`` is what the laser writes for a beam without a return (inf, a SICK sentinel
    such as 81.91, or its max range); ``range_max`` of each scan is set so that the reading is a
    no-return for the reader. Odometry: a yaw bias (rad per metre), per-step noise (translation
    m, yaw rad) and a distance scale error. ``people`` walk from ``a`` to ``b`` (m/s along the
    segment, back and forth) as ``((ax, ay), (bx, by))`` at 1 m/s.
    """
    rng = np.random.default_rng(seed)
    amin, inc = laser_angles(n_beams, fov_deg)
    angles = amin + inc * np.arange(n_beams)
    scans: list[ScanRecord] = []
    odom = truth[0]
    rmax_field = no_return if math.isfinite(no_return) else max_range + 1.0
    for i, p in enumerate(truth):
        if i > 0:
            d = truth[i - 1].between(p)
            dist = d.translation_norm()
            d = Pose2(
                d.x * (1 + odom_scale) + rng.normal(0, odom_noise[0]),
                d.y + rng.normal(0, odom_noise[0]),
                d.yaw + odom_yaw_bias * dist + rng.normal(0, odom_noise[1]),
            )
            odom = odom @ d
        t = dt * i
        ppl = None
        if people:
            ppl_list = []
            for (ax, ay), (bx, by) in people:
                span = math.hypot(bx - ax, by - ay)
                u = (t % (2 * span)) / span
                u = u if u <= 1.0 else 2.0 - u
                ppl_list.append((ax + u * (bx - ax), ay + u * (by - ay)))
            ppl = np.array(ppl_list)
        r, nor = raycast_world(segs, p, angles, max_range, glass, ppl)
        valid = np.isfinite(r) & ~nor
        noisy = r + rng.normal(0, range_noise, r.shape)
        out = np.where(valid, np.minimum(noisy, max_range), no_return)
        stamp = 1000.0 + t
        scans.append(
            ScanRecord(
                timestamp=stamp,
                timestamp_text=f"{stamp:.6f}",
                ranges=out.astype(np.float32),
                angle_min=amin,
                angle_increment=inc,
                range_min=0.0,
                range_max=rmax_field if math.isfinite(no_return) else math.inf,
                odom=odom if with_odom else None,
                index=i,
            )
        )
    return scans


def closure_errors(mapper: Mapper, truth: list[Pose2]) -> list[tuple[float, float]]:
    """(translation m, |yaw| rad) error of each loop closure kept in the graph, against the truth.

    A closure puts node j at a pose in submap i's frame. The submap's grid near that pose was
    drawn from the submap's own nodes there, so the frame is placed in the world through the
    submap node nearest to the matched pose (its true pose and its local-SLAM pose): the error
    is then that of the match itself (a wrong place, a door taken for the next door), not of the
    submap's drift since its first node.
    """
    out = []
    removed = set(mapper.graph.removed)
    for i, c in enumerate(mapper.graph.constraints):
        if c.kind != "loop" or i in removed:
            continue
        sm = mapper.submaps[c.a[1]]
        at = sm.local_pose @ c.relative  # the matched pose in the local frame
        ids = sm.node_ids
        k = min(ids, key=lambda j: mapper.nodes[j].local.between(at).translation_norm())
        nk = mapper.nodes[k]
        world_local = truth[nk.scan_index] @ nk.local.inverse()
        expected = (world_local @ sm.local_pose).between(truth[mapper.nodes[c.b[1]].scan_index])
        e = c.relative.between(expected)
        out.append((e.translation_norm(), abs(e.yaw)))
    return out


def pose_errors(mapper: Mapper, truth: list[Pose2]) -> F64Array:
    """Translation error of every scan's pose, the map frame aligned to the truth at scan 0."""
    ps = mapper.poses
    g = truth[0] @ ps[0].inverse()
    return np.array([(g @ p).between(t).translation_norm() for p, t in zip(ps, truth, strict=True)])
