"""Multi-view semantic fusion: per-cell class evidence over frames, objects as fused instances.

Each frame's depth is projected into the map (:mod:`augmap.semantic.projection`) and the
detections' masks label the points. Per cell and frame:

- a cell with at least ``min_points`` points inside the obstacle band is *observed*; if a share
  ``label_fraction`` of them carries class k, the cell gets positive evidence for k (measurement
  probability ``p_hit``), every other class gets negative evidence (``p_miss``);
- a cell where only floor points (below the band) land is *seen empty*: negative evidence
  (``p_empty``) for every class, so objects that left fade away;
- log-odds are clamped to [logit(p_min), logit(p_max)], so a cell can always change its mind.

This is the binary-Bayes form of Kimera's per-voxel semantic update, on 2D cells; the negative
evidence makes false detections fade when later views see the same place without them.

A cell holds class k when P_k >= ``threshold`` and k is its best class. Objects are the
8-connected same-class cell groups. After each frame, new groups are associated with the
existing objects by cell overlap (then by centroid distance), so an object keeps its id while
views complete its footprint; groups that merge keep the oldest id, a split keeps the id on the
larger part. Each object carries id, class, footprint polygon (shapely, exact union of its
cells), centroid, area, confidence (mean P of its cells), number of views and first/last seen.

The class -> action table (:mod:`augmap.merge.objects`) decides how objects enter the merge:
"occupy" (tables, chairs: an obstacle footprint the LiDAR may miss), "free" (doors, rugs),
"keepout", "ignore" (a label only) and "dynamic" (people: not a footprint but live obstacle
cells, :meth:`SemanticFusion.dynamic_mask`, for ``Session.set_dynamic``).
:meth:`SemanticFusion.footprints` turns the others into
:class:`~augmap.merge.objects.ObjectFootprint` values.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt
from numba import njit
from scipy import ndimage

from augmap.errors import InputError
from augmap.grid.occupancy import logit
from augmap.grid.spec import GridSpec, Window, embed
from augmap.merge.objects import ObjectAction, ObjectFootprint, action_for
from augmap.semantic.camera import Intrinsics, Splat, align_depth_to_color
from augmap.semantic.detectors import Detection
from augmap.semantic.objects import SemanticObject
from augmap.semantic.projection import MapPoints, Model, PoseLike, map_from_camera, ray_terms

F32Array = npt.NDArray[np.float32]

_EIGHT = np.ones((3, 3), dtype=bool)


@njit(cache=True, error_model="numpy")
def _frame_counts(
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
    band points of each class (see :func:`augmap.semantic.projection.project` for the models).

    The per-pixel ray terms are precomputed per column and per row (the same arithmetic as the
    per-pixel form, so the same points), each row's points are computed in branch-free passes
    (invalid pixels give garbage that the tests after them drop), and the counts go into the
    grid-sized scratch planes ``s_band``, ``s_floor`` (gh, gw) and ``s_lab`` (>= K, gh, gw),
    which must be zero on entry and are zero again on return (only the window is copied out
    and cleared).

    ``g`` = (origin x, origin y, cos yaw, sin yaw, 1 / resolution). Returns (n_band (h, w),
    n_floor (h, w), n_lab (K, h, w), ix0, iy0, ix1, iy1, points, labelled points).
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


@njit(cache=True)
def _component_stats(
    comp: npt.NDArray[np.int32],
    n: int,
    raw: npt.NDArray[np.bool_],
    prob: npt.NDArray[np.float32],
    old: npt.NDArray[np.int32],
    gx0: float,
    gy0: float,
    ox: float,
    oy: float,
    res: float,
    c: float,
    s: float,
) -> tuple[
    npt.NDArray[np.int64],
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
    npt.NDArray[np.int64],
    npt.NDArray[np.float64],
    npt.NDArray[np.int64],
    npt.NDArray[np.int64],
    npt.NDArray[np.int64],
]:
    """Per component of one class's labelled sub-window: cells, sums of the cell-centre map x
    and y, raw (not gap-closed) cells and the sum of their probability; and the overlaps with
    the previous object ids (component, id, cells), sorted by (component, id).

    Sums run over the cells in row-major order (as ``np.bincount`` does), so they are the same
    numbers. ``gx0, gy0``: grid index of the sub-window's first cell.
    """
    h, w = comp.shape
    cnt = np.zeros(n + 1, dtype=np.int64)
    cx = np.zeros(n + 1)
    cy = np.zeros(n + 1)
    nraw = np.zeros(n + 1, dtype=np.int64)
    psum = np.zeros(n + 1)
    base = 1
    npair = 0
    for y in range(h):
        for x in range(w):
            if comp[y, x] > 0 and old[y, x] > 0:
                npair += 1
                base = max(base, old[y, x] + 1)
    keys = np.empty(npair, dtype=np.int64)
    j = 0
    for y in range(h):
        gy = gy0 + y + 0.5
        for x in range(w):
            ci = comp[y, x]
            gx = gx0 + x + 0.5
            cnt[ci] += 1
            cx[ci] += ox + res * (c * gx - s * gy)
            cy[ci] += oy + res * (s * gx + c * gy)
            if raw[y, x]:
                nraw[ci] += 1
                psum[ci] += prob[y, x]
            if ci > 0 and old[y, x] > 0:
                keys[j] = np.int64(ci) * base + old[y, x]
                j += 1
    keys.sort()
    nu = 0
    for i in range(npair):
        if i == 0 or keys[i] != keys[i - 1]:
            nu += 1
    p_comp = np.empty(nu, dtype=np.int64)
    p_old = np.empty(nu, dtype=np.int64)
    p_cnt = np.zeros(nu, dtype=np.int64)
    q = -1
    for i in range(npair):
        if i == 0 or keys[i] != keys[i - 1]:
            q += 1
            p_comp[q] = keys[i] // base
            p_old[q] = keys[i] % base
        p_cnt[q] += 1
    return cnt, cx, cy, nraw, psum, p_comp, p_old, p_cnt


@dataclass(frozen=True, slots=True)
class FusionParams:
    """Parameters of :class:`SemanticFusion` (probabilities, metres, counts).

    Attributes:
        p_hit: P(class | labelled points in the cell) of one observation.
        p_miss: P(class | cell observed holding something else).
        p_empty: P(class | only floor seen in the cell).
        p_min, p_max: clamps of the per-class probability.
        threshold: a cell holds its best class when its probability reaches this.
        band: (zmin, zmax) obstacle height band, map z (m); points below zmin are floor.
        min_points: points a cell needs in one frame to count as observed (or seen empty).
        label_fraction: share of a cell's band points that must carry a class for positive
            evidence.
        min_cells: smaller groups are tracked but not reported as objects.
        min_views: objects seen in fewer frames are not reported.
        associate_distance: a new group with no overlap takes the id of a lost object of the same
            class whose centroid is within this distance (m).
        merge_gap: unobserved gaps up to this many cells inside a class region are closed
            (morphological closing), so a surface sampled in sparse rows is one object.
        model: projection model, "pinhole" or "angle".
        stride: project every stride-th pixel row and column.
        max_range: ignore depth beyond this (m).
    """

    p_hit: float = 0.75
    p_miss: float = 0.4
    p_empty: float = 0.3
    p_min: float = 0.05
    p_max: float = 0.98
    threshold: float = 0.6
    band: tuple[float, float] = (0.05, 2.0)
    min_points: int = 2
    label_fraction: float = 0.3
    min_cells: int = 2
    min_views: int = 1
    associate_distance: float = 0.3
    merge_gap: int = 1
    model: Model = "pinhole"
    stride: int = 1
    max_range: float = 8.0

    def __post_init__(self) -> None:
        for name in ("p_hit", "p_miss", "p_empty", "p_min", "p_max", "threshold"):
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise InputError(f"fusion parameter {name} must be in (0, 1), got {v!r}")
        if self.p_hit <= 0.5 or self.p_miss >= 0.5 or self.p_empty >= 0.5:
            raise InputError("fusion needs p_hit > 0.5 and p_miss, p_empty < 0.5")
        if self.band[0] > self.band[1]:
            raise InputError(f"fusion band must have zmin <= zmax, got {self.band!r}")


@dataclass
class _Record:
    id: int
    cls: int
    first_seen: float
    last_seen: float
    views: int
    cells: int
    centroid: tuple[float, float]
    confidence: float
    window: Window
    version: int = 0


@dataclass
class FrameUpdate:
    """What one :meth:`SemanticFusion.integrate` call did."""

    points: int
    labelled_points: int
    observed_cells: int
    empty_cells: int
    window: Window | None
    objects_seen: list[int] = field(default_factory=list)


def _cell_polygon_grid(mask: npt.NDArray[np.bool_]) -> Any:
    """Exact union of the true cells of ``mask`` as a shapely geometry in cell coordinates."""
    import shapely

    m = np.asarray(mask, dtype=bool)
    pad = np.zeros((m.shape[0], m.shape[1] + 2), dtype=np.int8)
    pad[:, 1:-1] = m
    d = np.diff(pad, axis=1)
    ry, rx0 = np.nonzero(d == 1)
    _, rx1 = np.nonzero(d == -1)
    boxes = shapely.box(rx0, ry, rx1, ry + 1)
    geom = shapely.union_all(boxes)
    if geom.geom_type != "Polygon":
        # 8-connected through corners: join at the touching corners
        geom = geom.buffer(1e-3, join_style="mitre").buffer(-1e-3 * 0.5, join_style="mitre")
        if geom.geom_type != "Polygon":
            geom = max(geom.geoms, key=lambda g: g.area)
    return geom


class SemanticFusion:
    """Per-cell class evidence over many RGB-D views, and the objects it defines.

    Args:
        spec: the map grid (shared with the other layers).
        params: fusion parameters.
        actions: class -> action overrides (see :data:`augmap.merge.objects.DEFAULT_ACTIONS`;
            the older words "occupied" and "passable" are accepted).
        classes: classes to register up front (more are added as detections name them).

    Example::

        fusion = SemanticFusion(spec)
        for frame in frames:
            fusion.integrate(frame.depth, detector.detect(frame), intr, robot_pose, mount)
        objs = fusion.objects()
    """

    def __init__(
        self,
        spec: GridSpec,
        params: FusionParams | None = None,
        actions: Mapping[str, str] | None = None,
        classes: Sequence[str] = (),
    ) -> None:
        self.spec = spec
        self.params = params or FusionParams()
        self.actions: dict[str, ObjectAction] = {
            k: ObjectAction.parse(v, f"action of class {k!r}") for k, v in (actions or {}).items()
        }
        self.class_names: list[str] = []
        self._class_index: dict[str, int] = {}
        self.evidence: F32Array = np.zeros((0, *spec.shape), dtype=np.float32)
        """(K, H, W) float32 log-odds of each class per cell."""
        self.obstacle: F32Array = np.zeros(spec.shape, dtype=np.float32)
        """(H, W) float32 log-odds that a cell holds something in the band (any class or none)."""
        self.hits: npt.NDArray[np.int32] = np.zeros(spec.shape, dtype=np.int32)
        """(H, W) int32 number of band points that ever landed in each cell."""
        self.labels: npt.NDArray[np.int16] = np.full(spec.shape, -1, dtype=np.int16)
        """(H, W) class index held by each cell (-1 none)."""
        self.ids: npt.NDArray[np.int32] = np.zeros(spec.shape, dtype=np.int32)
        """(H, W) object id of each cell (0 none)."""
        self._raw_labels: npt.NDArray[np.int16] = np.full(spec.shape, -1, dtype=np.int16)
        self._best_p: F32Array = np.full(spec.shape, 0.5, dtype=np.float32)
        self._records: dict[int, _Record] = {}
        self._next_id = 1
        self._touched: Window | None = None
        self._frames = 0
        self._poly_cache: dict[int, tuple[int, Any]] = {}
        self._scratch: (
            tuple[npt.NDArray[np.int32], npt.NDArray[np.int32], npt.NDArray[np.int32]] | None
        ) = None
        self._lab_buf: npt.NDArray[np.int32] | None = None
        self._aligned_buf: F32Array | None = None
        p = self.params
        self._l_hit = float(logit(p.p_hit))
        self._l_miss = float(logit(p.p_miss))
        self._l_empty = float(logit(p.p_empty))
        self._l_min = float(logit(p.p_min))
        self._l_max = float(logit(p.p_max))
        self._l_thr = float(logit(p.threshold))
        for c in classes:
            self.class_id(c)

    # -- classes --------------------------------------------------------------------------------
    def class_id(self, name: str) -> int:
        """The index of a class, registering it (a new evidence plane at p = 0.5) if new."""
        k = self._class_index.get(name)
        if k is None:
            k = len(self.class_names)
            self.class_names.append(name)
            self._class_index[name] = k
            self.evidence = np.concatenate(
                [self.evidence, np.zeros((1, *self.spec.shape), dtype=np.float32)], axis=0
            )
        return k

    def _count_scratch(
        self, k_all: int
    ) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int32], npt.NDArray[np.int32]]:
        """Grid-sized zeroed count planes for :func:`_frame_counts` (kept between frames; the
        kernel leaves them zero), re-made when the grid or the number of classes changes."""
        sc = self._scratch
        shape = self.spec.shape
        if sc is None or sc[0].shape != shape or sc[2].shape[0] < max(k_all, 1):
            sc = (
                np.zeros(shape, dtype=np.int32),
                np.zeros(shape, dtype=np.int32),
                np.zeros((max(k_all, 1) + 4, *shape), dtype=np.int32),
            )
            self._scratch = sc
        return sc

    @property
    def frames(self) -> int:
        return self._frames

    # -- updates --------------------------------------------------------------------------------
    def integrate(
        self,
        depth: npt.ArrayLike,
        detections: Sequence[Detection],
        intr: Intrinsics,
        pose: PoseLike,
        mount: npt.ArrayLike | None = None,
        stamp: float | None = None,
    ) -> FrameUpdate:
        """Fuse one frame.

        Args:
            depth: (H, W) float32 metres aligned to the colour image the detections came from.
            detections: masks in that image (may be empty: obstacle and negative evidence only).
            intr: the colour camera.
            pose: robot pose (Pose2 map <- base_link) or a 4x4 (see
                :func:`~augmap.semantic.projection.map_from_camera`).
            mount: 4x4 base_link <- camera optical.
            stamp: time of the frame (defaults to the frame count).
        """
        p = self.params
        t = float(self._frames if stamp is None else stamp)
        self._frames += 1
        d = np.asarray(depth)
        if d.ndim != 2 or d.shape != intr.shape:
            raise InputError(f"depth image shape {d.shape} != intrinsics image shape {intr.shape}")
        det_cls = np.array([self.class_id(x.class_name) for x in detections], dtype=np.int32)
        k_all = len(self.class_names)
        if len(detections):
            lab = _class_image(detections, det_cls, intr.shape, self._lab_buf)
            self._lab_buf = lab
        else:
            lab = np.full((1, 1), -1, dtype=np.int32)
        tm = map_from_camera(pose, mount)
        if p.model == "pinhole":
            params = np.array([intr.fx, intr.fy, intr.cx, intr.cy])
        else:
            params = np.array([intr.hfov / intr.width, intr.vfov / intr.height, intr.cx, intr.cy])
        ox, oy, oyaw = self.spec.origin
        g = np.array([ox, oy, math.cos(oyaw), math.sin(oyaw), 1.0 / self.spec.resolution])
        n_band, n_floor, n_lab, ix0, iy0, ix1, iy1, npts, nlab = _frame_counts(
            np.ascontiguousarray(d, dtype=np.float32),
            lab,
            0 if p.model == "pinhole" else 1,
            params,
            np.ascontiguousarray(tm),
            int(p.stride),
            float(p.band[0]),
            float(p.band[1]),
            float(p.max_range),
            g,
            self.spec.width,
            self.spec.height,
            k_all,
            *self._count_scratch(k_all),
        )
        if npts == 0:
            self._refresh_objects(None, None, t)
            return FrameUpdate(0, 0, 0, 0, None)
        win = Window(int(ix0), int(iy0), int(ix1), int(iy1))
        return self._apply_counts(win, n_band, n_floor, n_lab[:k_all], int(npts), int(nlab), t)

    def integrate_rgbd(
        self,
        depth: npt.ArrayLike,
        detections: Sequence[Detection],
        depth_intr: Intrinsics,
        color_intr: Intrinsics,
        pose: PoseLike,
        mount: npt.ArrayLike | None = None,
        color_from_depth: npt.ArrayLike | None = None,
        stamp: float | None = None,
        splat: Splat = "pixel",
    ) -> FrameUpdate:
        """Align a raw depth frame to the colour camera and fuse it in one call.

        The same as ``integrate(align_depth_to_color(depth, depth_intr, color_intr,
        color_from_depth, splat), detections, color_intr, pose, mount, stamp)`` (same result),
        but the aligned image and the class image are buffers kept between frames, so a
        per-frame loop allocates no full-size image.

        Args:
            depth: (Hd, Wd) float32 metres from the depth camera (0/NaN invalid).
            detections: masks in the colour image.
            depth_intr, color_intr: the two cameras.
            pose, mount, stamp: as in :meth:`integrate`.
            color_from_depth: 4x4 colour optical <- depth optical (identity when None).
            splat: see :func:`~augmap.semantic.camera.align_depth_to_color`.
        """
        buf = self._aligned_buf
        if buf is None or buf.shape != color_intr.shape:
            buf = np.zeros(color_intr.shape, dtype=np.float32)
            self._aligned_buf = buf
        aligned = align_depth_to_color(depth, depth_intr, color_intr, color_from_depth, splat, buf)
        return self.integrate(aligned, detections, color_intr, pose, mount, stamp)

    def integrate_points(
        self,
        pts: MapPoints,
        detections: Sequence[Detection],
        image_shape: tuple[int, int],
        stamp: float,
    ) -> FrameUpdate:
        """Fuse already projected points (``pts.pixel`` indexes the detections' masks; points
        above the band are ignored, those below it are floor)."""
        p = self.params
        self._frames += 1
        det_cls = np.array([self.class_id(d.class_name) for d in detections], dtype=np.int32)
        k_all = len(self.class_names)
        keep = pts.z <= p.band[1]
        cells = self.spec.world_to_cell(pts.xy[keep])
        inside = self.spec.contains(cells)
        if not inside.any():
            self._refresh_objects(None, None, stamp)
            return FrameUpdate(0, 0, 0, 0, None)
        if detections:
            lab = _class_image(detections, det_cls, image_shape)
            pcls = lab.reshape(-1)[pts.pixel[keep][inside]]
        else:
            pcls = np.full(int(inside.sum()), -1, dtype=np.int32)
        cells, z = cells[inside], pts.z[keep][inside]
        ix0, iy0 = cells.min(axis=0)
        ix1, iy1 = cells.max(axis=0) + 1
        win = Window(int(ix0), int(iy0), int(ix1), int(iy1))
        w, h = win.width, win.height
        local = (cells[:, 1] - iy0) * w + (cells[:, 0] - ix0)
        band = z >= p.band[0]
        n_band = np.bincount(local[band], minlength=w * h).reshape(h, w)
        n_floor = np.bincount(local[~band], minlength=w * h).reshape(h, w)
        lab_sel = band & (pcls >= 0)
        n_lab = np.bincount(local[lab_sel] * k_all + pcls[lab_sel], minlength=w * h * k_all)
        n_lab = n_lab.reshape(h, w, k_all).transpose(2, 0, 1)
        return self._apply_counts(
            win, n_band, n_floor, n_lab, len(cells), int(np.count_nonzero(lab_sel)), stamp
        )

    def _apply_counts(
        self,
        win: Window,
        n_band: npt.NDArray[np.integer[Any]],
        n_floor: npt.NDArray[np.integer[Any]],
        n_lab: npt.NDArray[np.integer[Any]],
        npts: int,
        nlab: int,
        stamp: float,
    ) -> FrameUpdate:
        """The per-cell Bayes update from one frame's counts inside ``win``."""
        p = self.params
        k_all = len(self.class_names)
        sl = win.slices
        positive = np.zeros((k_all, win.height, win.width), dtype=np.bool_)
        n_obs, n_empty = _apply_kernel(
            self.evidence[(slice(None), *sl)],
            self.obstacle[sl],
            self.hits[sl],
            self._raw_labels[sl],
            self._best_p[sl],
            np.ascontiguousarray(n_band, dtype=np.int32),
            np.ascontiguousarray(n_floor, dtype=np.int32),
            np.ascontiguousarray(n_lab[:k_all], dtype=np.int32),
            positive,
            int(p.min_points),
            float(p.label_fraction),
            self._l_hit,
            self._l_miss,
            self._l_empty,
            self._l_min,
            self._l_max,
            self._l_thr,
        )
        self._touched = win.union(self._touched)
        seen = self._refresh_objects(win, positive, stamp, relabelled=True)
        return FrameUpdate(npts, nlab, int(n_obs), int(n_empty), win, seen)

    def _relabel(self, win: Window) -> None:
        """Best class and its probability per cell inside ``win`` (evidence changed only there)."""
        ev = self.evidence[(slice(None), *win.slices)]
        best = ev.argmax(axis=0)
        bestl = np.take_along_axis(ev, best[None], axis=0)[0]
        self._raw_labels[win.slices] = np.where(bestl >= self._l_thr, best, -1)
        self._best_p[win.slices] = 1.0 / (1.0 + np.exp(-bestl))

    def _refresh_objects(
        self,
        win: Window | None,
        positive: npt.NDArray[np.bool_] | None,
        stamp: float,
        relabelled: bool = False,
    ) -> list[int]:
        """Re-group labelled cells and associate the groups with the existing objects.

        Evidence changed only inside ``win``, but a group there may reach out, so groups are
        rebuilt over the whole touched region, class by class inside each class's bounding box.
        """
        if self._touched is None or not self.class_names:
            return []
        import cv2

        if win is not None and not relabelled:
            self._relabel(win)
        crop = self._touched
        sl = crop.slices
        lab = self._raw_labels[sl]
        prob = self._best_p[sl]
        old_ids = self.ids[sl]
        new_ids = np.zeros_like(old_ids)
        lab_out = lab.copy()
        res = self.spec.resolution
        ox, oy, oyaw = self.spec.origin
        c, s = math.cos(oyaw), math.sin(oyaw)
        old_records = self._records
        records: dict[int, _Record] = {}
        seen: list[int] = []
        for old_id, r in old_records.items():  # records outside the region stay as they are
            if not _overlaps(r.window, crop):
                records[old_id] = r
        gap = int(self.params.merge_gap)
        kernel = np.ones((3, 3), np.uint8)
        present = np.flatnonzero(
            np.bincount(lab[lab >= 0].ravel(), minlength=len(self.class_names))
        )
        for k in present.tolist():
            raw_full = lab == k
            rows = np.flatnonzero(raw_full.any(axis=1))
            cols = np.flatnonzero(raw_full.any(axis=0))
            m = gap + 1
            y0, y1 = max(0, rows[0] - m), min(crop.height, rows[-1] + 1 + m)
            x0, x1 = max(0, cols[0] - m), min(crop.width, cols[-1] + 1 + m)
            sub = (slice(y0, y1), slice(x0, x1))
            raw = raw_full[sub]
            closed = raw
            if gap > 0:
                # close gaps of unobserved cells (sparse rows of a surface seen at a grazing
                # angle) so one surface is one object; never over another class's cells
                cl = cv2.morphologyEx(raw.astype(np.uint8), cv2.MORPH_CLOSE, kernel, iterations=gap)
                closed = (cl.astype(bool) & (lab[sub] == -1)) | raw
                lab_out[sub][closed] = k
            comp, n = ndimage.label(closed, structure=_EIGHT)
            if n == 0:
                continue
            cnt, cx, cy, nraw, psum, p_comp, p_old, p_cnt = _component_stats(
                comp,
                n,
                raw,
                prob[sub],
                old_ids[sub],
                float(crop.ix0 + x0),
                float(crop.iy0 + y0),
                ox,
                oy,
                res,
                c,
                s,
            )
            conf = psum / np.maximum(nraw, 1)
            viewed = np.zeros(n + 1, dtype=bool)
            if win is not None and positive is not None and k < positive.shape[0]:
                # this frame's positive cells of class k, in sub-window coordinates
                wy0, wy1 = win.iy0 - crop.iy0 - y0, win.iy1 - crop.iy0 - y0
                wx0, wx1 = win.ix0 - crop.ix0 - x0, win.ix1 - crop.ix0 - x0
                py0, py1 = max(0, wy0), min(y1 - y0, wy1)
                px0, px1 = max(0, wx0), min(x1 - x0, wx1)
                if py1 > py0 and px1 > px0:
                    pk = positive[k, py0 - wy0 : py1 - wy0, px0 - wx0 : px1 - wx0]
                    cc = comp[py0:py1, px0:px1][pk]
                    viewed[cc] = True
                    viewed[0] = False
            match = self._match(k, p_comp, p_old, p_cnt, old_records)
            slices = ndimage.find_objects(comp)
            for ci in range(1, n + 1):
                sl_c = slices[ci - 1]
                if sl_c is None:
                    continue
                centroid = (float(cx[ci] / cnt[ci]), float(cy[ci] / cnt[ci]))
                rid: int | None = match.get(ci)
                if rid is None:
                    rid = self._nearest_lost(k, centroid, old_records, records, match)
                wnd = Window(
                    crop.ix0 + x0 + sl_c[1].start,
                    crop.iy0 + y0 + sl_c[0].start,
                    crop.ix0 + x0 + sl_c[1].stop,
                    crop.iy0 + y0 + sl_c[0].stop,
                )
                prev = old_records.get(rid) if rid is not None else None
                if prev is None or rid in records:
                    rid = self._next_id
                    self._next_id += 1
                    rec = _Record(rid, k, stamp, stamp, 0, 0, centroid, 0.0, wnd)
                else:
                    rec = replace(prev)
                rec.cells = int(cnt[ci])
                rec.centroid = centroid
                rec.confidence = float(conf[ci])
                rec.window = wnd
                rec.version += 1
                if viewed[ci]:
                    rec.views += 1
                    rec.last_seen = stamp
                    seen.append(rec.id)
                records[rec.id] = rec
                ys = slice(y0 + sl_c[0].start, y0 + sl_c[0].stop)
                xs = slice(x0 + sl_c[1].start, x0 + sl_c[1].stop)
                new_ids[ys, xs][comp[sl_c] == ci] = rec.id
        self.ids[sl] = new_ids
        self.labels[sl] = lab_out
        self._records = records
        for rid in list(self._poly_cache):
            if rid not in records:
                del self._poly_cache[rid]
        return seen

    @staticmethod
    def _match(
        k: int,
        p_comp: npt.NDArray[np.int64],
        p_old: npt.NDArray[np.int64],
        p_cnt: npt.NDArray[np.int64],
        old_records: dict[int, _Record],
    ) -> dict[int, int]:
        """Component -> previous object id of class k by largest cell overlap (one-to-one).

        ``p_comp``, ``p_old``, ``p_cnt``: the (component, previous id) overlaps and their cell
        counts, sorted by (component, id) (from :func:`_component_stats`)."""
        match: dict[int, int] = {}
        if p_comp.size == 0:
            return match
        olds = p_old.tolist()
        ok_ids = {i for i in set(olds) if i in old_records and old_records[i].cls == k}
        if not ok_ids:
            return match
        keep = np.array([i in ok_ids for i in olds], dtype=bool)
        comps_k, olds_k, uc = p_comp[keep], p_old[keep], p_cnt[keep]
        used: set[int] = set()
        for j in np.lexsort((olds_k, -uc)).tolist():  # largest overlap first, ties: oldest id
            ci, oi = int(comps_k[j]), int(olds_k[j])
            if ci in match or oi in used:
                continue
            match[ci] = oi
            used.add(oi)
        return match

    def _nearest_lost(
        self,
        k: int,
        centroid: tuple[float, float],
        old: dict[int, _Record],
        taken: dict[int, _Record],
        match: dict[int, int],
    ) -> int | None:
        used = set(match.values())
        best, best_d = None, self.params.associate_distance
        for rid, r in old.items():
            if r.cls != k or rid in taken or rid in used:
                continue
            d = math.hypot(r.centroid[0] - centroid[0], r.centroid[1] - centroid[1])
            if d <= best_d:
                best, best_d = rid, d
        return best

    # -- growth ---------------------------------------------------------------------------------
    def grow_to(self, spec: GridSpec, offset: tuple[int, int]) -> None:
        """Re-home every layer on a larger spec (from :meth:`GridSpec.grow`)."""
        dx, dy = offset
        self.evidence = (
            np.stack([embed(e, offset, spec.shape, 0.0) for e in self.evidence])
            if len(self.evidence)
            else np.zeros((0, *spec.shape), dtype=np.float32)
        )  # type: ignore[assignment]
        self.obstacle = embed(self.obstacle, offset, spec.shape, 0.0)  # type: ignore[assignment]
        self.hits = embed(self.hits, offset, spec.shape, 0)  # type: ignore[assignment]
        self.labels = embed(self.labels, offset, spec.shape, -1)  # type: ignore[assignment]
        self._raw_labels = embed(self._raw_labels, offset, spec.shape, -1)  # type: ignore[assignment]
        self._best_p = embed(self._best_p, offset, spec.shape, 0.5)  # type: ignore[assignment]
        self.ids = embed(self.ids, offset, spec.shape, 0)  # type: ignore[assignment]

        def shift(w: Window) -> Window:
            return Window(w.ix0 + dx, w.iy0 + dy, w.ix1 + dx, w.iy1 + dy)

        for r in self._records.values():
            r.window = shift(r.window)
            r.version += 1
        if self._touched is not None:
            self._touched = shift(self._touched)
        self._poly_cache.clear()
        self.spec = spec

    # -- outputs --------------------------------------------------------------------------------
    def probability(self, class_name: str) -> npt.NDArray[np.float32]:
        """(H, W) probability of one class per cell (0.5 where never observed)."""
        k = self._class_index.get(class_name)
        if k is None:
            raise InputError(
                f"unknown class {class_name!r}; known: {', '.join(self.class_names) or 'none'}"
            )
        return (1.0 / (1.0 + np.exp(-self.evidence[k]))).astype(np.float32)

    def class_mask(self, class_name: str) -> npt.NDArray[np.bool_]:
        """(H, W) cells labelled with ``class_name``."""
        k = self._class_index.get(class_name)
        if k is None:
            return np.zeros(self.spec.shape, dtype=bool)
        return np.asarray(self.labels == k)

    def obstacle_int8(self) -> npt.NDArray[np.int8]:
        """The band obstacle evidence as ROS int8 (-1 never observed, 0..100)."""
        from augmap.grid.occupancy import logodds_to_int8

        return logodds_to_int8(self.obstacle)

    def object_mask(self, object_id: int) -> npt.NDArray[np.bool_]:
        """(H, W) cells of one object."""
        return np.asarray(self.ids == int(object_id))

    def _polygon(self, r: _Record) -> Any:
        import shapely
        from shapely import affinity

        cached = self._poly_cache.get(r.id)
        if cached is not None and cached[0] == r.version:
            return cached[1]
        w = r.window
        sub = self.ids[w.slices] == r.id
        g = _cell_polygon_grid(sub)
        ox, oy, oyaw = self.spec.origin
        res = self.spec.resolution
        c, s = math.cos(oyaw), math.sin(oyaw)
        g = affinity.affine_transform(
            g,
            [
                res * c,
                -res * s,
                res * s,
                res * c,
                ox + res * (c * w.ix0 - s * w.iy0),
                oy + res * (s * w.ix0 + c * w.iy0),
            ],
        )
        g = shapely.normalize(shapely.simplify(g, 1e-6 * res))
        self._poly_cache[r.id] = (r.version, g)
        return g

    def objects(self, include_small: bool = False) -> list[SemanticObject]:
        """The fused objects, by id (groups below ``min_cells``/``min_views`` only when asked)."""
        p = self.params
        out = []
        area_cell = self.spec.resolution**2
        for rid in sorted(self._records):
            r = self._records[rid]
            if not include_small and (r.cells < p.min_cells or r.views < p.min_views):
                continue
            name = self.class_names[r.cls]
            out.append(
                SemanticObject(
                    id=r.id,
                    class_name=name,
                    polygon=self._polygon(r),
                    centroid=r.centroid,
                    area=r.cells * area_cell,
                    confidence=r.confidence,
                    views=r.views,
                    first_seen=r.first_seen,
                    last_seen=r.last_seen,
                    action=action_for(name, self.actions),
                    cells=r.cells,
                )
            )
        return out

    def footprints(self, include_ignored: bool = False) -> list[ObjectFootprint]:
        """The objects as the merge's inputs (``Session.set_objects``).

        "dynamic" objects are left out (they are live obstacles, :meth:`dynamic_mask`), and
        "ignore" ones unless ``include_ignored``.
        """
        out: list[ObjectFootprint] = []
        for o in self.objects():
            if o.action == ObjectAction.IGNORE and not include_ignored:
                continue
            fp = o.footprint()
            if fp is not None:
                out.append(fp)
        return out

    def dynamic_mask(self) -> npt.NDArray[np.bool_]:
        """(H, W) cells of the objects whose action is "dynamic" (people), for
        ``Session.set_dynamic``."""
        ids = [o.id for o in self.objects() if o.action == ObjectAction.DYNAMIC]
        if not ids:
            return np.zeros(self.spec.shape, dtype=bool)
        return np.isin(self.ids, ids)


@njit(cache=True)
def _apply_kernel(
    ev: npt.NDArray[np.float32],
    ob: npt.NDArray[np.float32],
    hits: npt.NDArray[np.int32],
    raw_labels: npt.NDArray[np.int16],
    best_p: npt.NDArray[np.float32],
    n_band: npt.NDArray[np.int32],
    n_floor: npt.NDArray[np.int32],
    n_lab: npt.NDArray[np.int32],
    positive: npt.NDArray[np.bool_],
    min_points: int,
    label_fraction: float,
    l_hit: float,
    l_miss: float,
    l_empty: float,
    l_min: float,
    l_max: float,
    l_thr: float,
) -> tuple[int, int]:
    """Per-cell binary Bayes update of every class plane and the obstacle plane inside one
    window, then the best class and its probability per cell. Returns (observed, empty)."""
    k_all, h, w = ev.shape
    n_obs = 0
    n_empty = 0
    for y in range(h):
        for x in range(w):
            nb = n_band[y, x]
            observed = nb >= min_points
            empty = (not observed) and nb == 0 and n_floor[y, x] >= min_points
            hits[y, x] += nb
            if observed:
                n_obs += 1
                need = max(1.0, label_fraction * nb)
                for k in range(k_all):
                    if n_lab[k, y, x] >= need:
                        positive[k, y, x] = True
                        e = ev[k, y, x] + l_hit
                    else:
                        e = ev[k, y, x] + l_miss
                    ev[k, y, x] = min(max(e, l_min), l_max)
                ob[y, x] = min(max(ob[y, x] + l_hit, l_min), l_max)
            elif empty:
                n_empty += 1
                for k in range(k_all):
                    ev[k, y, x] = min(max(ev[k, y, x] + l_empty, l_min), l_max)
                ob[y, x] = min(max(ob[y, x] + l_empty, l_min), l_max)
            best = -1
            bl = -np.inf
            for k in range(k_all):
                if ev[k, y, x] > bl:
                    bl = ev[k, y, x]
                    best = k
            raw_labels[y, x] = best if (best >= 0 and bl >= l_thr) else -1
            best_p[y, x] = 1.0 / (1.0 + math.exp(-bl)) if best >= 0 else 0.5
    return n_obs, n_empty


def _class_image(
    detections: Sequence[Detection],
    det_cls: npt.NDArray[np.int32],
    shape: tuple[int, int],
    out: npt.NDArray[np.int32] | None = None,
) -> npt.NDArray[np.int32]:
    """(H, W) class index per pixel (-1 none); overlapping masks go to the higher score. Only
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
        sub[det.mask[sy, sx]] = det_cls[i]
    return lab


def _overlaps(a: Window, b: Window) -> bool:
    return a.ix0 < b.ix1 and b.ix0 < a.ix1 and a.iy0 < b.iy1 and b.iy0 < a.iy1
