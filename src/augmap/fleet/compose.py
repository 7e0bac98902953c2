"""Agent layers into the session frame: aligned bounds, resampling, log-odds fusion with owners.

Every agent keeps its layer on its own grid in its own frame (a robot's SLAM map frame, a
headset's world frame). The session sees them through one rigid transform per agent
(``session <- agent``, a :class:`~augmap.geometry.Pose2`). :func:`sample_into` carries a layer
into a window of the session grid (each session cell takes the agent cell under its centre, so a
shared lattice is copied exactly); :func:`fuse` adds the layers' log-odds per cell, as
independent observations of the same cell, and says which layer weighed most in each cell (the
cell's owner, for provenance).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from augmap.geometry import Pose2
from augmap.grid.occupancy import int8_to_logodds, logodds_to_int8
from augmap.grid.spec import GridSpec, Window
from augmap.typing import I8Array

I16Array = npt.NDArray[np.int16]
BBox = tuple[float, float, float, float]

P_MIN, P_MAX = 0.01, 0.99  # a layer's 0 / 100 read as these probabilities when fused


def aligned_bbox(spec: GridSpec, pose: Pose2) -> BBox:
    """Bounding box, in the session frame, of a grid placed by ``pose`` (session <- agent)."""
    w, h = spec.width, spec.height
    corners = spec.grid_to_world(np.array([[0.0, 0.0], [w, 0.0], [0.0, h], [w, h]]))
    pts = pose.apply(corners)
    return (
        float(pts[:, 0].min()),
        float(pts[:, 1].min()),
        float(pts[:, 0].max()),
        float(pts[:, 1].max()),
    )


def lattice_spec(
    boxes: Sequence[BBox],
    resolution: float,
    margin: float,
    current: GridSpec | None = None,
    frame_id: str = "map",
) -> GridSpec:
    """A spec containing ``boxes``, on the lattice of cells whose corners are multiples of
    ``resolution`` from the session origin. ``current`` is kept when it already contains them
    all (so the session re-homes rarely); otherwise the new spec has ``margin`` metres around
    the boxes, on the same lattice, so cells keep their indices up to a whole-cell shift."""
    lo_x = min(b[0] for b in boxes)
    lo_y = min(b[1] for b in boxes)
    hi_x = max(b[2] for b in boxes)
    hi_y = max(b[3] for b in boxes)
    if current is not None:
        x0, y0, x1, y1 = current.bbox()
        if x0 <= lo_x and y0 <= lo_y and hi_x <= x1 and hi_y <= y1:
            return current
        lo_x, lo_y = min(lo_x, x0 + margin), min(lo_y, y0 + margin)
        hi_x, hi_y = max(hi_x, x1 - margin), max(hi_y, y1 - margin)
    r = resolution
    x0 = math.floor((lo_x - margin) / r) * r
    y0 = math.floor((lo_y - margin) / r) * r
    w = max(1, math.ceil((hi_x + margin - x0) / r - 1e-9))
    h = max(1, math.ceil((hi_y + margin - y0) / r - 1e-9))
    return GridSpec(r, w, h, (x0, y0, 0.0), frame_id)


def sample_into(
    dst: GridSpec, window: Window, src: GridSpec, data: I8Array, pose: Pose2
) -> I8Array:
    """The agent layer ``data`` (on ``src``, placed by ``pose``) sampled at the centres of
    ``window``'s cells of ``dst``: an int8 ``window.height x window.width`` array, -1 where the
    agent's grid does not reach."""
    out = np.full((window.height, window.width), -1, dtype=np.int8)
    if window.empty or data.size == 0:
        return out
    ix = np.arange(window.ix0, window.ix1, dtype=np.float64) + 0.5
    iy = np.arange(window.iy0, window.iy1, dtype=np.float64) + 0.5
    gx, gy = np.meshgrid(ix, iy)
    world = dst.grid_to_world(np.stack([gx.ravel(), gy.ravel()], axis=1))
    local = pose.inverse().apply(world)
    g = np.floor(src.world_to_grid(local)).astype(np.int64)
    ok = (g[:, 0] >= 0) & (g[:, 1] >= 0) & (g[:, 0] < src.width) & (g[:, 1] < src.height)
    flat = out.reshape(-1)
    flat[ok] = data[g[ok, 1], g[ok, 0]]
    return out


def placed_window(dst: GridSpec, src: GridSpec, pose: Pose2, part: Window | None = None) -> Window:
    """The cells of ``dst`` that ``src`` (or its ``part``) covers once placed by ``pose``."""
    if part is not None:
        x0, y0 = src.grid_to_world([[part.ix0, part.iy0]])[0]
        sub = GridSpec(src.resolution, part.width, part.height, (x0, y0, src.origin[2]))
        return dst.window(aligned_bbox(sub, pose))
    return dst.window(aligned_bbox(src, pose))


def fuse(layers: Sequence[I8Array], shape: tuple[int, int]) -> tuple[I8Array, I16Array]:
    """(fused int8 layer, owner index per cell, -1 where no layer observed the cell).

    Log-odds add: two robots that both saw a wall make it surer, one that saw free space where
    another saw a wall leaves the cell to the surer of the two. The owner is the layer whose
    log-odds has the largest magnitude in the cell. A cell only one layer observed keeps that
    layer's value exactly (a map's 100 stays lethal).
    """
    total = np.zeros(shape, dtype=np.float32)
    best = np.zeros(shape, dtype=np.float32)
    owner = np.full(shape, -1, dtype=np.int16)
    count = np.zeros(shape, dtype=np.int16)
    single = np.full(shape, -1, dtype=np.int8)
    for i, a in enumerate(layers):
        seen = a >= 0
        count += seen
        single[seen] = a[seen]
        lo = int8_to_logodds(a, P_MIN, P_MAX)
        total += lo
        mag = np.abs(lo)
        win = seen & ((mag > best) | (owner < 0))
        best[win] = mag[win]
        owner[win] = i
    total[(count > 0) & (total == 0.0)] = np.float32(1e-6)  # observed, evenly contradicted
    out = logodds_to_int8(total)
    one = count == 1  # a cell only one layer saw keeps that layer's value exactly
    out[one] = single[one]
    return out, owner
