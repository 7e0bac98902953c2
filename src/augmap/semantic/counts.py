"""Per-frame counting for the semantic fusion: the detection image, the projection kernel that
counts band, floor and labelled points per cell, and the cell-group helpers."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
from numba import njit

from augmap.errors import InputError
from augmap.grid.spec import Window
from augmap.semantic.detectors import Detection
from augmap.semantic.projection import ray_terms
from augmap.typing import BoolArray

IntCounts = npt.NDArray[np.integer[Any]]


@njit(cache=True, error_model="numpy")
def frame_counts(
    depth: npt.NDArray[np.float32],
    lab: npt.NDArray[np.int32],
    model: int,
    p: npt.NDArray[np.float64],
    t: npt.NDArray[np.float64],
    stride: int,
    zlo: float,
    zhi: float,
    max_range: float,
    g: npt.NDArray[np.float64],
    gw: int,
    gh: int,
    k_all: int,
    s_band: npt.NDArray[np.int32],
    s_floor: npt.NDArray[np.int32],
    s_lab: npt.NDArray[np.int32],
    pbuf: npt.NDArray[np.float64],
    plab: npt.NDArray[np.int32],
) -> tuple[
    npt.NDArray[np.int32],
    npt.NDArray[np.int32],
    npt.NDArray[np.int32],
    int,
    int,
    int,
    int,
    int,
    int,
]:
    """Project a frame and count, per cell of its bounding window, band points, floor points and
    band points of each label (a detection's index; see
    :func:`augmap.semantic.projection.project` for the models).

    The per-pixel ray terms are precomputed per column and per row (the same arithmetic as the
    per-pixel form, so the same points), each row's points are computed in branch-free passes
    (invalid pixels give garbage that the tests after them drop), and the counts go into the
    grid-sized scratch planes ``s_band``, ``s_floor`` (gh, gw) and ``s_lab`` (>= K, gh, gw),
    which must be zero on entry and are zero again on return (only the window is copied out
    and cleared).

    Labelled band points are also written out, as continuous grid coordinates into ``pbuf``
    (P, 2) and their label into ``plab`` (P,), P at least the number of labelled pixels taken.

    ``g`` = (origin x, origin y, cos yaw, sin yaw, 1 / resolution). Returns (n_band (h, w),
    n_floor (h, w), n_lab (K, h, w), ix0, iy0, ix1, iy1, points, labelled points written).
    """
    h, w = depth.shape
    ox, oy, gc, gs, ires = g[0], g[1], g[2], g[3], g[4]
    t00, t01, t02, t03 = t[0, 0], t[0, 1], t[0, 2], t[0, 3]
    t10, t11, t12, t13 = t[1, 0], t[1, 1], t[1, 2], t[1, 3]
    t20, t21, t22, t23 = t[2, 0], t[2, 1], t[2, 2], t[2, 3]
    nu = (w + stride - 1) // stride  # columns taken: u = j * stride
    ca, cb, ra, rb = ray_terms(model, p, w, h, stride)
    has_lab = lab.shape[0] > 1
    dr = np.empty(nu)
    xs = np.empty(nu)
    ys = np.empty(nu)
    zs = np.empty(nu)
    a_gx = np.empty(nu)
    a_gy = np.empty(nu)
    a_mz = np.empty(nu)
    # each row in passes: gather depth, ray points, map transform (branch-free, vectorised),
    # then the tests and the counts
    n = 0
    nl = 0
    ix0, iy0, ix1, iy1 = gw, gh, -1, -1
    for v in range(0, h, stride):
        rav = ra[v]
        rbv = rb[v]
        if stride == 1:
            for j in range(nu):
                dr[j] = depth[v, j]
        else:
            for j in range(nu):
                dr[j] = depth[v, j * stride]
        if model == 0:
            for j in range(nu):
                d = dr[j]
                xs[j] = ca[j] * d
                ys[j] = rav * d
                zs[j] = d
        else:
            for j in range(nu):
                d = dr[j]
                r = d * rav
                xs[j] = r * ca[j]
                ys[j] = d * rbv
                zs[j] = r * cb[j]
        for j in range(nu):
            x, y, z = xs[j], ys[j], zs[j]
            a_mz[j] = t20 * x + t21 * y + t22 * z + t23
            mx = t00 * x + t01 * y + t02 * z + t03 - ox
            my = t10 * x + t11 * y + t12 * z + t13 - oy
            a_gx[j] = (gc * mx + gs * my) * ires
            a_gy[j] = (-gs * mx + gc * my) * ires
        for j in range(nu):
            d = dr[j]
            if not (d > 0.0) or not (d <= max_range):
                continue
            mz = a_mz[j]
            if mz > zhi:
                continue
            gx, gy = a_gx[j], a_gy[j]
            if not (gx >= 0.0 and gy >= 0.0 and gx < gw and gy < gh):
                continue
            ix = int(gx)
            iy = int(gy)
            if mz >= zlo:
                s_band[iy, ix] += 1
                if has_lab:
                    k = lab[v, j * stride]
                    if k >= 0:
                        s_lab[k, iy, ix] += 1
                        pbuf[nl, 0] = gx
                        pbuf[nl, 1] = gy
                        plab[nl] = k
                        nl += 1
            else:
                s_floor[iy, ix] += 1
            ix0 = min(ix0, ix)
            iy0 = min(iy0, iy)
            ix1 = max(ix1, ix + 1)
            iy1 = max(iy1, iy + 1)
            n += 1
    if n == 0:
        z2 = np.zeros((0, 0), dtype=np.int32)
        return z2, z2, np.zeros((0, 0, 0), dtype=np.int32), 0, 0, 0, 0, 0, 0
    ww = ix1 - ix0
    hh = iy1 - iy0
    kk = max(k_all, 1)
    n_band = np.empty((hh, ww), dtype=np.int32)
    n_floor = np.empty((hh, ww), dtype=np.int32)
    n_lab = np.empty((kk, hh, ww), dtype=np.int32)
    for y in range(hh):
        for x in range(ww):
            n_band[y, x] = s_band[iy0 + y, ix0 + x]
            s_band[iy0 + y, ix0 + x] = 0
            n_floor[y, x] = s_floor[iy0 + y, ix0 + x]
            s_floor[iy0 + y, ix0 + x] = 0
    for k in range(kk):
        for y in range(hh):
            for x in range(ww):
                n_lab[k, y, x] = s_lab[k, iy0 + y, ix0 + x]
                s_lab[k, iy0 + y, ix0 + x] = 0
    return n_band, n_floor, n_lab, ix0, iy0, ix1, iy1, n, nl


def detection_image(
    detections: Sequence[Detection],
    shape: tuple[int, int],
    out: npt.NDArray[np.int32] | None = None,
) -> npt.NDArray[np.int32]:
    """(H, W) detection index per pixel (-1 none); overlapping masks go to the higher score. Only
    each mask's box is touched. ``out``: an (H, W) int32 buffer to reuse (it is reset)."""
    if out is not None and out.shape == shape:
        lab = out
        lab.fill(-1)
    else:
        lab = np.full(shape, -1, dtype=np.int32)
    for i in sorted(range(len(detections)), key=lambda j: detections[j].score):
        det = detections[i]
        if det.mask.shape != shape:
            raise InputError(
                f"detection {i} ({det.class_name}) mask shape {det.mask.shape} != "
                f"image shape {shape}"
            )
        x0, y0, x1, y1 = det.box
        sy = slice(max(0, int(math.floor(y0))), min(shape[0], int(math.ceil(y1))))
        sx = slice(max(0, int(math.floor(x0))), min(shape[1], int(math.ceil(x1))))
        sub = lab[sy, sx]
        sub[det.mask[sy, sx]] = i
    return lab


def main_group(mask: BoolArray, weight: IntCounts, gap: int) -> BoolArray:
    """The 8-connected group of ``mask`` (gaps of ``gap`` cells bridged) holding the most
    weight, as a mask of its own cells."""
    import cv2

    m8 = mask.astype(np.uint8)
    n, lab = cv2.connectedComponents(m8, connectivity=8)
    if n <= 2:  # background and at most one group
        return mask
    if gap > 0:
        k = np.ones((2 * gap + 1, 2 * gap + 1), np.uint8)
        padded = cv2.copyMakeBorder(m8, gap, gap, gap, gap, cv2.BORDER_CONSTANT, value=0)
        closed = np.asarray(cv2.morphologyEx(padded, cv2.MORPH_CLOSE, k), dtype=np.uint8)
        bridged = np.maximum(closed[gap:-gap, gap:-gap], m8)
        n, lab = cv2.connectedComponents(bridged, connectivity=8)
        if n <= 2:
            return mask
    sums = np.bincount(lab[mask], weights=weight[mask], minlength=n)
    sums[0] = -1.0
    return np.asarray(mask & (lab == int(np.argmax(sums))))


def cell_union(mask: BoolArray) -> Any:
    """Exact union of the true cells of ``mask`` as a shapely geometry in cell coordinates."""
    import shapely

    m = np.asarray(mask, dtype=bool)
    pad = np.zeros((m.shape[0], m.shape[1] + 2), dtype=np.int8)
    pad[:, 1:-1] = m
    d = np.diff(pad, axis=1)
    ry, rx0 = np.nonzero(d == 1)
    _, rx1 = np.nonzero(d == -1)
    geom = shapely.union_all(shapely.box(rx0, ry, rx1, ry + 1))
    if geom.geom_type != "Polygon":
        geom = geom.buffer(1e-3, join_style="mitre").buffer(-1e-3 * 0.5, join_style="mitre")
        if geom.geom_type != "Polygon":
            geom = max(geom.geoms, key=lambda g: g.area)
    return geom


def local_slices(win: Window, inside: Window) -> tuple[slice, slice]:
    """Slices of ``win`` (inside ``inside``) in ``inside``'s array coordinates."""
    return (
        slice(win.iy0 - inside.iy0, win.iy1 - inside.iy0),
        slice(win.ix0 - inside.ix0, win.ix1 - inside.ix0),
    )
