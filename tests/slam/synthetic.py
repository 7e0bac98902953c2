"""A synthetic 2D world for SLAM tests: wall segments, an exact ray caster, a loop drive."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from augmap.geometry import Pose2
from augmap.slam.logs import ScanRecord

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
