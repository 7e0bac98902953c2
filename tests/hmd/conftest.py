"""Small synthetic meshes for the headset tests (built in metres, z up)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh


def box(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> trimesh.Trimesh:
    """An axis-aligned closed box, outward normals."""
    ext = np.subtract(hi, lo)
    m = trimesh.creation.box(extents=ext)
    m.apply_translation(np.add(lo, hi) / 2.0)
    return m


def room(
    size: tuple[float, float] = (6.0, 4.0),
    height: float = 2.5,
    table: bool = True,
    wall: float = 0.1,
) -> trimesh.Trimesh:
    """A room [0, sx] x [0, sy] with a floor at z = 0, four walls, a ceiling, and a table.

    The table top spans x in [2, 3], y in [1.5, 2.5] at z = 0.72..0.75 on one central leg of
    0.1 m x 0.1 m: an overhang that a 2D LiDAR at 0.2 m would miss except for the leg.
    """
    sx, sy = size
    parts = [
        box((0, 0, -0.05), (sx, sy, 0.0)),  # floor slab
        box((0, 0, height), (sx, sy, height + 0.05)),  # ceiling
        box((-wall, 0, 0), (0, sy, height)),
        box((sx, 0, 0), (sx + wall, sy, height)),
        box((0, -wall, 0), (sx, 0, height)),
        box((0, sy, 0), (sx, sy + wall, height)),
    ]
    if table:
        parts += [
            box((2.0, 1.5, 0.72), (3.0, 2.5, 0.75)),
            box((2.45, 1.95, 0.0), (2.55, 2.05, 0.72)),
        ]
    return trimesh.util.concatenate(parts)


def shelf(
    x0: float,
    y0: float,
    length: float,
    depth: float,
    levels: tuple[float, ...] = (0.35, 0.9, 1.45),
) -> list[trimesh.Trimesh]:
    """A shelf along x: four uprights (1.85 m) and 4 cm boards at ``levels`` (open bays)."""
    parts = []
    for ux in (x0, x0 + length - 0.06):
        for uy in (y0, y0 + depth - 0.06):
            parts.append(box((ux, uy, 0.0), (ux + 0.06, uy + 0.06, 1.85)))
    for z in levels:
        parts.append(box((x0, y0, z), (x0 + length, y0 + depth, z + 0.04)))
    return parts


def open_box(
    lo: tuple[float, float, float], hi: tuple[float, float, float], missing: int
) -> trimesh.Trimesh:
    """A closed box (outward normals) with one side missing: 0 -x, 1 +x, 2 -y, 3 +y, 4 top."""
    m = box(lo, hi)
    c = m.triangles_center
    n = m.face_normals
    drop = [(0, -1), (0, 1), (1, -1), (1, 1), (2, 1)][missing]
    keep = ~((np.sign(n[:, drop[0]]) == drop[1]) & (np.abs(n[:, drop[0]]) > 0.9))
    assert c.shape[0] - keep.sum() == 2
    return trimesh.Trimesh(m.vertices, m.faces[keep], process=False)


@pytest.fixture
def room_mesh() -> trimesh.Trimesh:
    return room()
