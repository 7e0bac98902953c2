"""Multi-view semantic fusion: each detected instance becomes one map object, fused over frames.

(Over 800 lines on purpose: :class:`SemanticFusion` is one state machine, hypotheses,
association, evidence and object life cycle over shared per-object grids, and splitting it would
only pass those grids between modules.)

Each frame's depth is projected into the map (:mod:`augmap.semantic.projection`) and the
detections' masks label the points. Per frame:

1. **Hypotheses.** A detection's band points make one object hypothesis: the cells where its
   points are at least a share ``label_fraction`` of the cell's band points (and the cell has
   ``min_points``), reduced to its main 8-connected group (gaps of ``merge_gap`` cells bridged),
   so a pixel of mask bleeding onto a wall metres behind does not stretch it.
2. **Association** (the Hungarian assignment, :func:`scipy.optimize.linear_sum_assignment`): a
   hypothesis is compared with each nearby object's *visible part* — the object's cells that
   this frame observes — by IoU, weighted by how probable the detection's class is for the
   object (``0.5 + 0.5 P(class)``). Pairs scoring at least ``associate_iou`` are matched one to
   one, maximising the total score. Hungarian rather than a greedy match because a frame often
   holds several same-class detections next to several same-class objects (a row of chairs),
   where taking the best pair first can leave the next detection with the wrong chair; the
   matrices are a few detections by a few objects, so it costs nothing. Comparing with the
   visible part, not the whole object, lets a partial view (one side of a chair) match fully,
   keeps a lamp on a night stand apart from the night stand (the lamp covers a small share of
   the stand's visible top), and keeps two touching chairs two objects (each detection covers
   its own chair). A detection of another class that covers an object's visible part (a table
   called a chair once) joins it and moves its class probabilities. An unmatched hypothesis lying
   inside a matched object of its class joins it (a detector that split one object); an object
   whose visible part a matched hypothesis covers is merged into the match (views that first
   saw two ends of one bed).
3. **Evidence.** Each object keeps its own per-cell log-odds of occupying the cell (binary Bayes
   with clamping, Kimera-style but per instance): ``p_hit`` where its hypothesis lands,
   ``p_miss`` where the frame observes the object's cells holding unlabelled points,
   ``p_empty`` where only floor is seen. Cells claimed by another detection give no evidence
   either way (a lamp standing on a night stand does not erode the stand). So false detections
   fade when later views see the place without them, and an object that left fades once the
   floor is seen where it stood; an object whose cells all drop below ``threshold`` is removed.
4. **Footprint.** The object's points (on a lattice of a fifth of a cell, with counts) inside
   its cells above ``threshold`` give its polygon in metres by its class's shape
   (:mod:`augmap.semantic.footprint`: trimmed oriented rectangle for furniture, trimmed convex
   hull otherwise), so the footprint fits the object rather than the cells it touches.

Objects keep their history (first and last seen, times seen, class probabilities: detection
scores summed per class) and may overlap; :attr:`SemanticFusion.labels` and
:attr:`SemanticFusion.ids` are renderings of their polygons, not the store.

The class -> action table (:mod:`augmap.merge.objects`) decides how objects enter the merge;
:meth:`SemanticFusion.footprints` gives the merge inputs, :meth:`SemanticFusion.dynamic_mask`
the live obstacle cells of "dynamic" ones (people) for ``Session.set_dynamic``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from augmap.errors import InputError
from augmap.grid.occupancy import logit
from augmap.grid.spec import GridSpec, Window, embed
from augmap.merge.objects import ObjectAction, ObjectFootprint, action_for
from augmap.semantic.camera import Intrinsics, Splat, align_depth_to_color
from augmap.semantic.counts import (
    cell_union,
    detection_image,
    frame_counts,
    local_slices,
    main_group,
)
from augmap.semantic.detectors import Detection
from augmap.semantic.footprint import Shape, fit_polygon, parse_shape, shape_for
from augmap.semantic.objects import SemanticObject
from augmap.semantic.params import FusionParams
from augmap.semantic.projection import MapPoints, PoseLike, map_from_camera
from augmap.typing import BoolArray, F32Array

IntCounts = npt.NDArray[np.integer[Any]]

SUB = 5
"""Point lattice: this many steps per cell (1 cm on 5 cm cells)."""


@dataclass(eq=False)
class _Object:
    """One fused instance: its cell evidence on its own window, its points and its history."""

    id: int
    window: Window
    ev: F32Array
    """(h, w) log-odds that the object occupies each cell of ``window``."""
    fine: F32Array
    """(h * SUB, w * SUB) its points per lattice step over ``window``."""
    class_scores: dict[str, float]
    first_seen: float
    last_seen: float
    seen: set[float] = field(default_factory=set)
    """Stamps of the frames a detection of it came from."""
    version: int = 0

    @property
    def views(self) -> int:
        return len(self.seen)

    def class_probabilities(self) -> dict[str, float]:
        total = sum(self.class_scores.values())
        if total <= 0:
            return {k: 1.0 / len(self.class_scores) for k in self.class_scores}
        return {k: v / total for k, v in self.class_scores.items()}

    def best_class(self) -> str:
        return max(sorted(self.class_scores), key=lambda k: self.class_scores[k])

    def grow(self, win: Window) -> None:
        """Make the window cover ``win`` too (new cells at log-odds 0, no points)."""
        u = self.window.union(win)
        if u == self.window:
            return
        w = self.window
        ev = np.zeros((u.height, u.width), dtype=np.float32)
        ev[local_slices(w, u)] = self.ev
        fine = np.zeros((u.height * SUB, u.width * SUB), dtype=np.float32)
        fy, fx = local_slices(w, u)
        fine[fy.start * SUB : fy.stop * SUB, fx.start * SUB : fx.stop * SUB] = self.fine
        self.ev, self.fine, self.window = ev, fine, u

    def add_points(self, g: npt.NDArray[np.float64]) -> None:
        """Count points given in continuous grid coordinates (inside the window)."""
        if len(g) == 0:
            return
        w = self.window
        fx = np.floor((g[:, 0] - w.ix0) * SUB).astype(np.int64)
        fy = np.floor((g[:, 1] - w.iy0) * SUB).astype(np.int64)
        fh, fw = self.fine.shape
        ok = (fx >= 0) & (fy >= 0) & (fx < fw) & (fy < fh)
        flat = np.bincount(fy[ok] * fw + fx[ok], minlength=fh * fw)
        self.fine += flat.reshape(fh, fw).astype(np.float32)

    def absorb(self, other: _Object) -> None:
        """Take another object's evidence (cell by cell, the larger), points and history."""
        self.grow(other.window)
        o = other.window
        ly, lx = local_slices(o, self.window)
        np.maximum(self.ev[ly, lx], other.ev, out=self.ev[ly, lx])
        self.fine[ly.start * SUB : ly.stop * SUB, lx.start * SUB : lx.stop * SUB] += other.fine
        for k, v in other.class_scores.items():
            self.class_scores[k] = self.class_scores.get(k, 0.0) + v
        self.first_seen = min(self.first_seen, other.first_seen)
        self.last_seen = max(self.last_seen, other.last_seen)
        self.seen |= other.seen
        self.version += 1


@dataclass
class FrameUpdate:
    """What one :meth:`SemanticFusion.integrate` call did."""

    points: int
    labelled_points: int
    observed_cells: int
    empty_cells: int
    window: Window | None
    objects_seen: list[int] = field(default_factory=list)
    objects_new: list[int] = field(default_factory=list)


@dataclass(frozen=True)
class _Patch:
    """A mask of cells on its own window of the grid."""

    window: Window
    mask: BoolArray

    def count(self) -> int:
        return int(np.count_nonzero(self.mask))

    def on(self, w: Window) -> BoolArray:
        """The mask on window ``w`` (False outside its own)."""
        out = np.zeros((w.height, w.width), dtype=bool)
        cut = self.window.intersect(w)
        if not cut.empty:
            out[local_slices(cut, w)] = self.mask[local_slices(cut, self.window)]
        return out

    def overlap(self, other: _Patch) -> int:
        cut = self.window.intersect(other.window)
        if cut.empty:
            return 0
        a = self.mask[local_slices(cut, self.window)]
        b = other.mask[local_slices(cut, other.window)]
        return int(np.count_nonzero(a & b))

    def contains(self, cells: npt.NDArray[np.int64]) -> BoolArray:
        """Which (N, 2) cells (ix, iy) are in the mask."""
        w = self.window
        x, y = cells[:, 0] - w.ix0, cells[:, 1] - w.iy0
        ok = (x >= 0) & (y >= 0) & (x < w.width) & (y < w.height)
        ok[ok] = self.mask[y[ok], x[ok]]
        return ok


class SemanticFusion:
    """Object instances fused over many RGB-D views (see the module docstring).

    Args:
        spec: the map grid (shared with the other layers).
        params: fusion parameters.
        actions: class -> action overrides (see :data:`augmap.merge.objects.DEFAULT_ACTIONS`;
            the older words "occupied" and "passable" are accepted).
        classes: classes to register up front (more are added as detections name them).
        shapes: class -> footprint shape overrides (see
            :data:`augmap.semantic.footprint.DEFAULT_SHAPES`).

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
        shapes: Mapping[str, str] | None = None,
    ) -> None:
        self.spec = spec
        self.params = params or FusionParams()
        self.actions: dict[str, ObjectAction] = {
            k: ObjectAction.parse(v, f"action of class {k!r}") for k, v in (actions or {}).items()
        }
        self.shapes: dict[str, Shape] = {
            k: parse_shape(v, f"shape of class {k!r}") for k, v in (shapes or {}).items()
        }
        self.class_names: list[str] = []
        self._class_index: dict[str, int] = {}
        self.obstacle: F32Array = np.zeros(spec.shape, dtype=np.float32)
        """(H, W) float32 log-odds that a cell holds something in the band (any class or none)."""
        self.hits: npt.NDArray[np.int32] = np.zeros(spec.shape, dtype=np.int32)
        """(H, W) int32 number of band points that ever landed in each cell."""
        self._objects: dict[int, _Object] = {}
        self._next_id = 1
        self._frames = 0
        self._poly_cache: dict[int, tuple[int, Any]] = {}
        self._render: tuple[int, npt.NDArray[np.int16], npt.NDArray[np.int32]] | None = None
        self._state = 0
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
        """The index of a class in :attr:`class_names` (and :attr:`labels`), registering it."""
        k = self._class_index.get(name)
        if k is None:
            k = len(self.class_names)
            self.class_names.append(name)
            self._class_index[name] = k
        return k

    def _count_scratch(
        self, k_all: int
    ) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int32], npt.NDArray[np.int32]]:
        """Grid-sized zeroed count planes for :func:`~augmap.semantic.counts.frame_counts` (kept
        between frames; the kernel leaves them zero), re-made when the grid or the labels grow."""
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
        """Frames integrated so far."""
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
        n_det = len(detections)
        for det in detections:
            self.class_id(det.class_name)
        if n_det:
            lab = detection_image(detections, intr.shape, self._lab_buf)
            self._lab_buf = lab
            n_lab_px = int(np.count_nonzero(lab[:: p.stride, :: p.stride] >= 0))
        else:
            lab = np.full((1, 1), -1, dtype=np.int32)
            n_lab_px = 0
        tm = map_from_camera(pose, mount)
        if p.model == "pinhole":
            params = np.array([intr.fx, intr.fy, intr.cx, intr.cy])
        else:
            params = np.array([intr.hfov / intr.width, intr.vfov / intr.height, intr.cx, intr.cy])
        ox, oy, oyaw = self.spec.origin
        g = np.array([ox, oy, math.cos(oyaw), math.sin(oyaw), 1.0 / self.spec.resolution])
        pbuf = np.empty((max(n_lab_px, 1), 2), dtype=np.float64)
        plab = np.empty(max(n_lab_px, 1), dtype=np.int32)
        n_band, n_floor, n_lab, ix0, iy0, ix1, iy1, npts, nlab = frame_counts(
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
            n_det,
            *self._count_scratch(n_det),
            pbuf,
            plab,
        )
        if npts == 0:
            return FrameUpdate(0, 0, 0, 0, None)
        win = Window(int(ix0), int(iy0), int(ix1), int(iy1))
        return self._apply_frame(
            win,
            n_band,
            n_floor,
            n_lab[:n_det],
            pbuf[:nlab],
            plab[:nlab],
            detections,
            int(npts),
            t,
        )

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
        but the aligned image and the label image are buffers kept between frames, so a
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
        for det in detections:
            self.class_id(det.class_name)
        n_det = len(detections)
        keep = pts.z <= p.band[1]
        gxy = self.spec.world_to_grid(pts.xy[keep])
        cells = np.floor(gxy).astype(np.int64)
        inside = self.spec.contains(cells)
        if not inside.any():
            return FrameUpdate(0, 0, 0, 0, None)
        if n_det:
            lab = detection_image(detections, image_shape)
            plab = lab.reshape(-1)[pts.pixel[keep][inside]]
        else:
            plab = np.full(int(inside.sum()), -1, dtype=np.int32)
        cells, gxy, z = cells[inside], gxy[inside], pts.z[keep][inside]
        ix0, iy0 = cells.min(axis=0)
        ix1, iy1 = cells.max(axis=0) + 1
        win = Window(int(ix0), int(iy0), int(ix1), int(iy1))
        w, h = win.width, win.height
        local = (cells[:, 1] - iy0) * w + (cells[:, 0] - ix0)
        band = z >= p.band[0]
        n_band = np.bincount(local[band], minlength=w * h).reshape(h, w)
        n_floor = np.bincount(local[~band], minlength=w * h).reshape(h, w)
        sel = band & (plab >= 0)
        k = max(n_det, 1)
        n_lab = np.bincount(local[sel] * k + plab[sel], minlength=w * h * k)
        n_lab = n_lab.reshape(h, w, k).transpose(2, 0, 1)[:n_det]
        return self._apply_frame(
            win,
            n_band,
            n_floor,
            n_lab,
            gxy[sel],
            plab[sel].astype(np.int32),
            detections,
            len(cells),
            float(stamp),
        )

    def _apply_frame(
        self,
        win: Window,
        n_band: IntCounts,
        n_floor: IntCounts,
        n_lab: IntCounts,
        pts: npt.NDArray[np.float64],
        pts_lab: npt.NDArray[np.int32],
        detections: Sequence[Detection],
        npts: int,
        stamp: float,
    ) -> FrameUpdate:
        """Obstacle evidence, hypotheses, association and object evidence from one frame's
        counts inside ``win`` (see the module docstring)."""
        p = self.params
        sl = win.slices
        observed = n_band >= p.min_points
        empty = (~observed) & (n_band == 0) & (n_floor >= p.min_points)
        self.hits[sl] += n_band.astype(np.int32)
        ob = self.obstacle[sl]
        ob[observed] += self._l_hit
        ob[empty] += self._l_empty
        np.clip(ob, self._l_min, self._l_max, out=ob)
        need = np.maximum(1.0, p.label_fraction * n_band)
        labelled = n_lab.sum(axis=0) >= need if len(n_lab) else np.zeros(n_band.shape, bool)
        unlabelled = observed & ~labelled
        # 1. hypotheses (each on the bounding window of its points)
        order = np.argsort(pts_lab, kind="stable")
        bounds = np.searchsorted(pts_lab[order], np.arange(len(detections) + 1))
        own: list[npt.NDArray[np.float64]] = []
        hyp: dict[int, _Patch] = {}
        gap = int(p.merge_gap)
        for i in range(len(detections)):
            g = pts[order[bounds[i] : bounds[i + 1]]]
            own.append(g)
            if len(g) == 0:
                continue
            c0 = np.floor(g.min(axis=0)).astype(np.int64) - (win.ix0, win.iy0)
            c1 = np.floor(g.max(axis=0)).astype(np.int64) + 1 - (win.ix0, win.iy0)
            x0, y0 = max(int(c0[0]), 0), max(int(c0[1]), 0)
            x1, y1 = min(int(c1[0]), win.width), min(int(c1[1]), win.height)
            sub = (slice(y0, y1), slice(x0, x1))
            li = n_lab[i][sub]
            group = main_group(observed[sub] & (li >= need[sub]), li, gap)
            if group.any():
                w = Window(win.ix0 + x0, win.iy0 + y0, win.ix0 + x1, win.iy0 + y1)
                hyp[i] = _Patch(w, group)
        # 2. association
        near = [o for o in self._objects.values() if not o.window.intersect(win).empty]
        visible = {o.id: self._visible(o, win, observed) for o in near}
        match = self._associate(hyp, detections, near, visible)
        objs = {o.id: o for o in near}
        seen: list[int] = []
        new: list[int] = []
        merged: set[int] = set()
        matched_ids = set(match.values())
        for i, cells in hyp.items():
            det = detections[i]
            # objects of the class whose visible part this hypothesis covers are the same object
            # (unless another detection of this frame is theirs)
            same = {match[i]} if i in match else set()
            for k, (vis, _) in visible.items():
                nv = vis.count()
                if k in merged or k in same or k in matched_ids or nv == 0:
                    continue
                if objs[k].best_class() != det.class_name:
                    continue
                if vis.overlap(cells) >= 0.8 * nv:
                    same.add(k)
            if not same:
                o = self._new_object(cells.window, stamp)
                objs[o.id] = o
                new.append(o.id)
                match[i] = o.id
                continue
            keep = min(same)
            for k in sorted(same - {keep}):
                objs[keep].absorb(objs[k])
                merged.add(k)
                self._objects.pop(k, None)
                self._poly_cache.pop(k, None)
                for j, m in match.items():
                    if m == k:
                        match[j] = keep
            match[i] = keep
        for i, cells in hyp.items():
            o = objs[match[i]]
            if o.id in merged:
                continue
            det = detections[i]
            o.grow(cells.window)
            self._update(o, win, cells, unlabelled, empty)
            g = own[i]
            if len(g):
                o.add_points(g[cells.contains(np.floor(g).astype(np.int64))])
            sc = o.class_scores
            sc[det.class_name] = sc.get(det.class_name, 0.0) + max(float(det.score), 1e-3)
            o.seen.add(stamp)
            o.last_seen = max(o.last_seen, stamp)
            if o.id not in seen:
                seen.append(o.id)
        for o in near:
            if o.id in merged or o.id in seen:
                continue
            self._update(o, win, None, unlabelled, empty)
        for o in list(objs.values()):
            if o.id not in merged and not (o.ev >= self._l_thr).any():
                self._objects.pop(o.id, None)
                self._poly_cache.pop(o.id, None)
        self._state += 1
        return FrameUpdate(
            npts,
            len(pts),
            int(np.count_nonzero(observed)),
            int(np.count_nonzero(empty)),
            win,
            [i for i in seen if i in self._objects],
            [i for i in new if i in self._objects],
        )

    def _new_object(self, win: Window, stamp: float) -> _Object:
        o = _Object(
            self._next_id,
            win,
            np.zeros((win.height, win.width), dtype=np.float32),
            np.zeros((win.height * SUB, win.width * SUB), dtype=np.float32),
            {},
            stamp,
            stamp,
        )
        self._next_id += 1
        self._objects[o.id] = o
        return o

    def _visible(self, o: _Object, win: Window, observed: BoolArray) -> tuple[_Patch, _Patch]:
        """(the object's cells this frame observes, its cells) on their common window."""
        cut = o.window.intersect(win)
        if cut.empty:
            e = np.zeros((0, 0), dtype=bool)
            return _Patch(cut, e), _Patch(cut, e)
        sup = o.ev[local_slices(cut, o.window)] >= self._l_thr
        return _Patch(cut, sup & observed[local_slices(cut, win)]), _Patch(cut, sup)

    def _associate(
        self,
        hyp: Mapping[int, _Patch],
        detections: Sequence[Detection],
        near: Sequence[_Object],
        visible: Mapping[int, tuple[_Patch, _Patch]],
    ) -> dict[int, int]:
        """Detection index -> object id: Hungarian on IoU with the visible part, class-weighted,
        gated; then unmatched detections lying inside a matched object of their class."""
        from scipy.optimize import linear_sum_assignment

        match: dict[int, int] = {}
        if not hyp or not near:
            return match
        di = list(hyp)
        score = np.zeros((len(di), len(near)))
        for a, i in enumerate(di):
            h = hyp[i]
            nh = h.count()
            cls = detections[i].class_name
            for b, o in enumerate(near):
                vis = visible[o.id][0]
                inter = vis.overlap(h)
                if inter == 0:
                    continue
                iou = inter / (nh + vis.count() - inter)
                score[a, b] = iou * (0.5 + 0.5 * o.class_probabilities().get(cls, 0.0))
        rows, cols = linear_sum_assignment(-score)
        for a, b in zip(rows.tolist(), cols.tolist(), strict=True):
            if score[a, b] >= self.params.associate_iou:
                match[di[a]] = near[b].id
        taken = set(match.values())
        for i in di:
            if i in match:
                continue
            h = hyp[i]
            nh = h.count()
            cls = detections[i].class_name
            for o in near:
                if o.id not in taken or o.best_class() != cls:
                    continue
                if visible[o.id][1].overlap(h) >= 0.8 * nh:
                    match[i] = o.id
                    break
        return match

    def _update(
        self,
        o: _Object,
        win: Window,
        hit: _Patch | None,
        unlabelled: BoolArray,
        empty: BoolArray,
    ) -> None:
        """One frame's evidence for object ``o``: hit cells, observed unlabelled cells, floor."""
        cut = o.window.intersect(win)
        if cut.empty:
            return
        fl = local_slices(cut, win)
        ev = o.ev[local_slices(cut, o.window)]
        before = ev >= self._l_thr
        if hit is not None:
            h = hit.on(cut)
            ev[h] += self._l_hit
            ev[unlabelled[fl] & ~h] += self._l_miss
            ev[empty[fl] & ~h] += self._l_empty
        else:
            ev[unlabelled[fl]] += self._l_miss
            ev[empty[fl]] += self._l_empty
        np.clip(ev, self._l_min, self._l_max, out=ev)
        if hit is not None or not np.array_equal(before, ev >= self._l_thr):
            o.version += 1

    # -- growth ---------------------------------------------------------------------------------
    def grow_to(self, spec: GridSpec, offset: tuple[int, int]) -> None:
        """Re-home every layer on a larger spec (from :meth:`GridSpec.grow`)."""
        dx, dy = offset
        self.obstacle = embed(self.obstacle, offset, spec.shape, 0.0)  # type: ignore[assignment]
        self.hits = embed(self.hits, offset, spec.shape, 0)  # type: ignore[assignment]
        for o in self._objects.values():
            w = o.window
            o.window = Window(w.ix0 + dx, w.iy0 + dy, w.ix1 + dx, w.iy1 + dy)
            o.version += 1
        self._poly_cache.clear()
        self._render = None
        self._state += 1
        self.spec = spec

    # -- outputs --------------------------------------------------------------------------------
    def _reported(self) -> list[_Object]:
        p = self.params
        out = []
        for oid in sorted(self._objects):
            o = self._objects[oid]
            if o.views >= p.min_views and np.count_nonzero(o.ev >= self._l_thr) >= p.min_cells:
                out.append(o)
        return out

    def _polygon(self, o: _Object) -> Any:
        """The object's footprint (map metres) by its class's shape; cached per version."""
        from shapely import affinity

        cached = self._poly_cache.get(o.id)
        if cached is not None and cached[0] == o.version:
            return cached[1]
        sup = o.ev >= self._l_thr
        w = o.window
        geom = None
        cls = o.best_class()
        shape = shape_for(cls, self.shapes)
        if shape != "cells":
            fine = np.where(np.repeat(np.repeat(sup, SUB, axis=0), SUB, axis=1), o.fine, 0.0)
            fy, fx = np.nonzero(fine)
            if len(fy) >= 8:
                g = np.column_stack([w.ix0 + (fx + 0.5) / SUB, w.iy0 + (fy + 0.5) / SUB])
                geom = fit_polygon(g, fine[fy, fx], shape, self.params.footprint_trim)
        if geom is None:
            geom = affinity.translate(cell_union(sup), w.ix0, w.iy0)
        ox, oy, oyaw = self.spec.origin
        res = self.spec.resolution
        c, s = math.cos(oyaw), math.sin(oyaw)
        geom = affinity.affine_transform(geom, [res * c, -res * s, res * s, res * c, ox, oy])
        self._poly_cache[o.id] = (o.version, geom)
        return geom

    def _semantic(self, o: _Object) -> SemanticObject:
        poly = self._polygon(o)
        cls = o.best_class()
        probs = o.class_probabilities()
        sup = o.ev >= self._l_thr
        n = int(np.count_nonzero(sup))
        exist = float(np.mean(1.0 / (1.0 + np.exp(-o.ev[sup])))) if n else 0.0
        c = poly.centroid
        return SemanticObject(
            id=o.id,
            class_name=cls,
            polygon=poly,
            centroid=(float(c.x), float(c.y)),
            area=float(poly.area),
            confidence=float(exist * probs.get(cls, 0.0)),
            views=o.views,
            first_seen=o.first_seen,
            last_seen=o.last_seen,
            action=action_for(cls, self.actions),
            cells=n,
            class_probabilities=probs,
        )

    def objects(self, include_small: bool = False) -> list[SemanticObject]:
        """The fused objects, by id (those below ``min_cells``/``min_views`` only when asked)."""
        objs = list(self._objects.values()) if include_small else self._reported()
        return [self._semantic(o) for o in sorted(objs, key=lambda o: o.id)]

    def _rendering(self) -> tuple[npt.NDArray[np.int16], npt.NDArray[np.int32]]:
        """(class index, object id) per cell from the reported objects' polygons; where they
        overlap the more confident object is drawn on top."""
        if self._render is not None and self._render[0] == self._state:
            return self._render[1], self._render[2]
        labels = np.full(self.spec.shape, -1, dtype=np.int16)
        ids = np.zeros(self.spec.shape, dtype=np.int32)
        for so in sorted(self.objects(), key=lambda o: (o.confidence, -o.id)):
            m = self.footprint_cells(so.polygon)
            labels[m] = self.class_id(so.class_name)
            ids[m] = so.id
        self._render = (self._state, labels, ids)
        return labels, ids

    @property
    def labels(self) -> npt.NDArray[np.int16]:
        """(H, W) class index (into :attr:`class_names`) drawn in each cell, -1 none: a
        rendering of the objects' footprints (the most confident on top)."""
        return self._rendering()[0]

    @property
    def ids(self) -> npt.NDArray[np.int32]:
        """(H, W) object id drawn in each cell (0 none), rendered like :attr:`labels`."""
        return self._rendering()[1]

    def probability(self, class_name: str) -> F32Array:
        """(H, W) the highest cell probability of the objects of ``class_name`` (0.5 where none
        of them has evidence)."""
        if class_name not in self._class_index:
            raise InputError(
                f"unknown class {class_name!r}; known: {', '.join(self.class_names) or 'none'}"
            )
        out = np.zeros(self.spec.shape, dtype=np.float32)
        for o in self._objects.values():
            if o.best_class() != class_name:
                continue
            sl = o.window.slices
            np.maximum(out[sl], o.ev, out=out[sl])
        return (1.0 / (1.0 + np.exp(-out))).astype(np.float32)

    def class_mask(self, class_name: str) -> BoolArray:
        """(H, W) cells inside the footprint of any reported object of ``class_name`` (objects
        may overlap, so one cell can be in the masks of several classes)."""
        out = np.zeros(self.spec.shape, dtype=bool)
        for so in self.objects():
            if so.class_name == class_name:
                out |= self.footprint_cells(so.polygon)
        return out

    def footprint_cells(self, polygon: Any) -> BoolArray:
        """(H, W) the cells a footprint meets: centres within half a cell of the polygon
        (mitred), the rule the ground truth and the costmap use for obstacles."""
        from augmap.grid.polygon import rasterize_polygon

        return rasterize_polygon(
            self.spec, polygon.buffer(0.5 * self.spec.resolution, join_style="mitre")
        )

    def obstacle_int8(self) -> npt.NDArray[np.int8]:
        """The band obstacle evidence as ROS int8 (-1 never observed, 0..100)."""
        from augmap.grid.occupancy import logodds_to_int8

        return logodds_to_int8(self.obstacle)

    def object_mask(self, object_id: int) -> BoolArray:
        """(H, W) the cells of one object's evidence at or above ``threshold``."""
        out = np.zeros(self.spec.shape, dtype=bool)
        o = self._objects.get(int(object_id))
        if o is not None:
            out[o.window.slices] = o.ev >= self._l_thr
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

    def dynamic_mask(self) -> BoolArray:
        """(H, W) cells of the objects whose action is "dynamic" (people), for
        ``Session.set_dynamic``."""
        out = np.zeros(self.spec.shape, dtype=bool)
        for so in self.objects():
            if so.action == ObjectAction.DYNAMIC:
                out |= self.object_mask(so.id)
        return out
