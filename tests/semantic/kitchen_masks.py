"""Instance masks for real 7-Scenes frames, derived from their depth (public data only).

The redkitchen frames come with depth and poses but no labels. This script makes labels a
detector could have produced, consistent across frames, with a known footprint per instance:

1. every frame's depth is projected into the gravity-aligned map (floor at z = 0) and the band
   points are binned on 5 cm cells;
2. the dominant horizontal surface (the kitchen island's top: the peak of the point heights
   above 0.4 m) gives the cells where most points lie at that height; its largest connected
   group is cut in two halves across its long axis: two *touching* instances of one class
   ("table"), which fusion must keep apart;
3. cells holding points well above that surface (wall cabinets, appliances) form "cabinet"
   instances, one per connected group of at least ``min_cells`` cells;
4. each frame's pixels are labelled with the instance of the cell their point falls in (a
   table pixel only when its point lies on the top), written as a 16-bit PNG per frame with the
   id -> class table in ``classes.json``.

``python -m tests.semantic.kitchen_masks SCENE OUT`` writes the folder; the tests call
:func:`derive`.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage

from augmap.semantic.camera import Intrinsics
from augmap.semantic.frames import (
    estimate_floor,
    gravity_transform,
    list_frames,
    read_depth,
    read_gravity,
    read_pose,
)
from augmap.semantic.projection import project

RES = 0.05
BAND = (0.05, 2.0)


@dataclass
class Instance:
    id: int
    class_name: str
    cells: np.ndarray  # (H, W) bool on the derivation grid
    polygon: Any = None  # shapely, map metres (the union of its cells)
    pixels: dict[str, int] = field(default_factory=dict)  # frame name -> labelled pixels


@dataclass
class KitchenMasks:
    folder: Path
    frames: list[str]
    map_from_world: np.ndarray
    instances: dict[int, Instance]
    surface_height: float


def derive(
    scene: Path, out: Path, every: int = 4, max_frames: int = 25, min_cells: int = 30
) -> KitchenMasks:
    """Write ``frame-XXXXXX.png`` + ``classes.json`` for the chosen frames into ``out``."""
    import cv2
    import shapely
    from shapely import affinity

    out.mkdir(parents=True, exist_ok=True)
    files = list_frames(scene / "frames")[::every][:max_frames]
    intr = Intrinsics.from_file(scene / "camera-intrinsics.txt")
    poses = [read_pose(f.pose) for f in files if f.pose is not None]
    t = gravity_transform(read_gravity(scene / "gravity-direction.txt"), poses[0][:3, 2])
    depths = [read_depth(f.depth) for f in files]
    clouds = [project(d, intr, t @ p, stride=1) for d, p in zip(depths, poses, strict=True)]
    floor = estimate_floor(np.concatenate([c.z[::7] for c in clouds]))
    xy = np.concatenate([c.xy for c in clouds])
    z = np.concatenate([c.z for c in clouds]) - floor
    band = (z >= BAND[0]) & (z <= BAND[1])
    lo = xy[band].min(axis=0) - 2 * RES
    shape = tuple((np.ceil((xy[band].max(axis=0) + 2 * RES - lo) / RES)).astype(int)[::-1])

    def cell_of(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = np.floor((p - lo) / RES).astype(np.int64)
        return c[:, 1], c[:, 0]

    iy, ix = cell_of(xy[band])
    zb = z[band]
    n_all = np.zeros(shape)
    np.add.at(n_all, (iy, ix), 1)
    # the dominant horizontal surface above 0.4 m
    hist, edges = np.histogram(zb[zb > 0.4], bins=np.arange(0.4, 1.6, 0.02))
    h = float(edges[int(np.argmax(hist))] + 0.01)
    on = np.abs(zb - h) <= 0.04
    n_on = np.zeros(shape)
    np.add.at(n_on, (iy[on], ix[on]), 1)
    surface = (n_on >= 20) & (n_on >= 0.5 * n_all)
    surface = ndimage.binary_closing(surface, np.ones((3, 3), bool)) & (n_all > 0)
    lab, n = ndimage.label(surface, np.ones((3, 3), bool))
    sizes = ndimage.sum_labels(surface, lab, np.arange(1, n + 1))
    top = lab == int(np.argmax(sizes)) + 1
    # two halves across its long axis
    cy, cx = np.nonzero(top)
    pts = np.column_stack([cx, cy]).astype(float)
    mean = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - mean, full_matrices=False)
    s = (pts - mean) @ vt[0]
    halves = [np.zeros(shape, bool), np.zeros(shape, bool)]
    halves[0][cy[s < 0], cx[s < 0]] = True
    halves[1][cy[s >= 0], cx[s >= 0]] = True
    # tall structures away from the top
    high = zb > h + 0.15
    n_hi = np.zeros(shape)
    np.add.at(n_hi, (iy[high], ix[high]), 1)
    tall = (n_hi >= 20) & ~ndimage.binary_dilation(top, np.ones((3, 3), bool), iterations=2)
    lab2, n2 = ndimage.label(tall, np.ones((3, 3), bool))
    instances: dict[int, Instance] = {
        1: Instance(1, "table", halves[0]),
        2: Instance(2, "table", halves[1]),
    }
    for k in range(1, n2 + 1):
        m = lab2 == k
        if m.sum() >= min_cells:
            iid = len(instances) + 1
            instances[iid] = Instance(iid, "cabinet", m)
    id_of_cell = np.zeros(shape, np.int32)
    for inst in instances.values():
        id_of_cell[inst.cells] = inst.id
    for f, cloud in zip(files, clouds, strict=True):
        img = np.zeros(intr.shape, np.uint16)
        cy_, cx_ = cell_of(cloud.xy)
        zz = cloud.z - floor
        ok = (cy_ >= 0) & (cx_ >= 0) & (cy_ < shape[0]) & (cx_ < shape[1])
        ids = np.zeros(len(zz), np.int32)
        ids[ok] = id_of_cell[cy_[ok], cx_[ok]]
        is_table = (ids == 1) | (ids == 2)
        ids[is_table & (np.abs(zz - h) > 0.05)] = 0
        ids[(ids > 2) & (zz <= h + 0.15)] = 0
        ids[(zz < BAND[0]) | (zz > BAND[1])] = 0
        img.reshape(-1)[cloud.pixel] = ids.astype(np.uint16)
        cv2.imwrite(str(out / f"{f.name}.png"), img)
        for iid, inst in instances.items():
            c = int(np.count_nonzero(img == iid))
            if c:
                inst.pixels[f.name] = c
    (out / "classes.json").write_text(
        json.dumps({str(i): inst.class_name for i, inst in instances.items()}, indent=1)
    )
    # footprints in the (floor-shifted) map frame: the union of each instance's cells
    for inst in instances.values():
        ry, rx = np.nonzero(inst.cells)
        boxes = shapely.box(rx, ry, rx + 1, ry + 1)
        g = affinity.affine_transform(
            shapely.union_all(boxes), [RES, 0, 0, RES, float(lo[0]), float(lo[1])]
        )
        inst.polygon = g if g.geom_type == "Polygon" else max(g.geoms, key=lambda p: p.area)
    shift = np.eye(4)
    shift[2, 3] = -floor
    return KitchenMasks(out, [f.name for f in files], shift @ t, instances, h)


if __name__ == "__main__":
    km = derive(Path(sys.argv[1]), Path(sys.argv[2]))
    for inst in km.instances.values():
        print(inst.id, inst.class_name, round(inst.polygon.area, 3), len(inst.pixels), "frames")
