"""Object detectors over RGB-D frames: instance masks, class names, scores and boxes.

A :class:`Detector` turns an :class:`RGBDFrame` into a list of :class:`Detection` values. Two
ship here:

- :class:`GroundTruthDetector` reads the simulator's instance image (int32 (H, W), 0 =
  background, plus ``classes: {instance id: class name}``) and degrades it with seeded noise:
  missed objects, eroded/dilated masks, false positives and class confusion, so fusion and the
  metrics see realistic detections with a known truth.
- :class:`OnnxSegmentationDetector` runs a user-supplied YOLO-seg ONNX model (the ultralytics
  export layout) with onnxruntime: letterbox, confidence filter, class-aware NMS, mask decoding
  from prototypes. Nothing is downloaded; a missing model is an :class:`InputError`.

Boxes are (x0, y0, x1, y1) pixel coordinates of the mask's extent (x1, y1 exclusive) in the
colour image; masks are (H, W) bool in the colour image.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from augmap.errors import InputError, NotAvailableError
from augmap.typing import BoolArray

Box = tuple[float, float, float, float]


@dataclass(frozen=True)
class RGBDFrame:
    """One camera frame.

    Attributes:
        color: (H, W, 3) uint8 RGB, or None (the simulator may give none).
        depth: (H, W) float32 metres aligned to colour, 0/NaN invalid, or None.
        instance: (H, W) int32 instance ids (0 = background), from the simulator, or None.
        classes: instance id -> class name for ``instance``.
        stamp: time (s).
    """

    color: npt.NDArray[np.uint8] | None = None
    depth: npt.NDArray[np.float32] | None = None
    instance: npt.NDArray[np.int32] | None = None
    classes: Mapping[int, str] = field(default_factory=dict)
    stamp: float = 0.0

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) of the frame's images."""
        for a in (self.instance, self.depth, self.color):
            if a is not None:
                return (int(a.shape[0]), int(a.shape[1]))
        raise InputError("frame has no image (color, depth and instance are all None)")


@dataclass(frozen=True, eq=False)
class Detection:
    """One detected object instance.

    Attributes:
        mask: (H, W) bool pixels of the instance.
        class_name: its class.
        score: confidence in [0, 1].
        box: (x0, y0, x1, y1) pixels, x1/y1 exclusive.
        instance_id: the simulator instance it came from (0 for false positives / real detectors).
    """

    mask: BoolArray
    class_name: str
    score: float
    box: Box
    instance_id: int = 0

    @property
    def area(self) -> int:
        """Pixels in the mask."""
        return int(np.count_nonzero(self.mask))


@runtime_checkable
class Detector(Protocol):
    """Anything that turns a frame into detections."""

    def detect(self, frame: RGBDFrame) -> list[Detection]:
        """The detections in ``frame`` (masks on its image grid), best first or in any order."""
        ...


def mask_box(mask: npt.ArrayLike) -> Box:
    """(x0, y0, x1, y1) of a mask's true pixels (x1, y1 exclusive); zeros when empty."""
    m = np.asarray(mask, dtype=bool)
    rows = np.flatnonzero(m.any(axis=1))
    cols = np.flatnonzero(m.any(axis=0))
    if rows.size == 0:
        return (0.0, 0.0, 0.0, 0.0)
    return (float(cols[0]), float(rows[0]), float(cols[-1] + 1), float(rows[-1] + 1))


def _check_instance(frame: RGBDFrame) -> npt.NDArray[np.int32]:
    if frame.instance is None:
        raise InputError("this detector needs the frame's instance image (frame.instance is None)")
    inst = np.asarray(frame.instance)
    if inst.ndim != 2 or not np.issubdtype(inst.dtype, np.integer):
        raise InputError(
            f"instance image must be a 2D integer array, got {inst.dtype} {inst.shape}"
        )
    return inst.astype(np.int32, copy=False)


def _instance_slices(inst: npt.NDArray[np.int32]) -> dict[int, tuple[slice, slice]]:
    """Bounding slices of each positive instance id (without one full-image pass per id)."""
    ids = np.unique(inst)
    ids = ids[ids > 0]
    if ids.size == 0:
        return {}
    from scipy import ndimage

    if ids[-1] <= 4 * max(int(ids.size), 1024):
        sl = ndimage.find_objects(inst)
        return {int(i): sl[i - 1] for i in ids if sl[i - 1] is not None}  # type: ignore[misc]
    # sparse large ids: relabel densely first
    dense = np.searchsorted(ids, inst)
    dense = np.where(inst > 0, dense + 1, 0)
    sl = ndimage.find_objects(dense)
    return {int(ids[k]): sl[k] for k in range(ids.size) if sl[k] is not None}  # type: ignore[misc]


def ground_truth_detections(
    frame: RGBDFrame, classes_of_interest: Iterable[str] | None = None, min_pixels: int = 1
) -> list[Detection]:
    """The frame's true instances as detections (score 1): the reference for detection metrics."""
    inst = _check_instance(frame)
    keep = None if classes_of_interest is None else set(classes_of_interest)
    out: list[Detection] = []
    for iid, (sy, sx) in _instance_slices(inst).items():
        name = frame.classes.get(iid)
        if name is None or (keep is not None and name not in keep):
            continue
        mask = np.zeros(inst.shape, dtype=bool)
        mask[sy, sx] = inst[sy, sx] == iid
        if np.count_nonzero(mask[sy, sx]) < min_pixels:
            continue
        out.append(Detection(mask, name, 1.0, mask_box(mask), iid))
    return out


class GroundTruthDetector:
    """Detections from the simulator's instance image, with seeded noise.

    Args:
        miss_rate: probability an instance is not reported.
        mask_jitter: masks are eroded or dilated by a random radius in [-mask_jitter,
            mask_jitter] pixels (negative erodes), with an elliptical cv2 kernel.
        false_positives: mean number of spurious detections per frame (Poisson); each is an
            ellipse of a random known class at a random place, scored lower than true ones.
        confusion: probability a reported instance gets another class of ``vocabulary``.
        score_range: scores of true detections are uniform in this range; false positives and
            confused ones get ``fp_score_range``.
        classes_of_interest: report only these classes (e.g. drop "wall", "floor").
        vocabulary: class names used for confusion and false positives; defaults to the classes
            seen so far.
        min_pixels: instances with fewer visible pixels (after jitter) are not reported.
        seed: random seed; the same seed and frames give the same detections.
    """

    def __init__(
        self,
        miss_rate: float = 0.0,
        mask_jitter: int = 0,
        false_positives: float = 0.0,
        confusion: float = 0.0,
        score_range: tuple[float, float] = (0.7, 1.0),
        fp_score_range: tuple[float, float] = (0.3, 0.7),
        classes_of_interest: Iterable[str] | None = None,
        vocabulary: Sequence[str] | None = None,
        min_pixels: int = 20,
        seed: int = 0,
    ) -> None:
        for name, v in (("miss_rate", miss_rate), ("confusion", confusion)):
            if not 0.0 <= v <= 1.0:
                raise InputError(f"{name} must be in [0, 1], got {v!r}")
        if false_positives < 0:
            raise InputError(f"false_positives must be >= 0, got {false_positives!r}")
        if mask_jitter < 0:
            raise InputError(f"mask_jitter must be >= 0, got {mask_jitter!r}")
        self.miss_rate = float(miss_rate)
        self.mask_jitter = int(mask_jitter)
        self.false_positives = float(false_positives)
        self.confusion = float(confusion)
        self.score_range = score_range
        self.fp_score_range = fp_score_range
        self.classes_of_interest = None if classes_of_interest is None else set(classes_of_interest)
        self.vocabulary: list[str] = list(vocabulary) if vocabulary else []
        self.min_pixels = int(min_pixels)
        self.rng = np.random.default_rng(seed)

    def _jitter(self, mask: BoolArray, sl: tuple[slice, slice]) -> BoolArray:
        import cv2

        r = int(self.rng.integers(-self.mask_jitter, self.mask_jitter + 1))
        if r == 0:
            return mask
        h, w = mask.shape
        y0 = max(0, sl[0].start - abs(r) - 1)
        y1 = min(h, sl[0].stop + abs(r) + 1)
        x0 = max(0, sl[1].start - abs(r) - 1)
        x1 = min(w, sl[1].stop + abs(r) + 1)
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(r) + 1, 2 * abs(r) + 1))
        sub = mask[y0:y1, x0:x1].astype(np.uint8)
        res = cv2.dilate(sub, k) if r > 0 else cv2.erode(sub, k, borderValue=0)
        out = np.zeros_like(mask)
        out[y0:y1, x0:x1] = np.asarray(res).astype(bool)
        return out

    def detect(self, frame: RGBDFrame) -> list[Detection]:
        """Detections from the frame's instance labels, with the configured noise."""
        inst = _check_instance(frame)
        h, w = inst.shape
        for name in frame.classes.values():
            if name not in self.vocabulary and (
                self.classes_of_interest is None or name in self.classes_of_interest
            ):
                self.vocabulary.append(name)
        out: list[Detection] = []
        lo, hi = self.score_range
        flo, fhi = self.fp_score_range
        for iid, sl in _instance_slices(inst).items():
            true_name = frame.classes.get(iid)
            if true_name is None or (
                self.classes_of_interest is not None and true_name not in self.classes_of_interest
            ):
                continue
            if self.rng.random() < self.miss_rate:
                continue
            mask = np.zeros((h, w), dtype=bool)
            mask[sl] = inst[sl] == iid
            if self.mask_jitter:
                mask = self._jitter(mask, sl)
            if np.count_nonzero(mask) < self.min_pixels:
                continue
            score = float(self.rng.uniform(lo, hi))
            name = true_name
            if self.confusion and len(self.vocabulary) > 1 and self.rng.random() < self.confusion:
                others = [c for c in self.vocabulary if c != name]
                name = others[int(self.rng.integers(len(others)))]
                score = float(self.rng.uniform(flo, fhi))
            out.append(Detection(mask, name, score, mask_box(mask), iid))
        n_fp = int(self.rng.poisson(self.false_positives)) if self.false_positives else 0
        if n_fp and self.vocabulary:
            import cv2

            for _ in range(n_fp):
                m8 = np.zeros((h, w), dtype=np.uint8)
                centre = (int(self.rng.integers(0, w)), int(self.rng.integers(0, h)))
                axes = (
                    int(self.rng.integers(max(2, w // 40), max(3, w // 8))),
                    int(self.rng.integers(max(2, h // 40), max(3, h // 8))),
                )
                cv2.ellipse(m8, centre, axes, float(self.rng.uniform(0, 180)), 0, 360, 1, -1)
                mask = m8.astype(bool)
                if np.count_nonzero(mask) < self.min_pixels:
                    continue
                name = self.vocabulary[int(self.rng.integers(len(self.vocabulary)))]
                out.append(
                    Detection(mask, name, float(self.rng.uniform(flo, fhi)), mask_box(mask), 0)
                )
        return out


# -------------------------------------------------------------------------------------------------
# ONNX YOLO-seg


def letterbox(
    image: npt.NDArray[np.uint8], size: tuple[int, int], pad_value: int = 114
) -> tuple[npt.NDArray[np.uint8], float, tuple[float, float]]:
    """Resize keeping the aspect ratio and pad to ``size`` = (height, width), centred.

    Returns:
        (padded image, gain, (pad_x, pad_y)): an original pixel coordinate p maps to
        p * gain + pad.
    """
    import cv2

    h0, w0 = image.shape[:2]
    th, tw = size
    gain = min(th / h0, tw / w0)
    nw, nh = round(w0 * gain), round(h0 * gain)
    img = (
        image
        if (nw, nh) == (w0, h0)
        else cv2.resize(image, (nw, nh), interpolation=cv2.INTER_LINEAR)
    )
    px, py = (tw - nw) / 2.0, (th - nh) / 2.0
    top, left = round(py - 0.1), round(px - 0.1)
    bottom, right = th - nh - top, tw - nw - left
    out = cv2.copyMakeBorder(
        img, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(pad_value, pad_value, pad_value)
    )
    return np.asarray(out, dtype=np.uint8), float(gain), (float(left), float(top))


def box_iou(a: npt.ArrayLike, b: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """(N, M) IoU of xyxy boxes."""
    aa = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    bb = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    iw = np.clip(
        np.minimum(aa[:, None, 2], bb[None, :, 2]) - np.maximum(aa[:, None, 0], bb[None, :, 0]),
        0,
        None,
    )
    ih = np.clip(
        np.minimum(aa[:, None, 3], bb[None, :, 3]) - np.maximum(aa[:, None, 1], bb[None, :, 1]),
        0,
        None,
    )
    inter = iw * ih
    area_a = (aa[:, 2] - aa[:, 0]) * (aa[:, 3] - aa[:, 1])
    area_b = (bb[:, 2] - bb[:, 0]) * (bb[:, 3] - bb[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def nms(
    boxes: npt.ArrayLike,
    scores: npt.ArrayLike,
    iou_threshold: float,
    classes: npt.ArrayLike | None = None,
    max_det: int = 300,
) -> npt.NDArray[np.int64]:
    """Greedy non-maximum suppression (class-aware when ``classes`` is given): kept indices,
    best score first."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    if classes is not None:  # offset boxes per class so different classes never overlap
        c = np.asarray(classes, dtype=np.float64).reshape(-1)
        span = float(np.abs(b).max()) + 1.0 if b.size else 1.0
        b = b + (c * 2.0 * span)[:, None]
    order = np.argsort(-s, kind="stable")
    keep: list[int] = []
    while order.size and len(keep) < max_det:
        i = int(order[0])
        keep.append(i)
        if order.size == 1:
            break
        ious = box_iou(b[i], b[order[1:]])[0]
        order = order[1:][ious <= iou_threshold]
    return np.asarray(keep, dtype=np.int64)


def _sigmoid(x: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    return np.asarray(1.0 / (1.0 + np.exp(-x)), dtype=np.float32)


def parse_names(value: str) -> list[str]:
    """Class names from ultralytics' ``names`` metadata (a dict literal {0: 'person', ...})."""
    try:
        d = ast.literal_eval(value)
    except (ValueError, SyntaxError) as e:
        raise InputError(f"model metadata 'names' is not a literal: {value[:80]!r}") from e
    if isinstance(d, dict):
        return [str(d[k]) for k in sorted(d)]
    if isinstance(d, list | tuple):
        return [str(v) for v in d]
    raise InputError(f"model metadata 'names' must be a dict or list, got {type(d).__name__}")


def _onnx_load_problem(p: Path, e: BaseException) -> str:
    """Why onnxruntime could not load ``p``, as a sentence (its own text kept short, at the end)."""
    from augmap.streams import sniff_binary

    try:
        with open(p, "rb") as f:
            head = f.read(1024)
    except OSError as err:
        return f"cannot read the ONNX model ({err.strerror})"
    if not head:
        return "the ONNX model file is empty"
    kind = sniff_binary(head)
    if kind is not None and kind != "binary data":
        return f"this is {kind}, not an ONNX model"
    text = " ".join(str(e).split())
    text = text.split(" failed:", 1)[-1] if " failed:" in text else text  # drop the path
    return (
        "cannot load the ONNX model: the file is damaged, truncated or not an ONNX model "
        f"(onnxruntime: {text[:160]})"
    )


class OnnxSegmentationDetector:
    """A YOLO-seg ONNX model (ultralytics export layout) run with onnxruntime.

    The model takes ``images`` (1, 3, S_h, S_w) float32 RGB in [0, 1] and returns
    ``output0`` (1, 4 + nc + nm, N): box centre x, y, width, height in input pixels, nc class
    scores (already sigmoid), nm mask coefficients; and ``output1`` (1, nm, mh, mw) mask
    prototypes. Masks are sigmoid(coefficients . prototypes), cropped to the box, brought back
    through the letterbox to the original image and thresholded at ``mask_threshold``.

    Args:
        model_path: the .onnx file (never downloaded).
        class_names: names by class index; read from the model's ``names`` metadata when None.
        conf_threshold: minimum class score.
        iou_threshold: NMS IoU threshold (class-aware).
        max_det: at most this many detections per frame.
        mask_threshold: mask probability threshold.
        providers: onnxruntime execution providers (CPU by default).
    """

    def __init__(
        self,
        model_path: str | Path,
        class_names: Sequence[str] | None = None,
        conf_threshold: float = 0.25,
        iou_threshold: float = 0.45,
        max_det: int = 100,
        mask_threshold: float = 0.5,
        providers: Sequence[str] = ("CPUExecutionProvider",),
    ) -> None:
        p = Path(model_path)
        if not p.is_file():
            raise InputError(
                f"{p}: ONNX model file does not exist (models are never downloaded; "
                "export one with ultralytics: yolo export model=yolov8n-seg.pt format=onnx)"
            )
        try:
            import onnxruntime as ort
        except ImportError as e:  # pragma: no cover - onnxruntime is a core dependency
            raise NotAvailableError("onnxruntime is not installed") from e
        try:
            opts = ort.SessionOptions()
            opts.log_severity_level = 3
            self.session = ort.InferenceSession(
                str(p), sess_options=opts, providers=list(providers)
            )
        except Exception as e:
            raise InputError(f"{p}: {_onnx_load_problem(p, e)}") from e
        inputs = self.session.get_inputs()
        outputs = self.session.get_outputs()
        if len(inputs) != 1 or len(outputs) < 2:
            raise InputError(
                f"{p}: expected 1 input and 2 outputs (YOLO-seg), got "
                f"{len(inputs)} inputs, {len(outputs)} outputs"
            )
        self.input_name = inputs[0].name
        shape = inputs[0].shape
        if len(shape) != 4 or not all(isinstance(v, int) for v in shape[2:]):
            raise InputError(
                f"{p}: input {self.input_name} must be (1, 3, H, W) with a fixed size, got {shape}"
            )
        self.input_size = (int(shape[2]), int(shape[3]))
        self.output_names = [o.name for o in outputs[:2]]
        if class_names is None:
            meta = self.session.get_modelmeta().custom_metadata_map
            if "names" not in meta:
                raise InputError(f"{p}: model has no 'names' metadata; pass class_names")
            class_names = parse_names(meta["names"])
        self.class_names = list(class_names)
        self.conf_threshold = float(conf_threshold)
        self.iou_threshold = float(iou_threshold)
        self.max_det = int(max_det)
        self.mask_threshold = float(mask_threshold)
        self.path = p

    def preprocess(
        self, color: npt.NDArray[np.uint8]
    ) -> tuple[npt.NDArray[np.float32], float, tuple[float, float]]:
        """RGB uint8 (H, W, 3) -> (1, 3, S_h, S_w) float32 input, gain, pad."""
        img, gain, pad = letterbox(color, self.input_size)
        x = np.ascontiguousarray(img.transpose(2, 0, 1)[None], dtype=np.float32) / np.float32(255.0)
        return x, gain, pad

    def detect(self, frame: RGBDFrame) -> list[Detection]:
        """Detections from the ONNX segmentation model on the frame's colour image."""
        if frame.color is None:
            raise InputError(
                "OnnxSegmentationDetector needs the frame's colour image (frame.color is None)"
            )
        color = np.asarray(frame.color)
        if color.ndim != 3 or color.shape[2] != 3:
            raise InputError(f"colour image must be (H, W, 3), got {color.shape}")
        x, gain, pad = self.preprocess(color.astype(np.uint8, copy=False))
        out0, out1 = self.session.run(self.output_names, {self.input_name: x})
        return self.decode(np.asarray(out0), np.asarray(out1), color.shape[:2], gain, pad)

    def decode(
        self,
        out0: npt.NDArray[Any],
        out1: npt.NDArray[Any],
        image_shape: tuple[int, int],
        gain: float,
        pad: tuple[float, float],
    ) -> list[Detection]:
        """Raw model outputs -> detections in original image pixels."""
        import cv2

        nc = len(self.class_names)
        if out0.ndim != 3 or out1.ndim != 4:
            raise InputError(
                f"{self.path}: outputs must be (1, 4+nc+nm, N) and (1, nm, mh, mw), "
                f"got {out0.shape} and {out1.shape}"
            )
        nm = out1.shape[1]
        if out0.shape[1] != 4 + nc + nm:
            raise InputError(
                f"{self.path}: output0 has {out0.shape[1]} rows, expected 4 + {nc} classes + "
                f"{nm} mask coefficients = {4 + nc + nm}"
            )
        pred = out0[0].T.astype(np.float32)  # (N, 4 + nc + nm)
        scores_all = pred[:, 4 : 4 + nc]
        cls = scores_all.argmax(axis=1)
        conf = scores_all[np.arange(pred.shape[0]), cls]
        sel = conf >= self.conf_threshold
        pred, cls, conf = pred[sel], cls[sel], conf[sel]
        if pred.shape[0] == 0:
            return []
        cxy, wh = pred[:, 0:2], pred[:, 2:4]
        boxes = np.concatenate([cxy - wh / 2, cxy + wh / 2], axis=1)
        keep = nms(boxes, conf, self.iou_threshold, cls, self.max_det)
        boxes, cls, conf, coef = boxes[keep], cls[keep], conf[keep], pred[keep, 4 + nc :]
        protos = out1[0].astype(np.float32)
        mh, mw = protos.shape[1:]
        masks = _sigmoid(coef @ protos.reshape(nm, -1)).reshape(-1, mh, mw)
        ih, iw = self.input_size
        h0, w0 = image_shape
        px, py = pad
        # the un-padded region of the input, in input pixels
        ux0, uy0 = round(px), round(py)
        ux1, uy1 = iw - round(px), ih - round(py)
        out: list[Detection] = []
        yy = np.arange(ih, dtype=np.float32)[:, None] + 0.5
        xx = np.arange(iw, dtype=np.float32)[None, :] + 0.5
        for k in range(boxes.shape[0]):
            m = cv2.resize(masks[k], (iw, ih), interpolation=cv2.INTER_LINEAR)
            x0, y0, x1, y1 = boxes[k]
            inside = (xx >= x0) & (xx < x1) & (yy >= y0) & (yy < y1)
            m = np.where(inside, m, 0.0).astype(np.float32)
            m = m[uy0:uy1, ux0:ux1]
            if m.shape != (h0, w0):
                m = cv2.resize(m, (w0, h0), interpolation=cv2.INTER_LINEAR)
            mask = m > self.mask_threshold
            bx = ((x0 - px) / gain, (y0 - py) / gain, (x1 - px) / gain, (y1 - py) / gain)
            bx = (
                min(max(bx[0], 0.0), w0),
                min(max(bx[1], 0.0), h0),
                min(max(bx[2], 0.0), w0),
                min(max(bx[3], 0.0), h0),
            )
            if not np.any(mask) or bx[2] <= bx[0] or bx[3] <= bx[1]:
                continue
            out.append(
                Detection(
                    mask,
                    self.class_names[int(cls[k])],
                    float(conf[k]),
                    (float(bx[0]), float(bx[1]), float(bx[2]), float(bx[3])),
                    0,
                )
            )
        return out


def label_image(
    detections: Sequence[Detection], shape: tuple[int, int]
) -> tuple[npt.NDArray[np.int32], list[int]]:
    """Per-pixel detection index (-1 none); overlapping masks go to the higher score.

    Returns:
        ((H, W) int32 indices into ``detections``, order used).
    """
    lab = np.full(shape, -1, dtype=np.int32)
    order = sorted(range(len(detections)), key=lambda i: detections[i].score)
    for i in order:
        m = detections[i].mask
        if m.shape != shape:
            raise InputError(f"detection mask shape {m.shape} != image shape {shape}")
        lab[m] = i
    return lab, order
