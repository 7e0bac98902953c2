"""Pinhole camera intrinsics and depth-to-colour alignment.

Frames: a camera's optical frame is z forward, x right, y down (REP 103 ``*_optical_frame``);
pixel (u, v) has u along x (columns) and v along y (rows), pixel centres at integer coordinates,
as OpenCV and the RealSense SDK use them.

Depth images are float32 metres, (H, W), with 0 (or NaN) marking an invalid pixel. Alignment
implements the paper's eq. 1, p_rgb = K_rgb (R K_d^-1 p_d + t): each depth pixel is
back-projected, moved into the colour camera and re-projected; where several depth pixels land
on one colour pixel the nearest wins (z-buffer); colour pixels nothing lands on stay invalid.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from numba import njit

from augmap import limits
from augmap.errors import InputError
from augmap.typing import F32Array, FloatArray

Splat = Literal["pixel", "point"]


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """A pinhole camera: focal lengths and principal point in pixels, image size.

    Attributes:
        fx, fy: focal lengths (pixels).
        cx, cy: principal point (pixels; the centre of the top-left pixel is (0, 0)).
        width, height: image size (pixels).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("fx", "fy"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"intrinsics field {name} must be a positive number, got {v!r}")
            object.__setattr__(self, name, v)
        for name in ("cx", "cy"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise InputError(f"intrinsics field {name} must be finite, got {v!r}")
            object.__setattr__(self, name, v)
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, float) and not math.isfinite(v):
                raise InputError(f"intrinsics field {name} must be a positive integer, got {v!r}")
            if int(v) != v or int(v) <= 0:
                raise InputError(f"intrinsics field {name} must be a positive integer, got {v!r}")
            object.__setattr__(self, name, int(v))
        if self.width * self.height > limits.current().max_image_pixels:
            raise limits.refuse(
                f"intrinsics of a {self.width:,} x {self.height:,} camera",
                self.width * self.height,
                "max_image_pixels",
                "pixels",
            )

    # -- construction -----------------------------------------------------------------------------
    @staticmethod
    def from_fov(
        hfov: float, width: int, height: int, vfov: float | None = None, degrees: bool = True
    ) -> Intrinsics:
        """From the horizontal (and optionally vertical) field of view and the image size.

        Without ``vfov`` the pixels are square (fy = fx). The principal point is the image centre
        ((W - 1) / 2, (H - 1) / 2).
        """
        h = math.radians(hfov) if degrees else float(hfov)
        if not 0.0 < h < math.pi:
            raise InputError(f"horizontal field of view must be in (0, 180) degrees, got {hfov!r}")
        fx = (width / 2.0) / math.tan(h / 2.0)
        if vfov is None:
            fy = fx
        else:
            v = math.radians(vfov) if degrees else float(vfov)
            if not 0.0 < v < math.pi:
                raise InputError(
                    f"vertical field of view must be in (0, 180) degrees, got {vfov!r}"
                )
            fy = (height / 2.0) / math.tan(v / 2.0)
        return Intrinsics(fx, fy, (width - 1) / 2.0, (height - 1) / 2.0, width, height)

    @staticmethod
    def from_matrix(k: npt.ArrayLike, width: int, height: int) -> Intrinsics:
        """From a 3x3 camera matrix K."""
        m = np.asarray(k, dtype=np.float64).reshape(3, 3)
        return Intrinsics(m[0, 0], m[1, 1], m[0, 2], m[1, 2], width, height)

    @staticmethod
    def from_file(path: str | Path, width: int = 640, height: int = 480) -> Intrinsics:
        """Read intrinsics from a file.

        Accepted: a 3x3 matrix as text (the 7-Scenes ``camera-intrinsics.txt``), or JSON/YAML with
        ``fx, fy, cx, cy`` (and ``width, height``; ``image_width/image_height`` or a ROS
        ``camera_info`` style ``K``/``k`` list of 9 numbers are also read). ``width``/``height``
        are used when the file does not give a size.
        """
        p = Path(path)
        if not p.is_file():
            raise InputError(f"{p}: intrinsics file does not exist")
        size = p.stat().st_size
        if size > INTRINSICS_MAX_BYTES:
            raise InputError(f"{p}: {size:,} bytes, too large to be an intrinsics file")
        raw = p.read_bytes()
        from augmap.streams import check_text_head

        check_text_head(p, raw, "an intrinsics file (text)")
        text = raw.decode("utf-8", errors="replace")
        if not text.strip():
            raise InputError(f"{p}: the intrinsics file is empty")
        if p.suffix.lower() in (".json", ".yaml", ".yml"):
            import yaml

            try:
                doc = json.loads(text) if p.suffix.lower() == ".json" else yaml.safe_load(text)
            except (ValueError, yaml.YAMLError) as e:
                why = " ".join(str(e).split())
                raise InputError(f"{p}: cannot parse intrinsics: {why}") from e
            except RecursionError:
                raise InputError(f"{p}: cannot parse intrinsics: nested too deeply") from None
            if not isinstance(doc, dict):
                raise InputError(f"{p}: intrinsics must be a mapping, got {type(doc).__name__}")
            return _intrinsics_from_mapping(doc, p, width, height)
        rows = []
        for lineno, line in enumerate(text.splitlines(), start=1):
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            try:
                rows.append([float(v) for v in s.replace(",", " ").split()])
            except ValueError as e:
                raise InputError(
                    f"{p}:{lineno}: not a number in intrinsics matrix row {s!r}"
                ) from e
        if len(rows) != 3 or any(len(r) != 3 for r in rows):
            raise InputError(
                f"{p}: expected a 3x3 camera matrix, got rows of lengths {[len(r) for r in rows]}"
            )
        try:
            return Intrinsics.from_matrix(rows, width, height)
        except InputError as e:  # a value out of range: the message names the file too
            raise type(e)(f"{p}: {e}") from None

    # -- properties -------------------------------------------------------------------------------
    @property
    def K(self) -> FloatArray:
        """The 3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def shape(self) -> tuple[int, int]:
        """Numpy shape of an image: (height, width)."""
        return (self.height, self.width)

    @property
    def hfov(self) -> float:
        """Horizontal field of view (radians)."""
        return 2.0 * math.atan(self.width / (2.0 * self.fx))

    @property
    def vfov(self) -> float:
        """Vertical field of view (radians)."""
        return 2.0 * math.atan(self.height / (2.0 * self.fy))

    def scaled(self, width: int, height: int) -> Intrinsics:
        """The same camera at another resolution (pixel-centre convention kept)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            self.fx * sx,
            self.fy * sy,
            (self.cx + 0.5) * sx - 0.5,
            (self.cy + 0.5) * sy - 0.5,
            width,
            height,
        )

    def from_one_based(self) -> Intrinsics:
        """The same camera for 0-based pixel indices, from a 1-based calibration (MATLAB's
        Camera Calibrator and toolboxes, as in SUN RGB-D and NYU Depth v2): ``cx - 1``,
        ``cy - 1``. augmap indexes pixels from 0 with the centre of pixel (0, 0) at (0, 0)."""
        return Intrinsics(self.fx, self.fy, self.cx - 1.0, self.cy - 1.0, self.width, self.height)

    def to_dict(self) -> dict[str, float | int]:
        """The intrinsics as a JSON object."""
        return {
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "width": self.width,
            "height": self.height,
        }


INTRINSICS_MAX_BYTES = 1 << 20  # a camera_info YAML is a few KB


def _intrinsics_from_mapping(doc: dict[str, Any], p: Path, width: int, height: int) -> Intrinsics:
    w = doc.get("width", doc.get("image_width", width))
    h = doc.get("height", doc.get("image_height", height))
    kk = doc.get("K", doc.get("k"))
    if isinstance(kk, dict) and "data" in kk:  # ROS camera_info YAML (camera_calibration output)
        kk = kk["data"]
    if kk is None:
        kk = doc.get("camera_matrix")
        if isinstance(kk, dict):
            kk = kk.get("data")
    try:
        if kk is not None:
            vals = [float(v) for v in kk]
            if len(vals) != 9:
                raise InputError(f"{p}: field K must have 9 numbers, got {len(vals)}")
            return Intrinsics(vals[0], vals[4], vals[2], vals[5], int(w), int(h))
        missing = [k for k in ("fx", "fy", "cx", "cy") if k not in doc]
        if missing:
            raise InputError(f"{p}: the intrinsics lack {', '.join(missing)}")
        return Intrinsics(
            float(doc["fx"]),
            float(doc["fy"]),
            float(doc["cx"]),
            float(doc["cy"]),
            int(w),
            int(h),
        )
    except (TypeError, ValueError, OverflowError) as e:
        if isinstance(e, InputError):  # named here unless it names the file already
            msg = str(e)
            raise type(e)(msg if msg.startswith(f"{p}: ") else f"{p}: {msg}") from None
        raise InputError(f"{p}: an intrinsics value is not a number ({e})") from e


# -------------------------------------------------------------------------------------------------
# depth helpers


def depth_from_millimetres(
    raw: npt.ArrayLike, invalid: int = 65535, scale: float = 0.001
) -> F32Array:
    """A 16-bit depth image (millimetres; 0 and ``invalid`` mean no reading) -> float32 metres."""
    a = np.asarray(raw)
    d = a.astype(np.float32) * np.float32(scale)
    d[(a == 0) | (a == invalid)] = 0.0
    return d


def valid_depth(depth: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """Pixels holding a depth reading (finite and > 0)."""
    d = np.asarray(depth)
    return np.isfinite(d) & (d > 0)


def backproject(depth: npt.ArrayLike, intr: Intrinsics) -> FloatArray:
    """(H, W) depth -> (H, W, 3) points in the optical frame (invalid pixels give NaN)."""
    d = np.asarray(depth, dtype=np.float64)
    if d.shape != intr.shape:
        raise InputError(f"depth image shape {d.shape} != intrinsics image shape {intr.shape}")
    d = np.where(valid_depth(d), d, np.nan)
    u = np.arange(intr.width, dtype=np.float64)
    v = np.arange(intr.height, dtype=np.float64)
    out = np.empty((*d.shape, 3))
    out[..., 0] = (u[None, :] - intr.cx) / intr.fx * d
    out[..., 1] = (v[:, None] - intr.cy) / intr.fy * d
    out[..., 2] = d
    return out


# -------------------------------------------------------------------------------------------------
# alignment


@njit(cache=True, error_model="numpy")
def _align_kernel(
    depth: npt.NDArray[np.float32],
    kd: npt.NDArray[np.float64],
    kc: npt.NDArray[np.float64],
    rt: npt.NDArray[np.float64],
    out: npt.NDArray[np.float32],
    pixel: bool,
) -> int:
    """z-buffered forward warp of depth pixels into the colour image; returns the number of
    depth pixels that landed in it.

    A depth pixel (u, v) at depth z is the point z * (R [x_u, y_v, 1]) + t with x_u = (u - cx)
    / fx; R's column terms are precomputed per column and per row. With ``pixel`` its two
    extreme corners (u -/+ 0.5, v -/+ 0.5) are projected and the colour pixels between them
    filled, as the RealSense SDK's align does; otherwise only the centre is (both "corners"
    are then the centre: the same footprint and depth, (zc + zc) / 2 = zc exactly).

    Each row is done in two passes: the projections of all its pixels (branch-free, so the
    compiler vectorises it; invalid pixels compute garbage that the flag drops), then the
    z-buffered writes. The nearest depth wins (a min over every write, so the order of the
    writes does not matter); footprints of up to 2 x 2 colour pixels (equal or lower colour
    resolution) are written without branches.
    """
    hd, wd = depth.shape
    hc, wc = out.shape
    fxd, fyd, cxd, cyd = kd[0], kd[1], kd[2], kd[3]
    fxc, fyc, cxc, cyc = kc[0], kc[1], kc[2], kc[3]
    half = 0.5 if pixel else 0.0
    # column terms of the left (0..2) and right (3..5) corner, row terms of top and bottom
    col = np.empty((6, wd))
    row = np.empty((hd, 6))
    for k in range(2):
        off = -half if k == 0 else half
        for u in range(wd):
            a = (u + off - cxd) / fxd
            for i in range(3):
                col[3 * k + i, u] = a * rt[i, 0]
        for v in range(hd):
            b = (v + off - cyd) / fyd
            for i in range(3):
                row[v, 3 * k + i] = b * rt[i, 1] + rt[i, 2]
    c0x, c0y, c0z = col[0], col[1], col[2]
    c1x, c1y, c1z = col[3], col[4], col[5]
    t0, t1, t2 = rt[0, 3], rt[1, 3], rt[2, 3]
    n = 0
    shrink = 1e-6 if pixel else 0.0
    fwc = float(wc)
    fhc = float(hc)
    inf32 = np.float32(np.inf)
    a_fu0 = np.empty(wd)
    a_fv0 = np.empty(wd)
    a_fu1 = np.empty(wd)
    a_fv1 = np.empty(wd)
    a_zf = np.empty(wd)
    a_ok = np.empty(wd, dtype=np.bool_)
    for v in range(hd):
        rx0, ry0, rz0 = row[v, 0], row[v, 1], row[v, 2]
        rx1, ry1, rz1 = row[v, 3], row[v, 4], row[v, 5]
        drow = depth[v]
        for u in range(wd):
            z = np.float64(drow[u])
            zc = z * (c0z[u] + rz0) + t2
            zc1 = z * (c1z[u] + rz1) + t2
            iz = 1.0 / zc
            iz1 = 1.0 / zc1
            a_fu0[u] = fxc * (z * (c0x[u] + rx0) + t0) * iz + cxc + 0.5
            a_fv0[u] = fyc * (z * (c0y[u] + ry0) + t1) * iz + cyc + 0.5
            a_fu1[u] = fxc * (z * (c1x[u] + rx1) + t0) * iz1 + cxc + 0.5
            a_fv1[u] = fyc * (z * (c1y[u] + ry1) + t1) * iz1 + cyc + 0.5
            a_zf[u] = (zc + zc1) / 2
            a_ok[u] = (z > 0.0) & (z < np.inf) & (zc > 0.0) & (zc1 > 0.0)
        for u in range(wd):
            if not a_ok[u]:
                continue
            fu0, fu1, fv0, fv1 = a_fu0[u], a_fu1[u], a_fv0[u], a_fv1[u]
            # the footprint [fumin, fumax) shrunk by a hair so that a pixel whose corners land
            # exactly on pixel borders covers one pixel, not its neighbours too (float rounding)
            fumin = min(fu0, fu1) + shrink
            fumax = max(fu0, fu1) - shrink
            fvmin = min(fv0, fv1) + shrink
            fvmax = max(fv0, fv1) - shrink
            if fumax < 0.0 or fvmax < 0.0 or fumin >= fwc or fvmin >= fhc:
                continue
            zf = np.float32(a_zf[u])
            umin = max(int(math.floor(fumin)), 0)
            vmin = max(int(math.floor(fvmin)), 0)
            umax = min(int(math.floor(max(fumax, fumin))), wc - 1)
            vmax = min(int(math.floor(max(fvmax, fvmin))), hc - 1)
            n += 1
            if umax - umin <= 1 and vmax - vmin <= 1:
                # the four corners of the (1..2) x (1..2) block; a repeated one is the same min
                c = out[vmin, umin]
                out[vmin, umin] = min(c if c != 0.0 else inf32, zf)
                c = out[vmin, umax]
                out[vmin, umax] = min(c if c != 0.0 else inf32, zf)
                c = out[vmax, umin]
                out[vmax, umin] = min(c if c != 0.0 else inf32, zf)
                c = out[vmax, umax]
                out[vmax, umax] = min(c if c != 0.0 else inf32, zf)
            else:
                for iv in range(vmin, vmax + 1):
                    for iu in range(umin, umax + 1):
                        c = out[iv, iu]
                        if c == 0.0 or zf < c:
                            out[iv, iu] = zf
    return n


def align_depth_to_color(
    depth: npt.ArrayLike,
    depth_intrinsics: Intrinsics,
    color_intrinsics: Intrinsics,
    color_from_depth: npt.ArrayLike | None = None,
    splat: Splat = "pixel",
    out: F32Array | None = None,
) -> F32Array:
    """Re-project a depth image into the colour camera (the paper's eq. 1), z-buffered.

    Args:
        depth: (Hd, Wd) float32 metres; 0 or NaN are invalid.
        depth_intrinsics: the depth camera (its size must match ``depth``).
        color_intrinsics: the colour camera; the output has its size.
        color_from_depth: 4x4 transform taking depth-optical-frame points into the colour optical
            frame ([R | t], metres); identity when None.
        splat: "pixel" fills the colour pixels covered by each depth pixel's footprint (its two
            corners projected, as the RealSense SDK does), so equal-resolution cameras leave no
            rounding holes; "point" writes only the pixel the depth pixel's centre lands on.

    Returns:
        (Hc, Wc) float32 depth in metres along the colour camera's z axis; 0 where nothing landed
        (occlusion shadows and the border stay invalid). The nearest surface wins.
    """
    d = np.asarray(depth)
    if d.ndim != 2 or d.shape != depth_intrinsics.shape:
        raise InputError(
            f"depth image shape {d.shape} != depth intrinsics shape {depth_intrinsics.shape}"
        )
    if splat not in ("pixel", "point"):
        raise InputError(f"splat must be 'pixel' or 'point', got {splat!r}")
    rt = np.eye(4) if color_from_depth is None else np.asarray(color_from_depth, dtype=np.float64)
    if rt.shape != (4, 4) or not np.isfinite(rt).all():
        raise InputError(f"color_from_depth must be a finite 4x4 matrix, got shape {rt.shape}")
    if out is None:
        out = np.zeros(color_intrinsics.shape, dtype=np.float32)
    else:
        if (
            out.shape != color_intrinsics.shape
            or out.dtype != np.float32
            or not out.flags.c_contiguous
            or not out.flags.writeable
        ):
            raise InputError(
                f"out must be a writeable C-contiguous float32 array of shape "
                f"{color_intrinsics.shape}, got {out.dtype} {out.shape}"
            )
        out.fill(0.0)
    ki = depth_intrinsics
    kc = color_intrinsics
    _align_kernel(
        np.ascontiguousarray(d, dtype=np.float32),
        np.array([ki.fx, ki.fy, ki.cx, ki.cy]),
        np.array([kc.fx, kc.fy, kc.cx, kc.cy]),
        np.ascontiguousarray(rt),
        out,
        splat == "pixel",
    )
    return out


def align_depth_to_color_numpy(
    depth: npt.ArrayLike,
    depth_intrinsics: Intrinsics,
    color_intrinsics: Intrinsics,
    color_from_depth: npt.ArrayLike | None = None,
) -> F32Array:
    """Pure-numpy centre-point alignment (``splat="point"``); the reference the kernel is checked
    against and the benchmark's peer."""
    d = np.asarray(depth, dtype=np.float64)
    rt = np.eye(4) if color_from_depth is None else np.asarray(color_from_depth, dtype=np.float64)
    pts = backproject(d, depth_intrinsics).reshape(-1, 3)
    ok = np.isfinite(pts[:, 2])
    pts = pts[ok] @ rt[:3, :3].T + rt[:3, 3]
    pts = pts[pts[:, 2] > 0]
    kc = color_intrinsics
    iu = np.floor(kc.fx * pts[:, 0] / pts[:, 2] + kc.cx + 0.5).astype(np.int64)
    iv = np.floor(kc.fy * pts[:, 1] / pts[:, 2] + kc.cy + 0.5).astype(np.int64)
    inside = (iu >= 0) & (iu < kc.width) & (iv >= 0) & (iv < kc.height)
    flat = iv[inside] * kc.width + iu[inside]
    z = pts[inside, 2].astype(np.float32)
    out = np.full(kc.width * kc.height, np.inf, dtype=np.float32)
    np.minimum.at(out, flat, z)
    out[~np.isfinite(out)] = 0.0
    return out.reshape(kc.shape)
