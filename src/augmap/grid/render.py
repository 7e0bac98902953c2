"""Pictures of map layers for people to look at (PNG), with overlays later issues reuse.

Layers are drawn with the map's +y up (image row 0 = highest y). Colours: unknown grey, free
white, occupied black; graded values in between. Overlays (paths, poses, polygons, labels) are
given in map-frame metres and drawn on an image scaled up by an integer factor.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt
from PIL import Image, ImageDraw, ImageFont

from augmap.grid.spec import GridSpec

RGB = tuple[int, int, int]
UNKNOWN_RGB: RGB = (205, 205, 205)


def layer_rgb(data: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """(H, W, 3) uint8 in map orientation ([iy, ix], row 0 at the origin) from ROS int8 values."""
    d = np.asarray(data).astype(np.int16)
    grey = np.rint(255.0 - np.clip(d, 0, 100) * 2.55).astype(np.uint8)
    rgb = np.repeat(grey[:, :, None], 3, axis=2)
    rgb[(d < 0) | (d > 100)] = UNKNOWN_RGB
    return rgb


def costmap_rgb(cost: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """(H, W, 3) picture of a nav2 costmap (uint8): free white, graded magenta, lethal black."""
    c = np.asarray(cost).astype(np.int16)
    rgb = np.full((*c.shape, 3), 255, dtype=np.uint8)
    graded = (c >= 1) & (c <= 252)
    t = np.clip(c / 252.0, 0, 1)
    rgb[graded, 0] = (255 - 90 * t[graded]).astype(np.uint8)
    rgb[graded, 1] = (255 - 235 * t[graded]).astype(np.uint8)
    rgb[graded, 2] = (255 - 40 * t[graded]).astype(np.uint8)
    rgb[c == 253] = (120, 0, 140)
    rgb[c == 254] = (0, 0, 0)
    rgb[c == 255] = UNKNOWN_RGB
    return rgb


def _font(size: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # older pillow
        return ImageFont.load_default()


class MapPicture:
    """A picture of a grid with overlays in map-frame metres.

    Example::

        pic = MapPicture(spec, layer_rgb(data), scale=2)
        pic.path(points, colour=(0, 120, 255)); pic.pose(x, y, yaw); pic.save("map.png")
    """

    def __init__(
        self, spec: GridSpec, rgb: npt.NDArray[np.uint8], scale: int | None = None
    ) -> None:
        if rgb.shape[:2] != spec.shape:
            raise ValueError(f"picture shape {rgb.shape[:2]} != spec shape {spec.shape}")
        if scale is None:
            longest = max(spec.width, spec.height, 1)
            scale = max(1, min(8, 800 // longest))
        self.spec = spec
        self.scale = int(scale)
        img = Image.fromarray(np.ascontiguousarray(rgb[::-1]), mode="RGB")
        if self.scale != 1:
            img = img.resize(
                (spec.width * self.scale, spec.height * self.scale), Image.Resampling.NEAREST
            )
        self.image = img
        self.draw = ImageDraw.Draw(img)

    @staticmethod
    def of_layer(spec: GridSpec, data: npt.ArrayLike, scale: int | None = None) -> MapPicture:
        return MapPicture(spec, layer_rgb(data), scale)

    def to_px(self, xy: npt.ArrayLike) -> list[tuple[float, float]]:
        """Map-frame metres (N, 2) -> image pixel coordinates."""
        g = self.spec.world_to_grid(xy)
        px = g[:, 0] * self.scale
        py = (self.spec.height - g[:, 1]) * self.scale
        return list(zip(px.tolist(), py.tolist(), strict=True))

    def tint(self, mask: npt.ArrayLike, colour: RGB, alpha: float = 0.5) -> None:
        """Blend a colour over the cells where ``mask[iy, ix]`` is true."""
        m = np.asarray(mask, dtype=bool)[::-1]
        if self.scale != 1:
            m = np.repeat(np.repeat(m, self.scale, axis=0), self.scale, axis=1)
        arr = np.asarray(self.image).astype(np.float32)
        arr[m] = arr[m] * (1 - alpha) + np.asarray(colour, dtype=np.float32) * alpha
        self.image = Image.fromarray(arr.astype(np.uint8), mode="RGB")
        self.draw = ImageDraw.Draw(self.image)

    def path(self, points: npt.ArrayLike, colour: RGB = (0, 110, 255), width: int = 2) -> None:
        pts = self.to_px(points)
        if len(pts) >= 2:
            self.draw.line(pts, fill=colour, width=width)
        elif pts:
            self.point(np.asarray(points).reshape(-1, 2)[0], colour)

    def point(
        self, xy: Sequence[float] | npt.ArrayLike, colour: RGB = (255, 0, 0), radius: float = 3
    ) -> None:
        ((px, py),) = self.to_px(np.asarray(xy, dtype=float).reshape(1, 2))
        self.draw.ellipse([px - radius, py - radius, px + radius, py + radius], fill=colour)

    def pose(
        self,
        x: float,
        y: float,
        yaw: float,
        colour: RGB = (220, 0, 0),
        length_m: float | None = None,
    ) -> None:
        """An arrow at (x, y) pointing along yaw."""
        length = length_m if length_m is not None else max(0.3, 8 * self.spec.resolution)
        tip = (x + length * math.cos(yaw), y + length * math.sin(yaw))
        p0, p1 = self.to_px([[x, y], tip])
        self.draw.line([p0, p1], fill=colour, width=2)
        r = 3
        self.draw.ellipse([p0[0] - r, p0[1] - r, p0[0] + r, p0[1] + r], outline=colour, width=2)

    def polygon(
        self,
        points: npt.ArrayLike,
        outline: RGB = (255, 140, 0),
        fill: RGB | None = None,
        width: int = 2,
    ) -> None:
        pts = self.to_px(points)
        if len(pts) >= 3:
            self.draw.polygon(pts, outline=outline, fill=fill, width=width)

    def text(
        self,
        xy: Sequence[float] | npt.ArrayLike,
        label: str,
        colour: RGB = (20, 20, 160),
        size: int = 12,
    ) -> None:
        ((px, py),) = self.to_px(np.asarray(xy, dtype=float).reshape(1, 2))
        self.draw.text((px + 3, py - size - 2), label, fill=colour, font=_font(size))

    def title(self, label: str, size: int = 14) -> None:
        self.draw.rectangle([0, 0, 8 + size * 0.6 * len(label), size + 8], fill=(255, 255, 255))
        self.draw.text((4, 2), label, fill=(0, 0, 0), font=_font(size))

    def save(self, path: str | Path) -> Path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        self.image.save(p, format="PNG")
        return p


def save_layer_png(
    path: str | Path, spec: GridSpec, data: npt.ArrayLike, title: str | None = None
) -> Path:
    """Write the plain picture of an int8 layer."""
    pic = MapPicture.of_layer(spec, data)
    if title:
        pic.title(title)
    return pic.save(path)
