"""nav2 map_server map files: YAML + PGM/PNG, read and written as nav2's map_io does.

Loading (``nav2_map_server/src/map_io.cpp``): shade = mean of the R, G, B channels in [0, 1]
(in trinary mode an image with alpha averages its alpha in as a fourth channel); occ = negate ?
shade : 1 - shade; then

- ``trinary``: occ > occupied_thresh -> 100, occ < free_thresh -> 0, else -1;
- ``scale``: a pixel that is not fully opaque -> -1; thresholds as trinary; values in between
  -> rint((occ - free_thresh) / (occupied_thresh - free_thresh) * 100);
- ``raw``: round(shade * 255) if in 0..100, else -1.

Image row 0 is the top of the map (highest y); the returned ``data[iy, ix]`` has row 0 at the
origin, as ``nav_msgs/OccupancyGrid``. Saving follows nav2's map_saver: trinary free (<= free
threshold) -> 254, occupied (>= occupied threshold) -> 0, other -> 205; scale -> grey
(100 - v) / 100 with transparent unknown; raw -> v, unknown 255. A trinary file records
free_thresh 0.196 rather than the saver's 0.25, so that its unknown grey 205 reloads as unknown
(with 0.25 nav2 reads its own unknown cells back as free). The ``negate`` key is accepted
as 0/1 or a boolean and defaults to 0 when absent (nav2 requires it; maps without it are common).
"""

from __future__ import annotations

import math
import os
import struct
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import yaml
from PIL import Image, UnidentifiedImageError

from augmap import limits
from augmap.errors import InputError
from augmap.grid.spec import GridSpec
from augmap.streams import decode_text, exception_text, shown_bytes, sniff_binary, yaml_problem
from augmap.typing import I8Array

MapMode = Literal["trinary", "scale", "raw"]
MODES: tuple[str, ...] = ("trinary", "scale", "raw")

SAVE_OCCUPIED_THRESH = 0.65
SAVE_FREE_THRESH = 0.25
# A trinary file records free_thresh 0.196 (ROS 1's value): nav2's saver writes 0.25, which makes
# its own unknown grey 205 (occ = 50/255 = 0.19608) reload as *free* (slam_toolbox #587).
TRINARY_YAML_FREE_THRESH = 0.196
DECODE_BLOCK_PIXELS = 1 << 20  # pixels decoded at a time (float temporaries of ~ 40 MB)
PNM_HEADER_MAX = 1 << 16  # bytes of a PGM header (comments included) read to find its size


@dataclass(frozen=True)
class MapFile:
    """A map read from (or written to) a map_server YAML file.

    Attributes:
        spec: grid geometry (resolution, size, origin).
        data: (height, width) int8, row 0 at the origin: -1 unknown, 0..100 occupancy.
        mode, negate, occupied_thresh, free_thresh: the file's own loading parameters.
        yaml_path, image_path: where it lives.
    """

    spec: GridSpec
    data: I8Array
    mode: str
    negate: bool
    occupied_thresh: float
    free_thresh: float
    yaml_path: Path
    image_path: Path

    def counts(self) -> dict[str, int]:
        """Free (0), occupied (100) and unknown (-1) cells under the file's own mode."""
        return cell_counts(self.data)


def cell_counts(data: npt.NDArray[np.generic]) -> dict[str, int]:
    """Free (0), occupied (100) and unknown (-1) cells of an int8 ROS grid."""
    d = np.asarray(data)
    return {
        "free": int(np.count_nonzero(d == 0)),
        "occupied": int(np.count_nonzero(d == 100)),
        "unknown": int(np.count_nonzero(d == -1)),
    }


def _num(doc: dict[str, Any], key: str, path: Path) -> float:
    if key not in doc:
        raise InputError(f"{path}: missing key '{key}'")
    v = doc[key]
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise InputError(f"{path}: field '{key}' must be a number, got {_short(v)}")
    if not _finite(v):
        raise InputError(f"{path}: field '{key}' must be finite, got {_short(v)}")
    return float(v)


def _finite(v: Any) -> bool:
    try:
        return math.isfinite(v)
    except OverflowError:  # an integer too large for a float
        return False


def _type_name(v: Any) -> str:
    return {
        "NoneType": "nothing",
        "list": "a list",
        "str": "a single string",
        "int": "a number",
        "float": "a number",
    }.get(type(v).__name__, type(v).__name__)


def _short(v: Any) -> str:
    r = repr(v)
    return r if len(r) <= 80 else r[:60] + "..." + r[-10:]


#: Leading bytes of image formats someone may pass where the map YAML is expected.
_IMAGE_MAGIC: tuple[tuple[bytes, str], ...] = (
    (b"\x89PNG", "a PNG image"),
    (b"\xff\xd8\xff", "a JPEG image"),
    (b"GIF8", "a GIF image"),
    (b"BM", "a BMP image"),
    (b"II*\x00", "a TIFF image"),
    (b"MM\x00*", "a TIFF image"),
)
MAX_ABS_ORIGIN_M = 1e8  # beyond twice the Earth's circumference is not a map origin


def _image_kind(head: bytes) -> str | None:
    for magic, what in _IMAGE_MAGIC:
        if head.startswith(magic):
            return what
    if len(head) >= 3 and head[:1] == b"P" and head[1:2] in b"123456" and head[2:3].isspace():
        return "a PGM/PPM image"
    return None


def read_yaml(path: str | Path) -> dict[str, Any]:
    """Read and validate a map YAML; returns the parameters with 'image' resolved."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > limits.current().max_yaml_bytes:
            raise limits.refuse(f"{p}: map YAML", size, "max_yaml_bytes", "bytes")
        raw = p.read_bytes()
    except OSError as e:
        raise InputError(f"{p}: cannot read map YAML ({e.strerror})") from e
    what = _image_kind(raw[:8]) or sniff_binary(raw[:1024])
    if what is not None:
        raise InputError(
            f"{p}: this is {what}, not a map YAML; give the .yaml file that names the image "
            "(image, resolution, origin, thresholds)"
        )
    if not raw.strip():
        raise InputError(f"{p}: the map YAML is empty")
    text = decode_text(p, raw, "a map YAML")
    try:
        doc = yaml.load(text, Loader=_YamlLoader)
    except yaml.YAMLError as e:
        raise InputError(f"{p}: not valid YAML at {yaml_problem(e)}") from e
    except RecursionError:
        raise InputError(f"{p}: not valid YAML (nested too deeply)") from None
    if not isinstance(doc, dict):
        raise InputError(
            f"{p}: a map YAML is a mapping of keys (image, resolution, origin, ...), "
            f"got {_type_name(doc)}"
        )
    if "image" not in doc:
        raise InputError(f"{p}: missing key 'image'")
    if not isinstance(doc["image"], str) or not doc["image"].strip() or "\x00" in doc["image"]:
        raise InputError(f"{p}: field 'image' must be a file name, got {_short(doc['image'])}")
    res = _num(doc, "resolution", p)
    if res <= 0:
        raise InputError(f"{p}: field 'resolution' must be positive, got {doc['resolution']!r}")
    if res < limits.current().min_resolution_m:
        raise InputError(
            f"{p}: field 'resolution' is {res!r} m, below {limits.current().min_resolution_m} m "
            "(min_resolution_m; lower it with --limit min_resolution_m=R)"
        )
    if "origin" not in doc:
        raise InputError(f"{p}: missing key 'origin'")
    origin = doc["origin"]
    if not isinstance(origin, list | tuple) or len(origin) != 3:
        raise InputError(
            f"{p}: field 'origin' must be a list of 3 numbers [x, y, yaw], got {_short(origin)}"
        )
    for v in origin:
        if isinstance(v, bool) or not isinstance(v, int | float) or not _finite(v):
            raise InputError(
                f"{p}: field 'origin' must hold 3 finite numbers, got {_short(origin)}"
            )
    if max(abs(float(origin[0])), abs(float(origin[1]))) > MAX_ABS_ORIGIN_M:
        raise InputError(
            f"{p}: field 'origin' {_short(origin)} lies beyond +-{MAX_ABS_ORIGIN_M:g} m"
        )
    occ = _num(doc, "occupied_thresh", p)
    free = _num(doc, "free_thresh", p)
    for key, v in (("occupied_thresh", occ), ("free_thresh", free)):
        if not 0.0 <= v <= 1.0:
            raise InputError(f"{p}: field '{key}' must be in [0, 1], got {v!r}")
    if free >= occ:
        raise InputError(
            f"{p}: field 'free_thresh' ({free}) must be below 'occupied_thresh' ({occ})"
        )
    mode = doc.get("mode", "trinary")
    if not isinstance(mode, str) or mode not in MODES:
        raise InputError(f"{p}: field 'mode' must be one of {', '.join(MODES)}, got {_short(mode)}")
    negate = doc.get("negate", 0)
    if isinstance(negate, bool):
        neg = negate
    elif isinstance(negate, int) and negate in (0, 1):
        neg = bool(negate)
    else:
        raise InputError(f"{p}: field 'negate' must be 0, 1, true or false, got {_short(negate)}")
    image = Path(doc["image"])
    if not image.is_absolute():
        image = p.parent / image
    return {
        "image": image,
        "resolution": res,
        "origin": tuple(float(v) for v in origin),
        "negate": neg,
        "occupied_thresh": occ,
        "free_thresh": free,
        "mode": mode,
    }


_YamlLoader: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # the C parser when built


def _pnm_header(head: bytes, image: Path, where: str) -> tuple[int, int, int, int]:
    """(width, height, maxval, header length) of a PBM/PGM/PPM file, checked token by token."""
    magic = head[:2]
    names = ("width", "height") if magic in (b"P1", b"P4") else ("width", "height", "maxval")
    vals: list[int] = []
    i = 2
    n = len(head)
    while len(vals) < len(names):
        # whitespace and comments between tokens
        while i < n and (head[i : i + 1].isspace() or head[i : i + 1] == b"#"):
            if head[i : i + 1] == b"#":
                while i < n and head[i : i + 1] not in (b"\n", b"\r"):
                    i += 1
            else:
                i += 1
        j = i
        while j < n and head[j : j + 1].isdigit():
            j += 1
        name = names[len(vals)]
        if j == i:
            if i >= n:
                raise InputError(
                    f"{where}: {image} is a truncated {magic.decode()} image: the file ends at "
                    f"byte {n} inside its header, before the {name} field"
                )
            raise InputError(
                f"{where}: {image}: the {magic.decode()} header's {name} field is "
                f"{shown_bytes(head[i : i + 12])}, not a whole number"
            )
        if j - i > 10:
            raise InputError(
                f"{where}: {image}: the {magic.decode()} header's {name} field "
                f"{head[i : min(j, i + 20)].decode()} is far too large"
            )
        vals.append(int(head[i:j]))
        i = j
        if i >= n:
            raise InputError(
                f"{where}: {image} is a truncated {magic.decode()} image: the file ends at byte "
                f"{n} inside its header, in the {name} field"
            )
    if not head[i : i + 1].isspace():
        raise InputError(
            f"{where}: {image}: the {magic.decode()} header's {names[-1]} field runs into "
            f"{shown_bytes(head[i : i + 8])} (a whitespace must follow it)"
        )
    w, h = vals[0], vals[1]
    maxval = vals[2] if len(vals) > 2 else 1
    if w < 1 or h < 1:
        raise InputError(
            f"{where}: {image}: the {magic.decode()} header says {w} x {h} pixels; a map has at "
            "least one pixel"
        )
    if not 1 <= maxval <= 65535:
        raise InputError(
            f"{where}: {image}: the {magic.decode()} maxval is {maxval}; it must be 1..65535"
        )
    return w, h, maxval, i + 1


def _png_size(head: bytes, image: Path, where: str) -> tuple[int, int]:
    if len(head) < 24 or head[12:16] != b"IHDR":
        raise InputError(
            f"{where}: {image} is a truncated or broken PNG: no IHDR header chunk "
            f"(the file has {len(head)} bytes)"
        )
    w, h = struct.unpack(">II", head[16:24])
    if w < 1 or h < 1:
        raise InputError(
            f"{where}: {image}: the PNG header says {w} x {h} pixels; a map has at least one pixel"
        )
    return w, h


def _raise_pil_limit() -> None:
    """The image library refuses images above its own pixel budget; ours (checked from the
    header first) governs, so its budget is raised to ours when ours is larger."""
    lim = limits.current().max_image_pixels
    if Image.MAX_IMAGE_PIXELS is not None and lim > Image.MAX_IMAGE_PIXELS:
        Image.MAX_IMAGE_PIXELS = lim


def _check_pixels(w: int, h: int, image: Path, where: str) -> None:
    if w * h > limits.current().max_image_pixels:
        raise limits.refuse(
            f"{where}: image {image} is {w:,} x {h:,}", w * h, "max_image_pixels", "pixels"
        )


def check_image_header(image: Path, where: str) -> None:
    """Dimensions from the PNG / netpbm header checked against the ``max_image_pixels`` limit
    (and netpbm binary data against the file size) before any pixel is decoded; other formats
    by the image library's header-only open. ``where`` starts every message."""
    try:
        with open(image, "rb") as f:
            head = f.read(PNM_HEADER_MAX)
            size = os.fstat(f.fileno()).st_size
    except OSError as e:
        raise InputError(f"{where}: field 'image': cannot read {image} ({e.strerror})") from e
    if not head:
        raise InputError(f"{where}: field 'image': {image} is empty")
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        w, h = _png_size(head, image, where)
        _check_pixels(w, h, image, where)
    elif head[:1] == b"P" and head[1:2] in b"123456":
        if len(head) < 3 or not (head[2:3].isspace() or head[2:3] == b"#"):
            if len(head) < 3:
                raise InputError(
                    f"{where}: {image} is a truncated {head[:2].decode()} image: its header "
                    "ends after the magic number"
                )
            return  # not netpbm after all; the image library decides
        w, h, maxval, start = _pnm_header(head, image, where)
        _check_pixels(w, h, image, where)
        kind = head[1:2]
        if kind in b"456":
            per = {b"4": 0, b"5": 1, b"6": 3}[kind] * (2 if maxval > 255 else 1)
            need = h * ((w + 7) // 8) if kind == b"4" else w * h * per
            if size - start < need:
                raise InputError(
                    f"{where}: {image} is a truncated P{kind.decode()} image: {w} x {h} pixels "
                    f"need {need:,} bytes of pixel data, the file has {max(0, size - start):,}"
                )
    else:
        _raise_pil_limit()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", Image.DecompressionBombWarning)
                with Image.open(image) as im:  # reads the header only
                    w, h = im.size
        except Image.DecompressionBombError:
            raise limits.refuse(f"{where}: image {image}", math.inf, "max_image_pixels") from None
        except Exception:  # not an image the library knows: the caller's decoder decides
            return
        _check_pixels(w, h, image, where)


def _load_channels(
    image: Path, yaml_path: Path
) -> tuple[npt.NDArray[Any], float, npt.NDArray[Any] | None]:
    """(H, W, C) colour channels and the alpha channel (None if opaque-only) as the image's own
    integer samples, with the sample value that means 1.0."""
    try:
        exists = image.is_file()
    except (OSError, ValueError):
        exists = False
    if not exists:
        raise InputError(f"{yaml_path}: field 'image': file {image} does not exist")
    check_image_header(image, str(yaml_path))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            _raise_pil_limit()
            with Image.open(image) as opened:
                w, h = opened.size
                _check_pixels(w, h, image, str(yaml_path))
                opened.load()
                im: Image.Image = opened
                mode = im.mode
                if mode == "P":
                    im = im.convert("RGBA" if "transparency" in im.info else "RGB")
                    mode = im.mode
                if mode in ("I;16", "I;16B", "I;16L", "I"):
                    arr = np.asarray(im)
                    big = mode.startswith("I;16") or int(arr.max(initial=0)) > 255
                    return arr[:, :, None], (65535.0 if big else 255.0), None
                if mode == "1":
                    im = im.convert("L")
                    mode = "L"
                if mode == "F":
                    raise InputError(
                        f"{yaml_path}: image {image}: floating-point images are not maps"
                    )
                if mode not in ("L", "LA", "RGB", "RGBA"):
                    im = im.convert("RGBA")
                    mode = "RGBA"
                arr = np.asarray(im)
    except InputError:
        raise
    except UnidentifiedImageError as e:
        raise InputError(f"{yaml_path}: field 'image': {image} is not a readable image") from e
    except Image.DecompressionBombError:
        raise limits.refuse(
            f"{yaml_path}: image {image}", math.inf, "max_image_pixels", "pixels"
        ) from None
    except MemoryError:
        raise InputError(f"{yaml_path}: image {image} does not fit in memory") from None
    except Exception as e:  # the image library raises many kinds for damaged files
        why = exception_text(e)
        raise InputError(
            f"{yaml_path}: field 'image': cannot decode {image}: it is damaged or truncated ({why})"
        ) from None
    if arr.ndim == 2:
        return arr[:, :, None], 255.0, None
    if mode == "LA":
        return arr[:, :, :1], 255.0, arr[:, :, 1]
    if mode == "RGBA":
        return arr[:, :, :3], 255.0, arr[:, :, 3]
    return arr, 255.0, None


def decode_image(
    channels: npt.NDArray[np.float64],
    alpha: npt.NDArray[np.float64] | None,
    mode: str,
    negate: bool,
    occupied_thresh: float,
    free_thresh: float,
) -> I8Array:
    """Apply nav2's per-pixel rules to image channels (image row order kept)."""
    if mode == "trinary" and alpha is not None:
        shade = (channels.sum(axis=2) + alpha) / (channels.shape[2] + 1)
    else:
        shade = channels.mean(axis=2)
    occ = shade if negate else 1.0 - shade
    out = np.full(shade.shape, -1, dtype=np.int8)
    if mode == "trinary":
        out[occ > occupied_thresh] = 100
        out[occ < free_thresh] = 0
    elif mode == "scale":
        mid = np.rint((occ - free_thresh) / (occupied_thresh - free_thresh) * 100.0)
        out = np.clip(mid, -1, 100).astype(np.int8)
        out[occ > occupied_thresh] = 100
        out[occ < free_thresh] = 0
        if alpha is not None:
            out[alpha < 1.0] = -1
    else:  # raw
        v = np.round(shade * 255.0)
        ok = (v >= 0) & (v <= 100)
        out[ok] = v[ok].astype(np.int8)
    return out


def read_map(path: str | Path) -> MapFile:
    """Read a map_server YAML and its image into a :class:`MapFile`."""
    p = Path(path)
    params = read_yaml(p)
    raw, one, raw_alpha = _load_channels(params["image"], p)
    h, w = raw.shape[:2]
    img = np.empty((h, w), dtype=np.int8)
    # decode in blocks of rows: float temporaries stay small whatever the image size
    step = max(1, DECODE_BLOCK_PIXELS // max(1, w))
    for r0 in range(0, h, step):
        r1 = min(h, r0 + step)
        img[r0:r1] = decode_image(
            raw[r0:r1].astype(np.float64) / one,
            None if raw_alpha is None else raw_alpha[r0:r1].astype(np.float64) / one,
            params["mode"],
            params["negate"],
            params["occupied_thresh"],
            params["free_thresh"],
        )
    del raw, raw_alpha
    data = np.ascontiguousarray(img[::-1])
    h, w = data.shape
    spec = GridSpec(params["resolution"], w, h, params["origin"])
    return MapFile(
        spec=spec,
        data=data,
        mode=params["mode"],
        negate=params["negate"],
        occupied_thresh=params["occupied_thresh"],
        free_thresh=params["free_thresh"],
        yaml_path=p,
        image_path=params["image"],
    )


def encode_image(
    data: I8Array, mode: str, occupied_thresh: float, free_thresh: float
) -> Image.Image:
    """Image (top row = highest y) of int8 map data as nav2's map_saver writes it."""
    d = np.asarray(data, dtype=np.int16)[::-1]
    unknown = (d < 0) | (d > 100)
    if mode == "trinary":
        free_i = math.floor(free_thresh * 100 + 0.5)
        occ_i = math.floor(occupied_thresh * 100 + 0.5)
        px = np.full(d.shape, 205, dtype=np.uint8)
        px[(d <= free_i) & ~unknown] = 254
        px[(d >= occ_i) & ~unknown] = 0
        return Image.fromarray(px, mode="L")
    if mode == "scale":
        grey = np.rint((100.0 - np.clip(d, 0, 100)) / 100.0 * 255.0).astype(np.uint8)
        grey[unknown] = 128
        alpha = np.where(unknown, 0, 255).astype(np.uint8)
        return Image.fromarray(np.stack([grey, alpha], axis=2), mode="LA")
    if mode == "raw":
        px = np.where(unknown, 255, d).astype(np.uint8)
        return Image.fromarray(px, mode="L")
    raise InputError(f"unknown map mode {mode!r} (expected one of {', '.join(MODES)})")


def write_map(
    path: str | Path,
    data: npt.ArrayLike,
    spec: GridSpec,
    mode: str = "trinary",
    occupied_thresh: float = SAVE_OCCUPIED_THRESH,
    free_thresh: float = SAVE_FREE_THRESH,
    image_format: str | None = None,
) -> Path:
    """Write ``data`` ([iy, ix] int8, row 0 at the origin) as YAML + image next to it.

    The image takes the YAML's stem; its format is PGM for trinary and raw, PNG for scale
    (it needs alpha), unless ``image_format`` ("pgm" or "png") says otherwise.
    Returns the YAML path.
    """
    if mode not in MODES:
        raise InputError(f"unknown map mode {mode!r} (expected one of {', '.join(MODES)})")
    if not (0.0 <= free_thresh < occupied_thresh <= 1.0):
        raise InputError(
            f"thresholds must satisfy 0 <= free ({free_thresh}) < occupied ({occupied_thresh}) <= 1"
        )
    arr = np.asarray(data)
    if arr.shape != spec.shape:
        raise InputError(f"map data shape {arr.shape} does not match the spec {spec.shape}")
    fmt = image_format or ("png" if mode == "scale" else "pgm")
    if fmt not in ("pgm", "png"):
        raise InputError(f"image format must be pgm or png, got {fmt!r}")
    if fmt == "pgm" and mode == "scale":
        raise InputError("scale mode needs alpha for unknown cells: write it as png")
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    image_path = p.with_suffix("." + fmt)
    img = encode_image(
        arr.astype(np.int16).astype(np.int8) if arr.dtype != np.int8 else arr,
        mode,
        occupied_thresh,
        free_thresh,
    )
    img.save(image_path, format="PPM" if fmt == "pgm" else "PNG")
    ox, oy, oyaw = spec.origin
    yaml_free = min(free_thresh, TRINARY_YAML_FREE_THRESH) if mode == "trinary" else free_thresh
    text = (
        f"image: {image_path.name}\n"
        f"mode: {mode}\n"
        f"resolution: {spec.resolution!r}\n"
        f"origin: [{ox!r}, {oy!r}, {oyaw!r}]\n"
        f"negate: 0\n"
        f"occupied_thresh: {occupied_thresh!r}\n"
        f"free_thresh: {yaml_free!r}\n"
    )
    p.write_text(text)
    return p
