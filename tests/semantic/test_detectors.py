"""Detectors: the simulator's ground-truth detector with noise, and YOLO-seg ONNX decoding."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from augmap.errors import InputError
from augmap.eval.metrics import mask_iou
from augmap.semantic.detectors import (
    Detector,
    GroundTruthDetector,
    OnnxSegmentationDetector,
    RGBDFrame,
    box_iou,
    ground_truth_detections,
    letterbox,
    mask_box,
    nms,
)


def instance_frame(seed: int = 0, n: int = 6, shape: tuple[int, int] = (120, 160)) -> RGBDFrame:
    """Rectangles of random classes (ids 1..n) on a background, plus a 'wall' instance."""
    rng = np.random.default_rng(seed)
    inst = np.zeros(shape, dtype=np.int32)
    classes = {}
    names = ["chair", "table", "person"]
    for i in range(1, n + 1):
        y0, x0 = rng.integers(0, shape[0] - 30), rng.integers(0, shape[1] - 30)
        inst[y0 : y0 + int(rng.integers(12, 30)), x0 : x0 + int(rng.integers(12, 30))] = i
        classes[i] = names[i % 3]
    inst[:8, :] = 99
    classes[99] = "wall"
    return RGBDFrame(instance=inst, classes=classes)


def test_noise_free_ground_truth_reports_every_instance_exactly() -> None:
    fr = instance_frame()
    det = GroundTruthDetector(min_pixels=1, seed=1)
    assert isinstance(det, Detector)
    out = det.detect(fr)
    inst = fr.instance
    assert inst is not None
    ids = sorted(int(i) for i in np.unique(inst) if i > 0)
    assert sorted(d.instance_id for d in out) == ids
    for d in out:
        np.testing.assert_array_equal(d.mask, inst == d.instance_id)
        assert d.class_name == fr.classes[d.instance_id]
        assert d.box == mask_box(inst == d.instance_id)
        assert 0.7 <= d.score <= 1.0
    only = GroundTruthDetector(classes_of_interest=["chair"], min_pixels=1).detect(fr)
    assert {d.class_name for d in only} == {"chair"}


def test_same_seed_same_detections_other_seed_differs() -> None:
    frames = [instance_frame(s) for s in range(5)]

    def run(seed: int) -> list[tuple[int, str, float, int]]:
        det = GroundTruthDetector(
            miss_rate=0.3, mask_jitter=3, false_positives=1.0, confusion=0.2, seed=seed
        )
        return [
            (d.instance_id, d.class_name, round(d.score, 6), d.area)
            for fr in frames
            for d in det.detect(fr)
        ]

    assert run(7) == run(7)
    assert run(7) != run(8)


def test_miss_rate_false_positive_rate_and_confusion_have_their_rates() -> None:
    frames = [instance_frame(s) for s in range(60)]
    n_true = sum(len(ground_truth_detections(f, min_pixels=20)) for f in frames)
    det = GroundTruthDetector(miss_rate=0.3, seed=3)
    kept = sum(len(det.detect(f)) for f in frames)
    assert kept / n_true == pytest.approx(0.7, abs=0.07)
    fp = GroundTruthDetector(false_positives=2.0, classes_of_interest=["chair", "table"], seed=4)
    n_fp = sum(sum(1 for d in fp.detect(f) if d.instance_id == 0) for f in frames)
    assert n_fp / len(frames) == pytest.approx(2.0, abs=0.45)
    conf = GroundTruthDetector(confusion=1.0, seed=5)
    for f in frames[:5]:
        for d in conf.detect(f):
            assert d.class_name != f.classes[d.instance_id]
            assert d.score < 0.7


def test_mask_jitter_erodes_and_dilates_but_stays_on_the_object() -> None:
    fr = instance_frame(2)
    assert fr.instance is not None
    det = GroundTruthDetector(mask_jitter=2, seed=11, min_pixels=1)
    grew = shrank = 0
    for _ in range(5):
        for d in det.detect(fr):
            truth = fr.instance == d.instance_id
            grew += d.area > truth.sum()
            shrank += d.area < truth.sum()
            assert mask_iou(d.mask, truth) > 0.4
    assert grew > 0 and shrank > 0


def test_ground_truth_detector_needs_an_instance_image() -> None:
    with pytest.raises(InputError, match="instance image"):
        GroundTruthDetector().detect(RGBDFrame(depth=np.zeros((4, 4), np.float32)))
    with pytest.raises(InputError, match="2D integer"):
        GroundTruthDetector().detect(RGBDFrame(instance=np.zeros((4, 4), np.float32)))  # type: ignore[arg-type]
    with pytest.raises(InputError, match="miss_rate"):
        GroundTruthDetector(miss_rate=1.5)


def test_sparse_large_instance_ids() -> None:
    inst = np.zeros((20, 20), np.int32)
    inst[2:5, 2:5] = 1_000_000
    inst[10:15, 10:12] = 7
    out = ground_truth_detections(RGBDFrame(instance=inst, classes={1_000_000: "a", 7: "b"}))
    assert {(d.instance_id, d.area) for d in out} == {(1_000_000, 9), (7, 10)}


def test_box_iou_and_class_aware_nms() -> None:
    b = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [0, 0, 10, 10], [20, 20, 30, 30]], float)
    assert box_iou(b[:1], b[1:2])[0, 0] == pytest.approx(90 / 110)
    s = np.array([0.9, 0.8, 0.7, 0.6])
    assert nms(b, s, 0.5).tolist() == [0, 3]
    assert nms(b, s, 0.5, classes=[0, 0, 1, 0]).tolist() == [0, 2, 3]


def test_letterbox_gain_and_padding() -> None:
    img = np.zeros((32, 128, 3), np.uint8)
    out, gain, (px, py) = letterbox(img, (64, 64))
    assert out.shape == (64, 64, 3) and gain == 0.5 and (px, py) == (0.0, 24.0)
    assert out[23, 0, 0] == 114 and out[24, 10, 0] == 0 and out[40, 0, 0] == 114


# -- ONNX ------------------------------------------------------------------------------------


def build_model(
    path: Path, out0: np.ndarray, out1: np.ndarray, names: str | None, size: int = 64
) -> Path:
    """A YOLO-seg shaped ONNX graph whose outputs are known constants (plus 0 x the input)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    zero = helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0)
    mul = helper.make_node("Mul", ["m", "zero"], ["z"])
    add0 = helper.make_node("Add", ["c0", "z"], ["output0"])
    add1 = helper.make_node("Add", ["c1", "z"], ["output1"])
    graph = helper.make_graph(
        [zero, mul, add0, add1],
        "tiny-yolo-seg",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, size, size])],
        [
            helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(out0.shape)),
            helper.make_tensor_value_info("output1", TensorProto.FLOAT, list(out1.shape)),
        ],
        [
            numpy_helper.from_array(out0.astype(np.float32), "c0"),
            numpy_helper.from_array(out1.astype(np.float32), "c1"),
            numpy_helper.from_array(np.array(0.0, np.float32), "zero"),
        ],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    if names is not None:
        helper.set_model_props(model, {"names": names, "task": "segment"})
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def known_outputs() -> tuple[np.ndarray, np.ndarray]:
    """Five candidates on a 64 x 64 input, 2 classes (chair, person), 2 prototypes (16 x 16)."""
    cands = [
        # cx, cy, w, h, chair, person, coef0, coef1
        (20, 30, 16, 12, 0.9, 0.0, 1, 0),  # chair, mask = left-half prototype within the box
        (21, 30, 16, 12, 0.8, 0.0, 1, 0),  # duplicate: suppressed by NMS
        (20, 30, 16, 12, 0.0, 0.7, 0, 1),  # same box, other class: kept (class-aware NMS)
        (32, 40, 16, 8, 0.6, 0.0, 1, 0),  # straddles x = 32: only its left half is masked
        (50, 50, 6, 6, 0.1, 0.05, 0, 1),  # below the confidence threshold
    ]
    out0 = np.array(cands, np.float32).T[None]  # (1, 8, 5)
    protos = np.full((1, 2, 16, 16), 10.0, np.float32)
    protos[0, 0, :, 8:] = -10.0  # prototype 0: left half of the input only
    return out0, protos


def test_onnx_decoding_on_known_tensors(tmp_path: Path) -> None:
    out0, out1 = known_outputs()
    model = build_model(tmp_path / "tiny.onnx", out0, out1, "{0: 'chair', 1: 'person'}")
    det = OnnxSegmentationDetector(model)
    assert det.class_names == ["chair", "person"] and det.input_size == (64, 64)
    color = np.zeros((32, 64, 3), np.uint8)  # gain 1, 16 rows of padding above and below
    out = det.detect(RGBDFrame(color=color))
    got = [(d.class_name, round(d.score, 3), d.box) for d in out]
    assert got == [
        ("chair", 0.9, (12.0, 8.0, 28.0, 20.0)),
        ("person", 0.7, (12.0, 8.0, 28.0, 20.0)),
        ("chair", 0.6, (24.0, 20.0, 40.0, 28.0)),
    ]
    expect = np.zeros((32, 64), bool)
    expect[8:20, 12:28] = True
    np.testing.assert_array_equal(out[0].mask, expect)
    np.testing.assert_array_equal(out[1].mask, expect)
    half = np.zeros((32, 64), bool)
    half[20:28, 24:32] = True  # the box's part left of x = 32, where prototype 0 is on
    np.testing.assert_array_equal(out[2].mask, half)


def test_onnx_masks_and_boxes_are_scaled_back_through_the_letterbox(tmp_path: Path) -> None:
    out0, out1 = known_outputs()
    model = build_model(tmp_path / "tiny.onnx", out0, out1, None)
    det = OnnxSegmentationDetector(model, class_names=["chair", "person"])
    out = det.detect(RGBDFrame(color=np.zeros((64, 128, 3), np.uint8)))  # gain 0.5
    assert out[0].box == (24.0, 16.0, 56.0, 40.0)
    expect = np.zeros((64, 128), bool)
    expect[16:40, 24:56] = True
    assert mask_iou(out[0].mask, expect) > 0.95


def test_onnx_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="does not exist"):
        OnnxSegmentationDetector(tmp_path / "missing.onnx")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(InputError, match="cannot load the ONNX model: the file is damaged"):
        OnnxSegmentationDetector(bad)
    bad.write_bytes(b"")
    with pytest.raises(InputError, match=r"bad\.onnx: the ONNX model file is empty"):
        OnnxSegmentationDetector(bad)
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(40))
    with pytest.raises(InputError, match=r"bad\.onnx: this is a PNG image, not an ONNX model"):
        OnnxSegmentationDetector(bad)
    out0, out1 = known_outputs()
    nonames = build_model(tmp_path / "n.onnx", out0, out1, None)
    with pytest.raises(InputError, match="names"):
        OnnxSegmentationDetector(nonames)
    wrong = OnnxSegmentationDetector(nonames, class_names=["a", "b", "c"])
    with pytest.raises(InputError, match="output0 has 8 rows"):
        wrong.detect(RGBDFrame(color=np.zeros((64, 64, 3), np.uint8)))
    ok = OnnxSegmentationDetector(nonames, class_names=["a", "b"])
    with pytest.raises(InputError, match="colour image"):
        ok.detect(RGBDFrame(depth=np.zeros((4, 4), np.float32)))
