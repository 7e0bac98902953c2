"""A tiny ray-cast world for semantic tests: a floor and labelled axis-aligned boxes.

Renders what an RGB-D camera on a robot sees (z-depth and instance ids), independently of the
library's projection code: rays are built from pixel directions and intersected with the boxes
(slab method) and the floor plane z = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from shapely.geometry import Polygon, box

from augmap.geometry import Pose2
from augmap.semantic.camera import Intrinsics
from augmap.semantic.projection import camera_mount, map_from_camera


@dataclass(frozen=True)
class Box:
    iid: int
    cls: str
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    @property
    def footprint(self) -> Polygon:
        return box(self.lo[0], self.lo[1], self.hi[0], self.hi[1])


def chair(
    iid: int, x: float, y: float, size: float = 0.45, h: float = 0.9, cls: str = "chair"
) -> Box:
    return Box(iid, cls, (x - size / 2, y - size / 2, 0.0), (x + size / 2, y + size / 2, h))


SMALL = Intrinsics(140.0, 140.0, 79.5, 59.5, 160, 120)
MOUNT = camera_mount(0.0, 0.0, 1.0, pitch=0.35)


def render(
    boxes: list[Box],
    pose: Pose2,
    intr: Intrinsics = SMALL,
    mount: npt.NDArray[np.float64] = MOUNT,
    max_range: float = 10.0,
    floor: bool = True,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int32]]:
    """(depth float32 metres z-depth, instance int32) of the scene from the robot pose."""
    t = map_from_camera(pose, mount)
    u, v = np.meshgrid(
        np.arange(intr.width, dtype=np.float64), np.arange(intr.height, dtype=np.float64)
    )
    dirs_cam = np.stack(
        [(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], axis=-1
    )
    dirs = dirs_cam.reshape(-1, 3) @ t[:3, :3].T  # map-frame direction with unit optical z
    o = t[:3, 3]
    best = np.full(dirs.shape[0], np.inf)
    inst = np.zeros(dirs.shape[0], dtype=np.int32)
    with np.errstate(divide="ignore", invalid="ignore"):
        if floor:
            tf = -o[2] / dirs[:, 2]
            ok = (tf > 0) & np.isfinite(tf)
            best[ok] = tf[ok]
        for b in boxes:
            lo = (np.asarray(b.lo) - o) / dirs
            hi = (np.asarray(b.hi) - o) / dirs
            tmin = np.nanmax(np.minimum(lo, hi), axis=1)
            tmax = np.nanmin(np.maximum(lo, hi), axis=1)
            hit = (tmax >= np.maximum(tmin, 0)) & (tmin > 0) & (tmin < best)
            best[hit] = tmin[hit]
            inst[hit] = b.iid
    depth = np.where(
        np.isfinite(best) & (best <= max_range), best, 0.0
    )  # t is z-depth (unit z dir)
    inst[depth == 0] = 0
    return depth.reshape(intr.shape).astype(np.float32), inst.reshape(intr.shape)


def around(x: float, y: float, r: float, n: int, start: float = 0.0) -> list[Pose2]:
    """n robot poses on a circle of radius r around (x, y), each facing the centre."""
    out = []
    for k in range(n):
        a = start + 2 * np.pi * k / n
        out.append(Pose2(x + r * np.cos(a), y + r * np.sin(a), a + np.pi))
    return out
