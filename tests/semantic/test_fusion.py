"""Multi-view semantic fusion on a ray-cast scene with known footprints."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import box

from augmap.errors import InputError
from augmap.eval.metrics import object_iou, position_error, semantic_completeness
from augmap.geometry import Pose2
from augmap.grid.spec import GridSpec
from augmap.semantic.detectors import Detection, GroundTruthDetector, RGBDFrame, mask_box
from augmap.semantic.fusion import FusionParams, SemanticFusion, action_for
from augmap.semantic.projection import project
from tests.semantic.scene import MOUNT, SMALL, Box, around, render

SPEC = GridSpec.covering((0.0, -3.0, 6.0, 3.0), 0.05)
CX, CY = 3.013, 0.021  # off the cell lattice on purpose


def seat_chair(iid: int, x: float, y: float, s: float = 0.45) -> list[Box]:
    """A chair: a solid seat block and a backrest along its +x edge."""
    return [
        Box(iid, "chair", (x - s / 2, y - s / 2, 0.0), (x + s / 2, y + s / 2, 0.45)),
        Box(iid, "chair", (x + s / 2 - 0.05, y - s / 2, 0.45), (x + s / 2, y + s / 2, 0.9)),
    ]


CHAIR = seat_chair(1, CX, CY)
TRUTH = box(CX - 0.225, CY - 0.225, CX + 0.225, CY + 0.225)
CLASSES = {1: "chair", 2: "chair", 3: "person", 4: "table"}


def fuse(
    scene: list[Box],
    poses: list[Pose2],
    fusion: SemanticFusion | None = None,
    detector: GroundTruthDetector | None = None,
) -> SemanticFusion:
    f = fusion or SemanticFusion(SPEC)
    det = detector or GroundTruthDetector(min_pixels=5)
    for p in poses:
        d, inst = render(scene, p)
        f.integrate(
            d, det.detect(RGBDFrame(depth=d, instance=inst, classes=CLASSES)), SMALL, p, MOUNT
        )
    return f


BACK = Pose2(CX + 1.6, CY, math.pi)  # behind the backrest: sees only its rear face
OBLIQUE = Pose2(CX + 1.2, CY + 1.2, -3 * math.pi / 4)
SIDE = Pose2(CX, CY + 1.6, -math.pi / 2)


def test_more_views_complete_the_footprint() -> None:
    one = fuse(CHAIR, [BACK])
    many = fuse(CHAIR, [BACK, OBLIQUE, SIDE])
    c1 = semantic_completeness(SPEC, one.class_mask("chair"), TRUTH)
    c3 = semantic_completeness(SPEC, many.class_mask("chair"), TRUTH)
    assert c1 < 0.3
    assert c3 > 0.9
    (obj,) = many.objects()
    assert obj.class_name == "chair" and obj.action == "occupy"
    # the footprint is fitted to the points, not the union of the 5 cm cells they touch
    assert object_iou(obj, TRUTH) > 0.85
    assert position_error(obj.centroid, (CX, CY)) < 0.03
    assert obj.views == obj.times_seen == 3 and obj.first_seen == 0.0 and obj.last_seen == 2.0
    assert obj.polygon.area == pytest.approx(obj.area)
    assert obj.area < obj.cells * SPEC.resolution**2
    assert obj.class_probabilities == {"chair": 1.0}
    assert 0.6 < obj.confidence <= 0.98
    (round_trip,) = fuse(CHAIR, around(CX, CY, 1.7, 8)).objects()
    assert object_iou(round_trip, TRUTH) > 0.95


def test_ids_stay_stable_while_views_accumulate_and_objects_stay_apart() -> None:
    scene = CHAIR + seat_chair(2, CX, CY + 1.2)
    f = SemanticFusion(SPEC)
    seen_ids = []
    for k, p in enumerate(around(CX, CY + 0.6, 2.2, 8)):
        fuse(scene, [p], f)
        seen_ids.append(sorted(o.id for o in f.objects()))
        if k >= 2:
            assert len(f.objects()) == 2
    first = {o.id: o for o in f.objects()}
    assert sorted(first) == [1, 2]
    assert seen_ids[-1] == [1, 2]
    by_pos = sorted(f.objects(), key=lambda o: o.centroid[1])
    assert position_error(by_pos[0].centroid, (CX, CY)) < 0.05
    assert position_error(by_pos[1].centroid, (CX, CY + 1.2)) < 0.05
    assert all(o.views >= 5 for o in by_pos)


def test_false_detections_fade_when_later_views_see_the_place_without_them() -> None:
    table = [Box(4, "table", (CX - 0.4, CY - 0.3, 0.0), (CX + 0.4, CY + 0.3, 0.75))]
    pose = Pose2(CX - 1.8, CY, 0.0)
    d, inst = render(table, pose)
    wrong = Detection(inst == 4, "chair", 0.6, mask_box(inst == 4))  # the table called a chair
    f = SemanticFusion(SPEC)
    f.integrate(d, [wrong], SMALL, pose, MOUNT)
    assert [o.class_name for o in f.objects()] == ["chair"]
    right = Detection(inst == 4, "table", 0.9, mask_box(inst == 4))
    for _ in range(4):
        f.integrate(d, [right], SMALL, pose, MOUNT)
    assert [o.class_name for o in f.objects()] == ["table"]
    # views with no detection: the table surface is seen unlabelled and its evidence fades,
    # slowly enough that a few missed detections do not delete a confirmed object
    for _ in range(2):
        f.integrate(d, [], SMALL, pose, MOUNT)
    assert [o.class_name for o in f.objects()] == ["table"]
    for _ in range(10):
        f.integrate(d, [], SMALL, pose, MOUNT)
    assert f.objects() == []
    # the surface itself stays as obstacle evidence
    ix, iy = SPEC.world_to_cell([[CX - 0.39, CY]])[0]
    assert f.obstacle_int8()[iy, ix] > 50


def test_an_object_that_left_fades_once_the_floor_is_seen_there() -> None:
    pose = Pose2(CX - 1.8, CY, 0.0)
    f = fuse(CHAIR, [pose, pose])
    assert len(f.objects()) == 1
    fuse([], [pose] * 4, f)  # the chair was taken away: floor visible where it stood
    assert f.objects() == []
    assert not f.class_mask("chair").any()


def test_noisy_detector_still_gives_one_chair() -> None:
    noisy = GroundTruthDetector(
        miss_rate=0.2,
        mask_jitter=2,
        false_positives=0.5,
        min_pixels=5,
        seed=3,
        vocabulary=["chair", "table"],
    )
    f = fuse(CHAIR, around(CX, CY, 1.7, 10), detector=noisy)
    chairs = [o for o in f.objects() if o.class_name == "chair"]
    assert len(chairs) == 1
    assert object_iou(chairs[0], TRUTH) > 0.5
    assert position_error(chairs[0].centroid, (CX, CY)) < 0.05


def test_people_are_dynamic_and_stay_out_of_the_footprints() -> None:
    person = [Box(3, "person", (CX - 0.2, CY + 1.0, 0.0), (CX + 0.2, CY + 1.3, 1.7))]
    f = fuse(CHAIR + person, [Pose2(CX - 2.0, CY + 0.5, 0.0)] * 2)
    acts = {o.class_name: o.action for o in f.objects()}
    assert acts == {"chair": "occupy", "person": "dynamic"}
    fps = f.footprints()
    assert [fp.class_name for fp in fps] == ["chair"]
    dyn = f.dynamic_mask()
    pid = next(o.id for o in f.objects() if o.action == "dynamic")
    np.testing.assert_array_equal(dyn, f.object_mask(pid))
    (px, py), (cx, cy) = SPEC.world_to_cell([[CX - 0.19, CY + 1.15], [CX, CY]])
    assert dyn[py, px] and not dyn[cy, cx]  # the person's seen face, not the chair
    assert action_for("door") == "free" and action_for("sofa") == "occupy"
    assert action_for("chair", {"chair": "ignore"}) == "ignore"


def test_footprints_are_merge_object_footprints() -> None:
    from augmap.merge.objects import ObjectAction, ObjectFootprint

    f = fuse(CHAIR, [OBLIQUE, SIDE])
    (fp,) = f.footprints()
    assert isinstance(fp, ObjectFootprint)
    assert fp.class_name == "chair" and fp.action is ObjectAction.OCCUPY and len(fp.polygon) >= 4


def test_numpy_point_path_equals_the_fused_kernel() -> None:
    det = GroundTruthDetector(min_pixels=5)
    a, b = SemanticFusion(SPEC), SemanticFusion(SPEC)
    for p in [BACK, OBLIQUE, SIDE]:
        d, inst = render(CHAIR, p)
        dets = det.detect(RGBDFrame(depth=d, instance=inst, classes=CLASSES))
        a.integrate(d, dets, SMALL, p, MOUNT)
        pts = project(d, SMALL, p, MOUNT)
        b.integrate_points(pts, dets, SMALL.shape, float(b.frames))
    assert a.frames == b.frames == 3
    np.testing.assert_array_equal(a.hits, b.hits)
    np.testing.assert_allclose(a.obstacle, b.obstacle, atol=1e-6)
    np.testing.assert_array_equal(a.ids, b.ids)
    assert [(o.id, o.cells, o.views, o.polygon.wkt) for o in a.objects()] == [
        (o.id, o.cells, o.views, o.polygon.wkt) for o in b.objects()
    ]


def test_angle_model_fuses_with_a_larger_position_error() -> None:
    views = around(CX, CY, 1.7, 8)
    exact = fuse(CHAIR, views)
    angle = fuse(CHAIR, views, SemanticFusion(SPEC, FusionParams(model="angle")))
    (oe,) = exact.objects()
    assert len(angle.objects()) >= 1
    oa = max(angle.objects(), key=lambda o: o.cells)
    assert object_iou(oe, TRUTH) > object_iou(oa, TRUTH)


def test_grow_keeps_ids_and_world_geometry() -> None:
    f = fuse(CHAIR, [OBLIQUE, SIDE])
    (before,) = f.objects()
    spec2, off = SPEC.grow((-2.0, -4.0, 6.0, 3.0))
    f.grow_to(spec2, off)
    (after,) = f.objects()
    assert after.id == before.id
    assert after.polygon.symmetric_difference(before.polygon).area < 1e-9
    fuse(CHAIR, [BACK], f)
    assert [o.id for o in f.objects()] == [before.id]


def test_geojson_is_a_feature_collection_of_the_objects() -> None:
    from augmap.semantic.export import objects_to_geojson

    f = fuse(CHAIR, [OBLIQUE, SIDE])
    doc = objects_to_geojson(f.objects(), f.spec)
    assert doc["type"] == "FeatureCollection" and doc["spec"]["resolution"] == 0.05
    (feat,) = doc["features"]
    assert feat["geometry"]["type"] == "Polygon"
    assert feat["properties"]["class"] == "chair" and feat["properties"]["views"] == 2


def test_bad_parameters_and_inputs() -> None:
    with pytest.raises(InputError, match="p_hit"):
        FusionParams(p_hit=1.2)
    with pytest.raises(InputError, match=r"p_hit > 0\.5"):
        FusionParams(p_hit=0.4)
    with pytest.raises(InputError, match=r"action of class .chair. must be one of"):
        SemanticFusion(SPEC, actions={"chair": "explode"})
    f = SemanticFusion(SPEC)
    d = np.full(SMALL.shape, 2.0, np.float32)
    bad = Detection(np.ones((3, 3), bool), "chair", 0.9, (0, 0, 3, 3))
    with pytest.raises(InputError, match="mask shape"):
        f.integrate(d, [bad], SMALL, Pose2(), MOUNT)
    with pytest.raises(InputError, match="depth image shape"):
        f.integrate(d[:5], [], SMALL, Pose2(), MOUNT)
    with pytest.raises(InputError, match="unknown class"):
        f.probability("sofa")


def test_integrate_rgbd_equals_align_then_integrate() -> None:
    """The one-call path (buffers kept between frames) gives the same map, frame after frame,
    and leaves its count scratch planes zero."""
    from augmap.geometry import pose3_matrix
    from augmap.semantic.camera import Intrinsics, align_depth_to_color

    kd = Intrinsics(150.0, 150.0, 80.0, 60.0, 160, 120)
    c_from_d = pose3_matrix((-0.03, 0.001, 0.0), (0.002, -0.001, 0.001, 1.0))
    det = GroundTruthDetector(min_pixels=5)
    scene = [*CHAIR, *seat_chair(2, CX - 1.0, CY + 0.8)]
    a, b = SemanticFusion(SPEC), SemanticFusion(SPEC)
    for p in [BACK, OBLIQUE, SIDE, BACK]:
        d, _ = render(scene, p, kd)
        _, inst = render(scene, p)
        dets = det.detect(RGBDFrame(instance=inst, classes=CLASSES))
        ua = a.integrate(align_depth_to_color(d, kd, SMALL, c_from_d), dets, SMALL, p, MOUNT)
        ub = b.integrate_rgbd(d, dets, kd, SMALL, p, MOUNT, c_from_d)
        assert ua == ub
        assert b._scratch is not None and not any(s.any() for s in b._scratch)
    for name in ("obstacle", "hits", "labels", "ids"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    oa, ob = a.objects(include_small=True), b.objects(include_small=True)
    assert len(oa) >= 2
    assert [(o.id, o.class_name, o.centroid, o.cells, o.views, o.polygon.wkt) for o in oa] == [
        (o.id, o.class_name, o.centroid, o.cells, o.views, o.polygon.wkt) for o in ob
    ]


def test_a_lamp_on_a_night_stand_is_two_overlapping_objects() -> None:
    """Objects may overlap: the lamp's points stand on the stand's top, and neither object takes
    the other's cells (one class per cell would have split them)."""
    stand = Box(5, "night_stand", (CX - 0.25, CY - 0.25, 0.0), (CX + 0.25, CY + 0.25, 0.55))
    lamp = Box(6, "lamp", (CX - 0.08, CY - 0.08, 0.55), (CX + 0.08, CY + 0.08, 0.95))
    classes = {5: "night_stand", 6: "lamp"}
    f = SemanticFusion(SPEC)
    det = GroundTruthDetector(min_pixels=5)
    for p in around(CX, CY, 1.6, 8):
        d, inst = render([stand, lamp], p)
        f.integrate(
            d, det.detect(RGBDFrame(depth=d, instance=inst, classes=classes)), SMALL, p, MOUNT
        )
    objs = {o.class_name: o for o in f.objects()}
    assert sorted(objs) == ["lamp", "night_stand"]
    s, lp = objs["night_stand"], objs["lamp"]
    assert object_iou(s, stand.footprint) > 0.9
    assert object_iou(lp, lamp.footprint) > 0.85
    assert lp.polygon.intersection(s.polygon).area > 0.9 * lp.area  # the lamp is on the stand
    # the class map is a rendering: the lamp drawn over the stand where it stands
    ix, iy = SPEC.world_to_cell([[CX, CY]])[0]
    assert f.class_mask("lamp")[iy, ix] and f.class_mask("night_stand")[iy, ix]


def test_touching_chairs_stay_apart_with_stable_ids() -> None:
    """Three chairs in a row with no gap between them: three objects, each keeping its id while
    the views go round (Hungarian association on each chair's visible part)."""
    scene = [
        Box(
            i + 1,
            "chair",
            (CX - 0.225 + 0.45 * i, CY - 0.225, 0.0),
            (CX + 0.225 + 0.45 * i, CY + 0.225, 0.9),
        )
        for i in range(3)
    ]
    classes = {1: "chair", 2: "chair", 3: "chair"}
    f = SemanticFusion(SPEC)
    det = GroundTruthDetector(min_pixels=5)
    ids = []
    for p in around(CX + 0.45, CY, 2.0, 10):
        d, inst = render(scene, p)
        f.integrate(
            d, det.detect(RGBDFrame(depth=d, instance=inst, classes=classes)), SMALL, p, MOUNT
        )
        ids.append(sorted(o.id for o in f.objects()))
    objs = sorted(f.objects(), key=lambda o: o.centroid[0])
    assert len(objs) == 3
    for o, b in zip(objs, scene, strict=True):
        assert object_iou(o, b.footprint) > 0.8
    assert ids[-1] == ids[-5]  # no id churn once all three are seen
    assert all(o.views >= 5 for o in objs)
