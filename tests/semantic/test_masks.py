"""Masks as input: instance PNGs and COCO JSON on real 7-Scenes frames, one object per instance.

The masks are derived from the frames' own depth by :mod:`tests.semantic.kitchen_masks`
(public data only): the kitchen table's top cut into two touching "table" halves, and the
cabinets behind. Fusion must give exactly one object per instance, keep the two touching
halves apart, count each instance's frames, and fit footprints to the derived ones.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from augmap.cli import app
from augmap.errors import InputError
from augmap.eval.metrics import polygon_iou
from augmap.semantic.detectors import GroundTruthDetector
from augmap.semantic.frames import project_folder
from augmap.semantic.masks import (
    CocoMasks,
    InstanceMaskFolder,
    decode_segmentation,
    open_masks,
    parse_instance_classes,
    rle_string_counts,
)
from tests.semantic.kitchen_masks import KitchenMasks, derive

EVERY, N = 4, 25
SHAPES = {"cabinet": "cells"}  # the wall cabinets are L-shaped: their cells, not a hull


@pytest.fixture(scope="module")
def scene(dataset: Callable[..., Path]) -> Path:
    return dataset("rgbd", "7scenes-redkitchen")


@pytest.fixture(scope="module")
def kitchen(scene: Path, tmp_path_factory: pytest.TempPathFactory) -> KitchenMasks:
    return derive(scene, tmp_path_factory.mktemp("masks"), every=EVERY, max_frames=N)


def _fuse(scene: Path, km: KitchenMasks, masks: Any, detector: Any = None) -> Any:
    return project_folder(
        scene / "frames",
        every=EVERY,
        max_frames=N,
        masks=masks,
        detector=detector,
        map_from_world=km.map_from_world,
        shapes=SHAPES,
    ).fusion


@pytest.fixture(scope="module")
def fused_png(scene: Path, kitchen: KitchenMasks) -> Any:
    return _fuse(scene, kitchen, InstanceMaskFolder(kitchen.folder))


def _match(km: KitchenMasks, objs: list[Any]) -> dict[int, Any]:
    """Derived instance id -> the fused object of its class overlapping it most."""
    out = {}
    for inst in km.instances.values():
        cands = [o for o in objs if o.class_name == inst.class_name]
        out[inst.id] = max(cands, key=lambda o: polygon_iou(o.polygon, inst.polygon))
    return out


def test_one_object_per_instance_and_touching_halves_stay_two(
    kitchen: KitchenMasks, fused_png: Any
) -> None:
    objs = fused_png.objects()
    assert len(kitchen.instances) >= 3
    assert sorted(o.class_name for o in objs) == sorted(
        i.class_name for i in kitchen.instances.values()
    )
    m = _match(kitchen, objs)
    assert len({o.id for o in m.values()}) == len(kitchen.instances)  # no instance shares one
    for iid, o in m.items():
        inst = kitchen.instances[iid]
        # every frame that shows the instance was associated with its one object
        assert o.views == len(inst.pixels), (iid, o.views, len(inst.pixels))
        assert o.first_seen == float(EVERY * kitchen.frames.index(min(inst.pixels)))
        assert o.class_probabilities == {inst.class_name: 1.0}
        assert polygon_iou(o.polygon, inst.polygon) > 0.7, iid
        assert o.polygon.centroid.distance(inst.polygon.centroid) < 0.06, iid
    a, b = m[1], m[2]
    assert a.polygon.intersection(b.polygon).area < 0.05 * min(a.area, b.area)


def test_coco_rle_and_polygons_give_the_same_objects(
    scene: Path, kitchen: KitchenMasks, fused_png: Any, tmp_path: Path
) -> None:
    """The same masks written as COCO (RLE for even frames, polygons for odd ones)."""
    from pycocotools import mask as cocomask

    classes = json.loads((kitchen.folder / "classes.json").read_text())
    cats = sorted(set(classes.values()))
    images, anns = [], []
    for k, name in enumerate(kitchen.frames):
        inst = cv2.imread(str(kitchen.folder / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        images.append(
            {"id": k + 1, "file_name": f"frames/{name}.color.jpg", "width": 640, "height": 480}
        )
        for iid in sorted(set(np.unique(inst).tolist()) - {0}):
            m = (inst == iid).astype(np.uint8)
            if k % 2 == 0:
                rle = cocomask.encode(np.asfortranarray(m))
                seg: Any = {"size": rle["size"], "counts": rle["counts"].decode("ascii")}
            else:
                cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
                seg = [c.reshape(-1).astype(float).tolist() for c in cs if len(c) >= 3]
            anns.append(
                {
                    "id": len(anns) + 1,
                    "image_id": k + 1,
                    "segmentation": seg,
                    "category_id": cats.index(classes[str(iid)]) + 1,
                    "score": 0.9,
                    "iscrowd": 0,
                }
            )
    coco = tmp_path / "masks.json"
    coco.write_text(
        json.dumps(
            {
                "images": images,
                "annotations": anns,
                "categories": [{"id": i + 1, "name": c} for i, c in enumerate(cats)],
            }
        )
    )
    src = open_masks(coco)
    assert isinstance(src, CocoMasks) and src.frames() == sorted(kitchen.frames)
    objs = _fuse(scene, kitchen, src).objects()
    ref = fused_png.objects()
    assert sorted(o.class_name for o in objs) == sorted(o.class_name for o in ref)
    for a, b in zip(_match(kitchen, objs).values(), _match(kitchen, ref).values(), strict=True):
        assert polygon_iou(a.polygon, b.polygon) > 0.9
        assert abs(a.views - b.views) <= 1  # a polygon may lose a sliver of a small mask
        assert a.class_probabilities == b.class_probabilities


def test_ground_truth_detector_works_through_the_folder_loader(
    scene: Path, kitchen: KitchenMasks, fused_png: Any
) -> None:
    det = GroundTruthDetector(miss_rate=0.1, mask_jitter=1, seed=4)
    objs = _fuse(scene, kitchen, InstanceMaskFolder(kitchen.folder), det).objects()
    m = _match(kitchen, objs)
    assert len({o.id for o in m.values()}) == len(kitchen.instances)
    for iid, o in m.items():
        assert polygon_iou(o.polygon, kitchen.instances[iid].polygon) > 0.6
        assert o.views <= len(kitchen.instances[iid].pixels)  # misses drop some frames


def test_cli_projects_a_masks_folder_and_merge_reads_its_objects(
    scene: Path, kitchen: KitchenMasks, tmp_path: Path
) -> None:
    tf = tmp_path / "map_from_world.txt"
    np.savetxt(tf, kitchen.map_from_world)
    out = tmp_path / "sem"
    args = [
        "semantic",
        "project",
        "--frames",
        str(scene / "frames"),
        "--masks",
        str(kitchen.folder),
        "--every",
        str(EVERY),
        "--max-frames",
        str(N),
        "--transform",
        str(tf),
        "--shape",
        "cabinet=cells",
        "--fusion",
        "min_views=2",
        "--out",
        str(out),
    ]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    stats = json.loads((out / "stats.json").read_text())
    assert stats["frames_with_masks"] == N and stats["objects"] == len(kitchen.instances)
    feats = json.loads((out / "objects.geojson").read_text())["features"]
    assert sorted(f["properties"]["class"] for f in feats) == sorted(
        i.class_name for i in kitchen.instances.values()
    )
    assert all(f["properties"]["times_seen"] >= 2 for f in feats)
    res = CliRunner().invoke(
        app,
        [
            "merge",
            "--robot",
            str(out / "semantic.yaml"),
            "--objects",
            str(out / "objects.geojson"),
            "--out",
            str(tmp_path / "merged"),
        ],
    )
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "merged" / "stats.json").read_text())["objects"] == len(feats)


# -- bad input: clear errors naming the file and the field ------------------------------------


def test_bad_mask_files_name_the_file_and_field(tmp_path: Path) -> None:
    d = tmp_path / "m"
    d.mkdir()
    with pytest.raises(InputError, match="no instance PNGs"):
        InstanceMaskFolder(d)
    cv2.imwrite(str(d / "frame-000000.png"), np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(InputError, match="no classes for frame-000000"):
        InstanceMaskFolder(d).for_frame("frame-000000", (4, 4))
    (d / "classes.json").write_text('{"1": "chair"}')
    with pytest.raises(InputError, match=r"frame-000000\.png: an instance image must be single"):
        InstanceMaskFolder(d).for_frame("frame-000000", (4, 4))
    cv2.imwrite(str(d / "frame-000000.png"), np.ones((4, 5), np.uint16))
    with pytest.raises(InputError, match=r"is 5x4, the frame 4x4"):
        InstanceMaskFolder(d).for_frame("frame-000000", (4, 4))
    (d / "frame-000000.png").write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00")
    with pytest.raises(InputError, match="cannot read the instance image"):
        InstanceMaskFolder(d).for_frame("frame-000000", (4, 4))
    (d / "classes.json").write_text('{"x": "chair"}')
    with pytest.raises(InputError, match=r"classes\.json: \['x'\]: instance id must be"):
        InstanceMaskFolder(d)
    (d / "classes.json").write_text('{"1": {"class": "chair", "score": 3}}')
    with pytest.raises(InputError, match=r"score must be in \[0, 1\]"):
        InstanceMaskFolder(d)
    coco = tmp_path / "c.json"
    coco.write_text(json.dumps([{"image_id": 1}]))
    with pytest.raises(InputError, match="a list of results has no 'images'"):
        CocoMasks(coco)
    doc = {
        "images": [{"id": 1, "file_name": "frame-000000.color.jpg", "width": 4, "height": 4}],
        "categories": [{"id": 1, "name": "chair"}],
        "annotations": [{"image_id": 1, "category_id": 2, "segmentation": []}],
    }
    coco.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"annotations\[0\]\.category_id 2 is not in"):
        CocoMasks(coco)
    doc["annotations"] = [
        {"image_id": 1, "category_id": 1, "segmentation": {"size": [4, 4], "counts": "~~~~"}}
    ]
    coco.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"annotations\[0\]\.segmentation\.counts"):
        CocoMasks(coco).for_frame("frame-000000", (4, 4))
    with pytest.raises(InputError, match="masks must be a folder of instance PNGs or a COCO"):
        open_masks(d / "frame-000000.png")


def test_rle_decoder_agrees_with_pycocotools() -> None:
    from pycocotools import mask as cocomask

    rng = np.random.default_rng(2)
    for _ in range(20):
        h, w = rng.integers(1, 40, 2)
        m = rng.random((h, w)) < rng.random()
        rle = cocomask.encode(np.asfortranarray(m.astype(np.uint8)))
        seg = {"size": [int(h), int(w)], "counts": rle["counts"].decode("ascii")}
        np.testing.assert_array_equal(decode_segmentation(seg, int(h), int(w), "t"), m)


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=40))
def test_fuzz_rle_strings_give_runs_or_input_error(s: str) -> None:
    try:
        runs = rle_string_counts(s)
    except InputError:
        return
    assert all(r >= 0 for r in runs)
    with contextlib.suppress(InputError):
        decode_segmentation({"size": [3, 4], "counts": s}, 3, 4, "t")


@settings(max_examples=200, deadline=None)
@given(
    st.recursive(
        st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
        lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=4), c, max_size=4),
        max_leaves=12,
    )
)
def test_fuzz_classes_and_segmentations_raise_only_input_error(doc: Any) -> None:
    for f in (
        lambda: parse_instance_classes(doc, "c.json"),
        lambda: decode_segmentation(doc, 5, 6, "a"),
    ):
        with contextlib.suppress(InputError):
            f()


@settings(max_examples=100, deadline=None)
@given(
    st.recursive(
        st.none() | st.booleans() | st.integers(-3, 70000) | st.text(max_size=8),
        lambda c: (
            st.lists(c, max_size=4)
            | st.dictionaries(
                st.sampled_from(
                    [
                        "images",
                        "annotations",
                        "categories",
                        "id",
                        "file_name",
                        "width",
                        "height",
                        "image_id",
                        "category_id",
                        "segmentation",
                        "name",
                        "score",
                        "size",
                        "counts",
                    ]
                ),
                c,
                max_size=5,
            )
        ),
        max_leaves=20,
    )
)
def test_fuzz_coco_files_raise_only_input_error(tmp_path_factory: Any, doc: Any) -> None:
    p = tmp_path_factory.mktemp("coco") / "c.json"
    p.write_text(json.dumps(doc))
    with contextlib.suppress(InputError):
        src = CocoMasks(p)
        for name in src.frames():
            with contextlib.suppress(InputError):
                src.for_frame(name, (4, 4))


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=200) | st.text(max_size=200).map(str.encode))
def test_fuzz_instance_pngs_and_trajectories_raise_only_input_error(
    tmp_path_factory: Any, data: bytes
) -> None:
    from augmap.semantic.frames import read_trajectory
    from augmap.semantic.masks import read_instance_png

    d = tmp_path_factory.mktemp("f")
    for name, f in (("a.png", read_instance_png), ("t.txt", read_trajectory)):
        (d / name).write_bytes(data)
        with contextlib.suppress(InputError):
            f(d / name)
