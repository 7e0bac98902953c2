"""Map/object metrics, and detection mAP checked against pycocotools."""

from __future__ import annotations

import contextlib
import io
import math

import numpy as np
import pytest
from shapely.geometry import box

from augmap.errors import InputError
from augmap.eval.metrics import (
    TruthObject,
    average_precision,
    detection_map,
    evaluate_detector,
    evaluate_objects,
    map_iou,
    mask_iou,
    polygon_iou,
    position_error,
    rasterize_polygon,
    semantic_completeness,
)
from augmap.grid.spec import GridSpec
from augmap.semantic.detectors import Detection, GroundTruthDetector, RGBDFrame, mask_box

SPEC = GridSpec(0.1, 50, 40, (-1.0, -1.0, 0.0))


def test_mask_and_map_iou() -> None:
    a = np.zeros((4, 4), bool)
    b = np.zeros((4, 4), bool)
    a[:2] = True
    b[1:3] = True
    assert mask_iou(a, b) == pytest.approx(4 / 12)
    assert mask_iou(np.zeros(3, bool), np.zeros(3, bool)) == 1.0
    p = np.full((4, 4), -1, np.int8)
    r = np.full((4, 4), 0, np.int8)
    p[0, :] = 100
    r[0, :2] = 100
    r[3, :] = 100
    assert map_iou(p, r) == pytest.approx(2 / 8)
    assert map_iou(p, r, known_only=True) == pytest.approx(2 / 4)
    with pytest.raises(InputError, match="shapes differ"):
        map_iou(p, r[:2])


def test_polygon_iou_and_position_error() -> None:
    assert polygon_iou(box(0, 0, 1, 1), box(0.5, 0, 1.5, 1)) == pytest.approx(1 / 3)
    assert polygon_iou(box(0, 0, 1, 1), box(2, 2, 3, 3)) == 0.0
    assert position_error((0, 0), (3, 4)) == 5.0
    assert position_error(box(0, 0, 2, 2).centroid, (1, 1)) == 0.0


def test_rasterize_and_completeness() -> None:
    sq = box(0.0, 0.0, 1.0, 0.5)  # 10 x 5 cells exactly
    cells = rasterize_polygon(SPEC, sq)
    assert cells.sum() == 50
    ix, iy = SPEC.world_to_cell([[0.05, 0.05]])[0]
    assert cells[iy, ix]
    half = cells.copy()
    half[:, : ix + 5] = False
    assert semantic_completeness(SPEC, half, sq) == pytest.approx(0.5)
    with pytest.raises(InputError, match="no cell centre"):
        semantic_completeness(SPEC, half, box(10, 10, 11, 11))


class Obj:
    def __init__(self, oid: int, cls: str, poly) -> None:  # type: ignore[no-untyped-def]
        self.id, self.class_name, self.polygon = oid, cls, poly
        c = poly.centroid
        self.centroid = (c.x, c.y)


def test_object_precision_recall_and_errors() -> None:
    truth = [
        TruthObject("chair_1", "chair", box(0, 0, 0.5, 0.5)),
        TruthObject("chair_2", "chair", box(2, 0, 2.5, 0.5)),
        TruthObject("table_1", "table", box(0, 1, 1.2, 1.6)),
    ]
    fused = [
        Obj(1, "chair", box(0.03, 0, 0.53, 0.5)),  # good
        Obj(2, "table", box(2, 0, 2.5, 0.5)),  # right place, wrong class: a false positive
        Obj(3, "table", box(0, 1, 1.2, 1.5)),
    ]
    rep = evaluate_objects(fused, truth)
    assert rep.precision == pytest.approx(2 / 3)
    assert rep.recall == pytest.approx(2 / 3)
    assert rep.false_positives == [2] and rep.missed == ["chair_2"]
    by_id = {m.fused_id: m for m in rep.matches}
    assert by_id[1].position_error == pytest.approx(0.03)
    assert by_id[1].iou == pytest.approx(0.47 * 0.5 / (0.53 * 0.5))
    assert by_id[3].iou == pytest.approx(0.5 / 0.6)
    mask = rasterize_polygon(SPEC, box(0, 0, 0.3, 0.5))
    rep2 = evaluate_objects(
        fused, truth, SPEC, {"chair": mask, "table": np.zeros(SPEC.shape, bool)}
    )
    assert {m.fused_id: m.completeness for m in rep2.matches}[1] == pytest.approx(0.6)


def test_average_precision_hand_computed() -> None:
    # 3 ground truths; detections by score: TP, FP, TP
    # -> precision 1, 1/2, 2/3 at recall 1/3, 1/3, 2/3
    ap = average_precision([0.9, 0.8, 0.7], [True, False, True], 3)
    # interpolated precision is 1 up to recall 1/3, 2/3 up to recall 2/3, 0 beyond
    r = np.linspace(0, 1, 101)
    expect = np.where(r <= 1 / 3 + 1e-12, 1.0, np.where(r <= 2 / 3 + 1e-12, 2 / 3, 0.0)).mean()
    assert ap == pytest.approx(expect)
    assert math.isnan(average_precision([], [], 0))
    assert average_precision([], [], 2) == 0.0


# -- against pycocotools ---------------------------------------------------------------------


def random_dataset(seed: int, n_images: int = 6, shape: tuple[int, int] = (60, 80)):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    classes = ["chair", "table", "person"]
    gts, dets = [], []
    for _ in range(n_images):
        g, d = [], []
        for _ in range(int(rng.integers(1, 6))):
            m = np.zeros(shape, bool)
            y, x = int(rng.integers(0, shape[0] - 12)), int(rng.integers(0, shape[1] - 12))
            m[y : y + int(rng.integers(5, 12)), x : x + int(rng.integers(5, 12))] = True
            cls = classes[int(rng.integers(3))]
            g.append(Detection(m, cls, 1.0, mask_box(m)))
            if rng.random() < 0.8:  # detected, shifted a little, sometimes the wrong class
                dm = np.roll(m, (int(rng.integers(-3, 4)), int(rng.integers(-3, 4))), axis=(0, 1))
                dc = cls if rng.random() < 0.85 else classes[int(rng.integers(3))]
                d.append(Detection(dm, dc, float(rng.uniform(0.3, 1.0)), mask_box(dm)))
        for _ in range(int(rng.integers(0, 3))):  # false positives
            m = np.zeros(shape, bool)
            y, x = int(rng.integers(0, shape[0] - 10)), int(rng.integers(0, shape[1] - 10))
            m[y : y + 8, x : x + 8] = True
            d.append(
                Detection(
                    m, classes[int(rng.integers(3))], float(rng.uniform(0.0, 0.8)), mask_box(m)
                )
            )
        gts.append(g)
        dets.append(d)
    return dets, gts


def coco_map(dets, gts, iou_type: str) -> tuple[float, dict[str, float]]:  # type: ignore[no-untyped-def]
    from pycocotools import mask as mask_util
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    names = sorted({x.class_name for xs in gts + dets for x in xs})
    cat = {n: i + 1 for i, n in enumerate(names)}
    images, anns, results = [], [], []
    for img_id, (ds, gs) in enumerate(zip(dets, gts, strict=True), start=1):
        h, w = gs[0].mask.shape if gs else ds[0].mask.shape
        images.append({"id": img_id, "height": h, "width": w})
        for g in gs:
            rle = mask_util.encode(np.asfortranarray(g.mask.astype(np.uint8)))
            x0, y0, x1, y1 = g.box
            anns.append(
                {
                    "id": len(anns) + 1,
                    "image_id": img_id,
                    "category_id": cat[g.class_name],
                    "segmentation": rle,
                    "area": float(g.mask.sum()),
                    "bbox": [x0, y0, x1 - x0, y1 - y0],
                    "iscrowd": 0,
                }
            )
        for d in ds:
            rle = mask_util.encode(np.asfortranarray(d.mask.astype(np.uint8)))
            x0, y0, x1, y1 = d.box
            results.append(
                {
                    "image_id": img_id,
                    "category_id": cat[d.class_name],
                    "segmentation": rle,
                    "bbox": [x0, y0, x1 - x0, y1 - y0],
                    "score": d.score,
                }
            )
    gt = COCO()
    gt.dataset = {
        "images": images,
        "annotations": anns,
        "categories": [{"id": i, "name": n} for n, i in cat.items()],
    }
    with contextlib.redirect_stdout(io.StringIO()):
        gt.createIndex()
        dt = gt.loadRes(results)
        ev = COCOeval(gt, dt, iou_type)
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    per = {}
    for n, i in cat.items():
        p = ev.eval["precision"][0, :, ev.params.catIds.index(i), 0, 2]
        if (p > -1).any():
            per[n] = float(p[p > -1].mean())
    return float(ev.stats[1]), per


@pytest.mark.parametrize("iou_type", ["segm", "bbox"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_map_at_50_matches_pycocotools(seed: int, iou_type: str) -> None:
    dets, gts = random_dataset(seed)
    ours = detection_map(dets, gts, 0.5, iou_type)  # type: ignore[arg-type]
    ref, ref_per = coco_map(dets, gts, iou_type)
    assert 0.0 < ours.map < 1.0
    assert ours.map == pytest.approx(ref, abs=1e-9)
    assert ours.per_class == pytest.approx(ref_per, abs=1e-9)


def test_evaluate_detector_on_labelled_frames() -> None:
    rng = np.random.default_rng(4)
    frames = []
    for _ in range(8):
        inst = np.zeros((60, 80), np.int32)
        for i in range(1, 5):
            y, x = int(rng.integers(0, 45)), int(rng.integers(0, 65))
            inst[y : y + 12, x : x + 12] = i
        frames.append(
            RGBDFrame(instance=inst, classes={1: "chair", 2: "chair", 3: "table", 4: "person"})
        )
    perfect = evaluate_detector(GroundTruthDetector(min_pixels=1), frames)
    assert perfect.map == pytest.approx(1.0)
    noisy = evaluate_detector(
        GroundTruthDetector(miss_rate=0.3, false_positives=1.0, seed=2, min_pixels=1), frames
    )
    assert 0.3 < noisy.map < 0.95
    assert set(noisy.ground_truths) == {"chair", "table", "person"}


def test_detection_map_input_errors() -> None:
    with pytest.raises(InputError, match="images"):
        detection_map([[]], [[], []])
    with pytest.raises(InputError, match="iou_type"):
        detection_map([[]], [[]], iou_type="keypoints")  # type: ignore[arg-type]


def test_change_reports_precision_and_recall() -> None:
    from augmap.eval.metrics import TruthChange, change_scores

    truth = [
        TruthChange("added", "bag", 40.0, at=(4.0, 0.3)),
        TruthChange("moved", "chair", 30.0, at=(5.4, 1.6), origin=(4.4, 1.5)),
        TruthChange("removed", "bin", 60.0, origin=(0.3, 2.6)),
    ]
    reports = [
        {"kind": "person", "class": "person", "t": 5.0, "x": 1.0, "y": 1.0},  # not a change
        {"kind": "appeared", "class": "bag", "t": 41.0, "x": 4.2, "y": 0.4},  # true
        {"kind": "appeared", "class": "bag", "t": 39.0, "x": 4.0, "y": 0.3},  # before: false
        {"kind": "missing", "class": "chair", "t": 31.0, "x": 4.5, "y": 1.4},  # old place: true
        {"kind": "missing", "class": "wall", "t": 31.0, "x": 2.0, "y": 0.0},  # false
        {
            "kind": "moved",
            "class": "chair",
            "t": 33.0,
            "x": 9.0,
            "y": 9.0,
            "from_x": 4.4,
            "from_y": 1.5,
        },  # true by its origin
    ]
    s = change_scores(truth, reports)
    assert (s.reports, s.true_reports, s.false_reports) == (5, 3, 2)
    assert (s.changes, s.found) == (3, 2)
    assert s.precision == pytest.approx(0.6) and s.recall == pytest.approx(2 / 3)
    # no reports: precision undefined, recall 0
    s = change_scores(truth, [])
    assert math.isnan(s.precision) and s.recall == 0.0
