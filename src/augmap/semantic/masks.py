"""Object masks from files, in the formats detectors and labelled datasets write.

Two sources, both giving per frame a list of :class:`~augmap.semantic.detectors.Detection`
(one per instance) and an instance image for detectors that read one
(:class:`~augmap.semantic.detectors.GroundTruthDetector`):

- :class:`InstanceMaskFolder`: one instance PNG per frame, 16-bit (or 8-bit) single channel,
  the instance id per pixel (0 = background), named ``<frame>.png``, ``<frame>.instance.png``
  or ``<frame>.mask.png``; the classes in ``<frame>.json`` / ``<frame>.instance.json`` beside
  it, or one ``instances.json`` / ``classes.json`` for the whole folder (when ids are the same
  object in every frame, as in labelled datasets). A classes JSON is one of::

      {"1": "chair", "2": "table"}
      {"1": {"class": "chair", "score": 0.92}, "2": {"class": "table"}}
      {"instances": [{"id": 1, "class": "chair", "score": 0.92}, ...]}

  (``class_name``, ``label`` and ``category`` are read for ``class`` too). Instances without a
  class are left out; ids in the JSON that the image does not hold are fine (not visible).
- :class:`CocoMasks`: a COCO-style JSON (``images``, ``annotations``, ``categories``), as
  Detectron2, MMDetection or a labelling tool exports it; each annotation's ``segmentation``
  is polygons or RLE (compressed or not), decoded with pycocotools; ``category_id`` -> the
  category ``name``; ``score`` when present (1 otherwise); crowd annotations are skipped. An
  image belongs to the frame whose name starts its ``file_name`` (``frame-000010.color.jpg``
  -> ``frame-000010``).

:func:`open_masks` picks the source from the path (a folder or a ``.json`` file).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from augmap.errors import InputError
from augmap.semantic.detectors import Detection, mask_box
from augmap.typing import I32Array


@dataclass(frozen=True)
class InstanceClass:
    """The class (and detector score) of one instance id."""

    class_name: str
    score: float = 1.0


@dataclass
class FrameMasks:
    """The masks of one frame.

    Attributes:
        detections: one per instance (overlapping masks allowed).
        instance: (H, W) int32 instance ids (0 background); where masks overlap the higher
            score wins.
        classes: instance id -> class name (for ``RGBDFrame.classes``).
    """

    detections: list[Detection]
    instance: I32Array
    classes: dict[int, str] = field(default_factory=dict)


class MaskSource(Protocol):
    """Masks per frame name (``frame-000010``) for an image of ``shape`` (H, W)."""

    def for_frame(self, name: str, shape: tuple[int, int]) -> FrameMasks | None:
        """The frame's masks, or None when the source has none for it."""
        ...


def _load_json(path: Path) -> Any:
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror})") from e
    from augmap.streams import decode_text

    text = decode_text(path, raw, "a JSON file")
    from augmap.jsonio import loads_bounded

    # bounded: size, nesting depth (a deep document would exhaust the recursion), long integers
    return loads_bounded(text, str(path), allow_overflow=True, allow_constants=True)


def _score(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise InputError(f"{where}: score must be a number in [0, 1], got {v!r}")
    if not 0.0 <= float(v) <= 1.0:
        raise InputError(f"{where}: score must be in [0, 1], got {v!r}")
    return float(v)


def _class_of(entry: Mapping[str, Any], where: str) -> str:
    for key in ("class", "class_name", "label", "category", "name"):
        if key in entry:
            v = entry[key]
            if not isinstance(v, str) or not v.strip():
                raise InputError(f"{where}.{key} must be a non-empty string, got {v!r}")
            return v.strip()
    raise InputError(f"{where}: no class (give 'class', 'class_name' or 'label')")


def _instance_id(v: Any, where: str) -> int:
    try:
        i = int(v)
    except (TypeError, ValueError):
        raise InputError(f"{where}: instance id must be an integer, got {v!r}") from None
    if isinstance(v, bool | float) or i <= 0 or i > 0xFFFFFFFF:
        raise InputError(f"{where}: instance id must be an integer > 0, got {v!r}")
    return i


def parse_instance_classes(doc: Any, where: str) -> dict[int, InstanceClass]:
    """Instance id -> class (and score) from a classes JSON document (see the module
    docstring); errors name ``where`` and the entry."""
    out: dict[int, InstanceClass] = {}
    if isinstance(doc, dict) and "instances" in doc:
        doc = doc["instances"]
        if not isinstance(doc, list):
            raise InputError(f"{where}: 'instances' must be a list")
    if isinstance(doc, list):
        for i, e in enumerate(doc):
            w = f"{where}: instances[{i}]"
            if not isinstance(e, dict):
                raise InputError(f"{w}: expected an object, got {type(e).__name__}")
            if "id" not in e:
                raise InputError(f"{w}: missing field 'id'")
            iid = _instance_id(e["id"], f"{w}.id")
            out[iid] = InstanceClass(_class_of(e, w), _score(e.get("score", 1.0), f"{w}.score"))
        return out
    if not isinstance(doc, dict):
        raise InputError(
            f"{where}: expected an object of id -> class or a list of instances, got "
            f"{type(doc).__name__}"
        )
    for k, v in doc.items():
        w = f"{where}: [{k!r}]"
        iid = _instance_id(k, w)
        if isinstance(v, str):
            if not v.strip():
                raise InputError(f"{w}: class must be a non-empty string")
            out[iid] = InstanceClass(v.strip())
        elif isinstance(v, dict):
            out[iid] = InstanceClass(_class_of(v, w), _score(v.get("score", 1.0), f"{w}.score"))
        else:
            raise InputError(f"{w}: expected a class name or an object, got {type(v).__name__}")
    return out


def read_instance_png(path: str | Path) -> I32Array:
    """A single-channel 8- or 16-bit instance PNG -> (H, W) int32 ids (0 background)."""
    import cv2

    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: instance image does not exist")
    raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise InputError(f"{p}: cannot read the instance image (not a PNG?)")
    if raw.ndim != 2 or raw.dtype not in (np.uint8, np.uint16):
        shape = "x".join(map(str, raw.shape))
        raise InputError(
            f"{p}: an instance image must be single-channel 8- or 16-bit (one id per pixel), "
            f"got {raw.dtype} {shape}"
        )
    return raw.astype(np.int32)


def detections_from_instance_image(
    inst: I32Array, classes: Mapping[int, InstanceClass], min_pixels: int = 1
) -> list[Detection]:
    """One detection per instance id of the image that has a class (``min_pixels`` or more)."""
    from augmap.semantic.detectors import _instance_slices

    out: list[Detection] = []
    for iid, (sy, sx) in _instance_slices(inst).items():
        c = classes.get(iid)
        if c is None:
            continue
        mask = np.zeros(inst.shape, dtype=bool)
        mask[sy, sx] = inst[sy, sx] == iid
        if np.count_nonzero(mask[sy, sx]) < min_pixels:
            continue
        out.append(Detection(mask, c.class_name, c.score, mask_box(mask), iid))
    return out


_FOLDER_CLASSES = ("instances.json", "classes.json")
_IMAGE_SUFFIXES = (".instance.png", ".mask.png", ".png")
_JSON_SUFFIXES = (".instance.json", ".mask.json", ".json")


class InstanceMaskFolder:
    """Per-frame instance PNGs with their classes (see the module docstring).

    Args:
        folder: the masks folder.
        min_pixels: instances with fewer pixels are left out.
    """

    def __init__(self, folder: str | Path, min_pixels: int = 1) -> None:
        d = Path(folder)
        if not d.is_dir():
            raise InputError(f"{d}: masks folder does not exist")
        self.folder = d
        self.min_pixels = int(min_pixels)
        self.shared: dict[int, InstanceClass] | None = None
        for name in _FOLDER_CLASSES:
            if (d / name).is_file():
                self.shared = parse_instance_classes(_load_json(d / name), str(d / name))
                break
        self._names = {f.name for f in d.iterdir() if f.is_file()}
        if not any(n.endswith(".png") for n in self._names):
            raise InputError(f"{d}: no instance PNGs (<frame>.png or <frame>.instance.png)")

    def image_path(self, name: str) -> Path | None:
        """The instance PNG of frame ``name``, if there is one."""
        for suf in _IMAGE_SUFFIXES:
            if name + suf in self._names:
                return self.folder / (name + suf)
        return None

    def classes_for(self, name: str) -> dict[int, InstanceClass]:
        """The frame's id -> class table (its own JSON, else the folder's)."""
        for suf in _JSON_SUFFIXES:
            if name + suf in self._names:
                p = self.folder / (name + suf)
                return parse_instance_classes(_load_json(p), str(p))
        if self.shared is None:
            raise InputError(
                f"{self.folder}: no classes for {name} ({name}.json beside its mask or one "
                f"{' / '.join(_FOLDER_CLASSES)} for the folder)"
            )
        return self.shared

    def for_frame(self, name: str, shape: tuple[int, int]) -> FrameMasks | None:
        """The masks of frame ``name`` on an image of ``shape`` (None: the folder has none)."""
        p = self.image_path(name)
        if p is None:
            return None
        table = self.classes_for(name)
        inst = read_instance_png(p)
        if inst.shape != shape:
            raise InputError(
                f"{p}: instance image is {inst.shape[1]}x{inst.shape[0]}, the frame "
                f"{shape[1]}x{shape[0]}"
            )
        dets = detections_from_instance_image(inst, table, self.min_pixels)
        return FrameMasks(dets, inst, {i: c.class_name for i, c in table.items()})


def _frame_key(file_name: str) -> str:
    """``frames/frame-000010.color.jpg`` -> ``frame-000010``."""
    base = file_name.replace("\\", "/").rsplit("/", 1)[-1]
    return base.split(".", 1)[0]


class CocoMasks:
    """Masks from a COCO-style JSON (see the module docstring).

    Args:
        path: the JSON file.
        min_score: annotations scored lower are left out.
    """

    def __init__(self, path: str | Path, min_score: float = 0.0) -> None:
        p = Path(path)
        if not p.is_file():
            raise InputError(f"{p}: COCO masks file does not exist")
        doc = _load_json(p)
        self.path = p
        self.min_score = float(min_score)
        if isinstance(doc, list):
            raise InputError(
                f"{p}: a list of results has no 'images' or 'categories'; give a COCO JSON "
                "object with 'images', 'annotations' and 'categories'"
            )
        if not isinstance(doc, dict):
            raise InputError(f"{p}: expected a COCO JSON object, got {type(doc).__name__}")
        for key in ("images", "annotations", "categories"):
            if not isinstance(doc.get(key), list):
                raise InputError(f"{p}: field '{key}' must be a list")
        self.categories: dict[int, str] = {}
        for i, c in enumerate(doc["categories"]):
            w = f"{p}: categories[{i}]"
            if not isinstance(c, dict) or "id" not in c or "name" not in c:
                raise InputError(f"{w}: needs 'id' and 'name'")
            if not isinstance(c["name"], str) or not c["name"].strip():
                raise InputError(f"{w}.name must be a non-empty string, got {c['name']!r}")
            self.categories[_coco_int(c["id"], f"{w}.id")] = c["name"].strip()
        self.images: dict[int, tuple[str, int, int]] = {}
        self._by_frame: dict[str, int] = {}
        for i, im in enumerate(doc["images"]):
            w = f"{p}: images[{i}]"
            if not isinstance(im, dict):
                raise InputError(f"{w}: expected an object")
            for key in ("id", "file_name", "width", "height"):
                if key not in im:
                    raise InputError(f"{w}: missing field '{key}'")
            iid = _coco_int(im["id"], f"{w}.id")
            fname = im["file_name"]
            if not isinstance(fname, str) or not fname:
                raise InputError(f"{w}.file_name must be a non-empty string")
            wd = _coco_int(im["width"], f"{w}.width")
            ht = _coco_int(im["height"], f"{w}.height")
            self.images[iid] = (fname, ht, wd)
            key = _frame_key(fname)
            if key in self._by_frame:
                raise InputError(f"{w}: a second image for frame {key} ({fname})")
            self._by_frame[key] = iid
        self._anns: dict[int, list[tuple[int, dict[str, Any]]]] = {}
        for i, a in enumerate(doc["annotations"]):
            w = f"{p}: annotations[{i}]"
            if not isinstance(a, dict):
                raise InputError(f"{w}: expected an object")
            for key in ("image_id", "category_id", "segmentation"):
                if key not in a:
                    raise InputError(f"{w}: missing field '{key}'")
            img = _coco_int(a["image_id"], f"{w}.image_id")
            if img not in self.images:
                raise InputError(f"{w}.image_id {img} is not in 'images'")
            cat = _coco_int(a["category_id"], f"{w}.category_id")
            if cat not in self.categories:
                raise InputError(f"{w}.category_id {cat} is not in 'categories'")
            if "score" in a:
                _score(a["score"], f"{w}.score")
            self._anns.setdefault(img, []).append((i, a))

    def frames(self) -> list[str]:
        """The frame names the file has images for."""
        return sorted(self._by_frame)

    def for_frame(self, name: str, shape: tuple[int, int]) -> FrameMasks | None:
        """The masks of frame ``name`` on an image of ``shape`` (None: the file has none)."""
        img = self._by_frame.get(name)
        if img is None:
            return None
        fname, h, w = self.images[img]
        if (h, w) != shape:
            raise InputError(
                f"{self.path}: image {fname} is {w}x{h} in the COCO file, the frame "
                f"{shape[1]}x{shape[0]}"
            )
        dets: list[Detection] = []
        for k, (i, a) in enumerate(self._anns.get(img, [])):
            if a.get("iscrowd", 0):
                continue
            score = float(a.get("score", 1.0))
            if score < self.min_score:
                continue
            mask = decode_segmentation(a["segmentation"], h, w, f"{self.path}: annotations[{i}]")
            if not mask.any():
                continue
            iid = _coco_int(a.get("id", k + 1), f"{self.path}: annotations[{i}].id")
            dets.append(
                Detection(mask, self.categories[int(a["category_id"])], score, mask_box(mask), iid)
            )
        inst = np.zeros(shape, dtype=np.int32)
        classes: dict[int, str] = {}
        for d in sorted(dets, key=lambda d: d.score):
            inst[d.mask] = d.instance_id
            classes[d.instance_id] = d.class_name
        return FrameMasks(dets, inst, classes)


def _coco_int(v: Any, where: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise InputError(f"{where} must be an integer, got {v!r}")
    return int(v)


def decode_segmentation(seg: Any, height: int, width: int, where: str) -> npt.NDArray[np.bool_]:
    """A COCO ``segmentation`` (polygons, compressed or uncompressed RLE) -> (H, W) bool."""
    from pycocotools import mask as cocomask

    try:
        if isinstance(seg, list):
            if not seg:
                return np.zeros((height, width), dtype=bool)
            polys = []
            for j, poly in enumerate(seg):
                if (
                    not isinstance(poly, list)
                    or len(poly) < 6
                    or len(poly) % 2
                    or not all(
                        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                        for v in poly
                    )
                ):
                    raise InputError(
                        f"{where}.segmentation[{j}]: a polygon is a flat list of >= 3 x, y "
                        "pairs of numbers"
                    )
                polys.append([float(v) for v in poly])
            rle = cocomask.merge(cocomask.frPyObjects(polys, height, width))
            counts = rle["counts"]
            runs = rle_string_counts(
                counts.decode("ascii") if isinstance(counts, bytes) else str(counts), where
            )
            return runs_to_mask(runs, height, width)
        elif isinstance(seg, dict):
            counts, size = seg.get("counts"), seg.get("size")
            if (
                not isinstance(size, list)
                or len(size) != 2
                or [int(v) for v in size] != [height, width]
            ):
                raise InputError(
                    f"{where}.segmentation.size must be [height, width] = [{height}, {width}], "
                    f"got {size!r}"
                )
            if isinstance(counts, list):
                if (
                    not all(
                        isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in counts
                    )
                    or sum(counts) != height * width
                ):
                    raise InputError(
                        f"{where}.segmentation.counts: uncompressed RLE must be run lengths "
                        f"summing to {height * width}"
                    )
                return runs_to_mask([int(v) for v in counts], height, width)
            elif isinstance(counts, str):
                runs = rle_string_counts(counts, where)
                if sum(runs) != height * width:
                    raise InputError(
                        f"{where}.segmentation.counts: the RLE runs sum to {sum(runs)}, not "
                        f"height x width = {height * width}"
                    )
                return runs_to_mask(runs, height, width)
            else:
                raise InputError(f"{where}.segmentation.counts must be a string or a list")
        else:
            raise InputError(
                f"{where}.segmentation must be polygons (a list) or RLE (an object), got "
                f"{type(seg).__name__}"
            )
    except InputError:
        raise
    except (ValueError, TypeError, UnicodeEncodeError, OverflowError) as e:
        raise InputError(f"{where}.segmentation: cannot decode ({e})") from e


def rle_string_counts(s: str, where: str = "rle") -> list[int]:
    """The run lengths of a COCO compressed RLE string (pycocotools' ``rleFrString``), checked:
    only the 64 characters the format uses, no negative run."""
    counts: list[int] = []
    p = 0
    n = len(s)
    while p < n:
        x = 0
        k = 0
        more = True
        while more:
            if p >= n:
                raise InputError(f"{where}.segmentation.counts: the RLE string ends mid-number")
            c = ord(s[p]) - 48
            if not 0 <= c < 64:
                raise InputError(
                    f"{where}.segmentation.counts: character {s[p]!r} at {p} is not RLE"
                )
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            p += 1
            k += 1
            if not more and (c & 0x10):
                x |= -1 << (5 * k)
            if k > 13:
                raise InputError(f"{where}.segmentation.counts: a run length is too long")
        if len(counts) > 2:
            x += counts[-2]
        if x < 0:
            raise InputError(f"{where}.segmentation.counts: a negative run length at {p}")
        counts.append(x)
    return counts


def runs_to_mask(runs: list[int], height: int, width: int) -> npt.NDArray[np.bool_]:
    """Column-major run lengths (background first) -> (H, W) bool."""
    flat = np.zeros(height * width, dtype=bool)
    r = np.asarray(runs, dtype=np.int64)
    ends = np.cumsum(r)
    starts = ends - r
    for s0, e0 in zip(starts[1::2].tolist(), ends[1::2].tolist(), strict=True):
        flat[s0:e0] = True
    return flat.reshape(width, height).T.copy()


def open_masks(path: str | Path, min_score: float = 0.0) -> MaskSource:
    """:class:`InstanceMaskFolder` for a folder, :class:`CocoMasks` for a ``.json`` file."""
    p = Path(path)
    if p.is_dir():
        return InstanceMaskFolder(p)
    if p.is_file():
        if p.suffix.lower() != ".json":
            raise InputError(f"{p}: masks must be a folder of instance PNGs or a COCO .json file")
        return CocoMasks(p, min_score)
    raise InputError(f"{p}: masks folder or file does not exist")
