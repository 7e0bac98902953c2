"""Map and object metrics, as the two papers report them.

- :func:`map_iou`: IoU of the occupied cells of a reconstructed map and a reference layout
  (the paper's 97 % global map); :func:`mask_iou` for any two cell masks.
- :func:`polygon_iou`, :func:`object_iou`: IoU of an object's fused footprint and its true one
  (the paper's 97.3 % chair).
- :func:`semantic_completeness`: share of an object's true footprint covered by cells fused with
  its class (68.7 % single view -> 94.1 % multi-view).
- :func:`position_error`: centroid distance (3.1 cm mean).
- :func:`match_objects` / :func:`evaluate_objects`: one-to-one same-class matching of fused
  objects to true ones, object precision and recall, per-object IoU, completeness and error.
- :func:`average_precision` / :func:`detection_map` / :func:`evaluate_detector`: COCO-style
  AP@0.5 (101-point interpolation, greedy score-ordered matching, maxDets 100) of detections on
  labelled frames, mask or box IoU; the tests check it against pycocotools.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from augmap.errors import InputError
from augmap.grid.polygon import rasterize_polygon
from augmap.grid.spec import GridSpec

IouType = Literal["segm", "bbox"]


# -------------------------------------------------------------------------------------------------
# maps


def mask_iou(a: npt.ArrayLike, b: npt.ArrayLike) -> float:
    """IoU of two boolean masks of the same shape (1.0 when both are empty)."""
    x = np.asarray(a, dtype=bool)
    y = np.asarray(b, dtype=bool)
    if x.shape != y.shape:
        raise InputError(f"mask shapes differ: {x.shape} vs {y.shape}")
    union = np.count_nonzero(x | y)
    if union == 0:
        return 1.0
    return float(np.count_nonzero(x & y) / union)


def map_iou(
    pred: npt.ArrayLike, ref: npt.ArrayLike, occupied_thresh: int = 65, known_only: bool = False
) -> float:
    """IoU of the occupied cells of two int8 occupancy grids (ROS values, -1 unknown).

    Args:
        pred, ref: (H, W) int8 on the same spec.
        occupied_thresh: a cell is occupied when its value is >= this (0..100).
        known_only: compare only cells known in both (unknown cells count as not occupied
            otherwise).
    """
    p = np.asarray(pred)
    r = np.asarray(ref)
    if p.shape != r.shape:
        raise InputError(f"map shapes differ: {p.shape} vs {r.shape}")
    po = p >= occupied_thresh
    ro = r >= occupied_thresh
    if known_only:
        known = (p >= 0) & (r >= 0)
        po &= known
        ro &= known
    return mask_iou(po, ro)


def polygon_iou(a: Any, b: Any) -> float:
    """IoU of two shapely polygons (exact areas)."""
    if a.is_empty and b.is_empty:
        return 1.0
    union = a.union(b).area
    if union <= 0:
        return 0.0
    return float(a.intersection(b).area / union)


def object_iou(fused: Any, truth: Any) -> float:
    """IoU of a fused footprint (anything with ``.polygon``, or a polygon) and the true one."""
    return polygon_iou(getattr(fused, "polygon", fused), getattr(truth, "polygon", truth))


def semantic_completeness(spec: GridSpec, class_cells: npt.ArrayLike, truth_polygon: Any) -> float:
    """Share of the true footprint's cells that carry the fused class label.

    Args:
        spec: the grid.
        class_cells: (H, W) bool, cells fused with the object's class (e.g.
            ``fusion.class_mask("chair")``) or the object's own cells.
        truth_polygon: the object's true footprint (map metres).
    """
    truth = rasterize_polygon(spec, truth_polygon)
    n = np.count_nonzero(truth)
    if n == 0:
        raise InputError("true footprint covers no cell centre of the grid")
    cells = np.asarray(class_cells, dtype=bool)
    if cells.shape != spec.shape:
        raise InputError(f"class mask shape {cells.shape} != spec shape {spec.shape}")
    return float(np.count_nonzero(cells & truth) / n)


def position_error(a: Sequence[float] | Any, b: Sequence[float] | Any) -> float:
    """Distance (m) between two centroids (or objects with ``.centroid``)."""
    pa = _xy(getattr(a, "centroid", a))
    pb = _xy(getattr(b, "centroid", b))
    return float(math.hypot(pa[0] - pb[0], pa[1] - pb[1]))


def _xy(c: Any) -> tuple[float, float]:
    if hasattr(c, "x") and not isinstance(c, tuple):  # a shapely Point
        return (float(c.x), float(c.y))
    return (float(c[0]), float(c[1]))


# -------------------------------------------------------------------------------------------------
# objects


@dataclass(frozen=True)
class TruthObject:
    """A true object footprint: id, class, shapely polygon (map metres)."""

    id: str | int
    class_name: str
    polygon: Any

    @property
    def centroid(self) -> tuple[float, float]:
        """Centre of the footprint (map frame, m)."""
        c = self.polygon.centroid
        return (float(c.x), float(c.y))


@dataclass(frozen=True)
class ObjectMatch:
    """A fused object matched to a true one."""

    fused_id: int
    truth_id: str | int
    class_name: str
    iou: float
    position_error: float
    completeness: float | None


@dataclass(frozen=True)
class ObjectReport:
    """Object-level scores: precision, recall and per-match figures."""

    matches: list[ObjectMatch]
    false_positives: list[int]
    missed: list[str | int]
    precision: float
    recall: float
    mean_iou: float
    mean_position_error: float
    mean_completeness: float | None

    def to_dict(self) -> dict[str, Any]:
        """The scores and matches as a JSON object (metrics.json)."""
        return {
            "precision": self.precision,
            "recall": self.recall,
            "mean_iou": self.mean_iou,
            "mean_position_error_m": self.mean_position_error,
            "mean_completeness": self.mean_completeness,
            "matches": [m.__dict__ for m in self.matches],
            "false_positives": self.false_positives,
            "missed": self.missed,
        }


def _poly(o: Any) -> Any:
    return getattr(o, "polygon", None)


def match_objects(
    fused: Sequence[Any], truth: Sequence[Any], min_iou: float = 0.1, max_distance: float = 0.5
) -> list[tuple[int, int, float]]:
    """One-to-one same-class matching of fused to true objects.

    A pair qualifies when the footprints' IoU >= ``min_iou`` or the centroids are within
    ``max_distance`` (m); pairs are taken greedily by IoU, then by distance.

    Returns:
        (fused index, truth index, iou) triples.
    """
    cand: list[tuple[float, float, int, int]] = []
    for i, f in enumerate(fused):
        for j, t in enumerate(truth):
            if f.class_name != t.class_name:
                continue
            iou = polygon_iou(_poly(f), _poly(t))
            d = position_error(_centroid(f), _centroid(t))
            if iou >= min_iou or d <= max_distance:
                cand.append((-iou, d, i, j))
    cand.sort()
    used_f: set[int] = set()
    used_t: set[int] = set()
    out = []
    for neg_iou, _, i, j in cand:
        if i in used_f or j in used_t:
            continue
        used_f.add(i)
        used_t.add(j)
        out.append((i, j, -neg_iou))
    return out


def _centroid(o: Any) -> tuple[float, float]:
    c = getattr(o, "centroid", None)
    return _xy(o.polygon.centroid if c is None else c)


def evaluate_objects(
    fused: Sequence[Any],
    truth: Sequence[Any],
    spec: GridSpec | None = None,
    class_masks: Mapping[str, npt.ArrayLike] | None = None,
    min_iou: float = 0.1,
    max_distance: float = 0.5,
) -> ObjectReport:
    """Object precision/recall, IoU, position error and (with ``class_masks``) completeness.

    Args:
        fused: objects with ``id, class_name, polygon, centroid`` (e.g. ``SemanticObject``).
        truth: objects with ``id, class_name, polygon`` (e.g. :class:`TruthObject`).
        spec, class_masks: the grid and class -> (H, W) fused cells, for completeness.
    """
    matches = match_objects(fused, truth, min_iou, max_distance)
    out = []
    for i, j, iou in matches:
        f, t = fused[i], truth[j]
        comp = None
        if spec is not None and class_masks is not None and f.class_name in class_masks:
            comp = semantic_completeness(spec, class_masks[f.class_name], t.polygon)
        out.append(
            ObjectMatch(
                int(f.id), t.id, f.class_name, iou, position_error(_centroid(f), _centroid(t)), comp
            )
        )
    mf = {i for i, _, _ in matches}
    mt = {j for _, j, _ in matches}
    fps = [int(f.id) for i, f in enumerate(fused) if i not in mf]
    missed = [t.id for j, t in enumerate(truth) if j not in mt]
    prec = len(matches) / len(fused) if fused else (1.0 if not truth else 0.0)
    rec = len(matches) / len(truth) if truth else 1.0
    comps = [m.completeness for m in out if m.completeness is not None]
    return ObjectReport(
        out,
        fps,
        missed,
        float(prec),
        float(rec),
        float(np.mean([m.iou for m in out])) if out else 0.0,
        float(np.mean([m.position_error for m in out])) if out else math.nan,
        float(np.mean(comps)) if comps else None,
    )


# -------------------------------------------------------------------------------------------------
# detection AP (COCO style)

_RECALL_POINTS = np.linspace(0.0, 1.0, 101)


def _det_iou(dets: Sequence[Any], gts: Sequence[Any], iou_type: IouType) -> npt.NDArray[np.float64]:
    if not dets or not gts:
        return np.zeros((len(dets), len(gts)))
    if iou_type == "bbox":
        from augmap.semantic.detectors import box_iou

        return box_iou([d.box for d in dets], [g.box for g in gts])
    dm = np.stack([np.asarray(d.mask, dtype=bool).reshape(-1) for d in dets]).astype(np.float32)
    gm = np.stack([np.asarray(g.mask, dtype=bool).reshape(-1) for g in gts]).astype(np.float32)
    inter = dm @ gm.T
    union = dm.sum(1)[:, None] + gm.sum(1)[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0).astype(np.float64)


@dataclass(frozen=True)
class DetectionReport:
    """COCO-style detection scores at one IoU threshold."""

    map: float
    per_class: dict[str, float]
    iou_threshold: float
    iou_type: str
    images: int
    ground_truths: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The scores as a JSON object (metrics.json)."""
        return {
            "mAP": self.map,
            "per_class": self.per_class,
            "iou_threshold": self.iou_threshold,
            "iou_type": self.iou_type,
            "images": self.images,
            "ground_truths": self.ground_truths,
        }


def average_precision(scores: npt.ArrayLike, tp: npt.ArrayLike, n_gt: int) -> float:
    """COCO 101-point interpolated AP from detections' scores and true-positive flags."""
    if n_gt == 0:
        return math.nan
    s = np.asarray(scores, dtype=np.float64)
    t = np.asarray(tp, dtype=bool)
    if s.size == 0:
        return 0.0
    order = np.argsort(-s, kind="mergesort")
    t = t[order]
    tps = np.cumsum(t)
    fps = np.cumsum(~t)
    rec = tps / n_gt
    prec = tps / np.maximum(tps + fps, np.finfo(np.float64).eps)
    # precision envelope (monotone non-increasing from the right)
    prec = np.maximum.accumulate(prec[::-1])[::-1]
    idx = np.searchsorted(rec, _RECALL_POINTS, side="left")
    q = np.where(idx < prec.size, prec[np.minimum(idx, prec.size - 1)], 0.0)
    return float(q.mean())


def detection_map(
    detections: Sequence[Sequence[Any]],
    ground_truth: Sequence[Sequence[Any]],
    iou_threshold: float = 0.5,
    iou_type: IouType = "segm",
    max_dets: int = 100,
) -> DetectionReport:
    """mAP of detections against labelled frames, COCO's way.

    Args:
        detections: per image, objects with ``class_name, score, mask, box``
            (:class:`~augmap.semantic.detectors.Detection`).
        ground_truth: per image, objects with ``class_name, mask, box``.
        iou_threshold: a detection matches a same-class ground truth at IoU >= this.
        iou_type: "segm" (mask IoU) or "bbox".
        max_dets: per image, only the top-scoring ``max_dets`` detections count (COCO keeps
            them per category).

    Matching follows pycocotools: per image and class, detections in score order each take
    the unmatched ground truth of highest IoU at or above the threshold. Classes without
    ground truth are left out of the mean.
    """
    if len(detections) != len(ground_truth):
        raise InputError(
            f"detections for {len(detections)} images but ground truth for {len(ground_truth)}"
        )
    if iou_type not in ("segm", "bbox"):
        raise InputError(f"iou_type must be 'segm' or 'bbox', got {iou_type!r}")
    classes = sorted(
        {g.class_name for gts in ground_truth for g in gts}
        | {d.class_name for ds in detections for d in ds}
    )
    scores: dict[str, list[float]] = {c: [] for c in classes}
    flags: dict[str, list[bool]] = {c: [] for c in classes}
    n_gt: dict[str, int] = dict.fromkeys(classes, 0)
    for dets, gts in zip(detections, ground_truth, strict=True):
        for c in classes:
            g = [x for x in gts if x.class_name == c]
            d = sorted((x for x in dets if x.class_name == c), key=lambda x: -x.score)[:max_dets]
            n_gt[c] += len(g)
            if not d:
                continue
            ious = _det_iou(d, g, iou_type)
            taken = np.zeros(len(g), dtype=bool)
            for i, det in enumerate(d):
                m = -1
                best = min(iou_threshold, 1 - 1e-10)
                for j in range(len(g)):
                    if taken[j] or ious[i, j] < best:
                        continue
                    best = ious[i, j]
                    m = j
                if m >= 0:
                    taken[m] = True
                scores[c].append(float(det.score))
                flags[c].append(m >= 0)
    per_class = {}
    for c in classes:
        if n_gt[c] == 0:
            continue
        per_class[c] = average_precision(scores[c], flags[c], n_gt[c])
    mean = float(np.mean(list(per_class.values()))) if per_class else math.nan
    return DetectionReport(
        mean,
        per_class,
        iou_threshold,
        iou_type,
        len(detections),
        {c: n for c, n in n_gt.items() if n},
    )


def evaluate_detector(
    detector: Any,
    frames: Iterable[Any],
    iou_threshold: float = 0.5,
    iou_type: IouType = "segm",
    classes_of_interest: Iterable[str] | None = None,
    min_pixels: int = 1,
) -> DetectionReport:
    """mAP@``iou_threshold`` of any :class:`~augmap.semantic.detectors.Detector` on labelled
    frames (:class:`~augmap.semantic.detectors.RGBDFrame` with ``instance``/``classes``)."""
    from augmap.semantic.detectors import ground_truth_detections

    keep = None if classes_of_interest is None else set(classes_of_interest)
    dets: list[list[Any]] = []
    gts: list[list[Any]] = []
    for fr in frames:
        g = ground_truth_detections(fr, keep, min_pixels)
        d = [x for x in detector.detect(fr) if keep is None or x.class_name in keep]
        dets.append(d)
        gts.append(g)
    return detection_map(dets, gts, iou_threshold, iou_type)


# ---------------------------------------------------------------------------------------------
# change reports (a patrol's "appeared / missing / moved" events against the scripted truth)

#: report kinds that claim a change, and what each claims (older and newer spellings)
CHANGE_KINDS: dict[str, str] = {
    "appeared": "added",
    "added": "added",
    "missing": "removed",
    "removed": "removed",
    "moved": "moved",
}


@dataclass(frozen=True)
class TruthChange:
    """A change that really happened: ``kind`` added | moved | removed, the object's class,
    where it is after the change (``at``; added, moved) and where it was (``origin``; moved,
    removed), at ``time`` (s)."""

    kind: str
    class_name: str
    time: float
    at: tuple[float, float] | None = None
    origin: tuple[float, float] | None = None


@dataclass(frozen=True)
class ChangeScores:
    """Precision and recall of change reports.

    Attributes:
        reports: change reports made (people are not changes).
        true_reports: reports that match a real change (class, place, after its time).
        false_reports: the others.
        changes: real changes; ``found`` of them reported at least once.
        precision, recall: true_reports / reports, found / changes (NaN when undefined).
    """

    reports: int
    true_reports: int
    false_reports: int
    changes: int
    found: int
    precision: float
    recall: float


def _near(a: Sequence[float] | None, b: Sequence[float] | None, tol: float) -> bool:
    return a is not None and b is not None and math.hypot(a[0] - b[0], a[1] - b[1]) <= tol


def _report_matches(r: Mapping[str, Any], c: TruthChange, tolerance: float) -> bool:
    claim = CHANGE_KINDS[r["kind"]]
    if r.get("class") != c.class_name or float(r["t"]) < c.time:
        return False
    here = (float(r["x"]), float(r["y"]))
    there = (float(r["from_x"]), float(r["from_y"])) if "from_x" in r and "from_y" in r else None
    if claim == "added":  # something is here now
        return _near(here, c.at, tolerance)
    if claim == "removed":  # something that was here is gone
        return _near(here, c.origin, tolerance)
    # moved: from its old place to here (either end right is a true report of the change)
    return _near(here, c.at, tolerance) or _near(there, c.origin, tolerance)


def change_scores(
    truth: Sequence[TruthChange], reports: Iterable[Mapping[str, Any]], tolerance: float = 0.8
) -> ChangeScores:
    """Score change reports (dicts with ``kind``, ``class``, ``t``, ``x``, ``y`` and, for a
    move, ``from_x``/``from_y``) against the real changes.

    A report is true when it matches a real change of its class, made no later than the
    report, at the place it claims: an added or a moved object's new place (an "appeared"
    report), a removed or a moved object's old place (a "missing" report), either end of a
    move (a "moved" report). A real change counts as found when one report matches it. Reports
    of other kinds (people) are not change reports.
    """
    rs = [r for r in reports if r.get("kind") in CHANGE_KINDS]
    true = 0
    found: set[int] = set()
    for r in rs:
        hit = [i for i, c in enumerate(truth) if _report_matches(r, c, tolerance)]
        if hit:
            true += 1
            found.update(hit)
    n, m = len(rs), len(truth)
    return ChangeScores(
        n,
        true,
        n - true,
        m,
        len(found),
        true / n if n else math.nan,
        len(found) / m if m else math.nan,
    )
