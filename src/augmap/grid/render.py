"""Pictures of map layers for people to look at, with a title, legend, scale bar and metre axes.

Layers are drawn with the map's +y up (image row 0 = highest y). Colours: free white, occupied
black, graded values in between, unknown a blue-grey that no graded value takes (so free and
unknown never look alike). Overlays (paths, poses, polygons, labels) are given in map-frame
metres and drawn on an image scaled up by an integer factor; labels are placed where they do not
cover one another and stay inside the picture.

:meth:`MapPicture.save` writes the decorated picture (matplotlib): the map with metre ticks, a
scale bar, the map origin marked, a title and a legend beside the map (never over it), in the
format the file's suffix names (PNG, JPEG, PDF or SVG). :meth:`MapPicture.png_bytes` gives the
bare map image (what the web editor draws under its own overlays).
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
from PIL import Image, ImageDraw, ImageFont

if TYPE_CHECKING:
    from matplotlib.figure import Figure

from augmap.errors import InputError
from augmap.grid.spec import GridSpec

RGB = tuple[int, int, int]
FREE_RGB: RGB = (255, 255, 255)
OCCUPIED_RGB: RGB = (0, 0, 0)
UNKNOWN_RGB: RGB = (176, 190, 208)  # blue-grey: not on the free-occupied grey ramp
INSCRIBED_RGB: RGB = (120, 0, 140)
KEEPOUT_RGB: RGB = (200, 0, 200)  # the tint of keep-out zones
PICTURE_SUFFIXES = {".png": "PNG", ".jpg": "JPEG", ".jpeg": "JPEG", ".pdf": "PDF", ".svg": "SVG"}


@dataclass(frozen=True, slots=True)
class LegendItem:
    """One legend entry: a label and how it is drawn (``patch``, ``line`` or ``marker``)."""

    label: str
    colour: RGB
    kind: str = "patch"


OCCUPANCY_LEGEND = (
    LegendItem("free", FREE_RGB),
    LegendItem("occupied", OCCUPIED_RGB),
    LegendItem("unknown", UNKNOWN_RGB),
)
COSTMAP_LEGEND = (
    LegendItem("free (0)", FREE_RGB),
    LegendItem("inflated (1-252)", (210, 90, 230)),
    LegendItem("inscribed (253)", INSCRIBED_RGB),
    LegendItem("lethal (254)", OCCUPIED_RGB),
    LegendItem("unknown (255)", UNKNOWN_RGB),
)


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
    rgb[c == 253] = INSCRIBED_RGB
    rgb[c == 254] = OCCUPIED_RGB
    rgb[c == 255] = UNKNOWN_RGB
    return rgb


def _font(size: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # older pillow
        return ImageFont.load_default()


def nice_length(span_m: float) -> float:
    """A round scale-bar length (1, 2 or 5 x 10^k m) of about a fifth of ``span_m``."""
    target = max(span_m, 1e-9) / 5.0
    k = math.floor(math.log10(target))
    for m in (5.0, 2.0, 1.0):
        if m * 10**k <= target:
            return float(m * 10.0**k)
    return 10.0**k


def picture_format(path: str | Path) -> str:
    """The image format a file's suffix names, or InputError naming the suffixes known."""
    suffix = Path(path).suffix.lower()
    if suffix not in PICTURE_SUFFIXES:
        raise InputError(
            f"{path}: cannot write a picture with suffix {suffix or '(none)'!r}; use one of "
            f"{', '.join(sorted(PICTURE_SUFFIXES))}"
        )
    return PICTURE_SUFFIXES[suffix]


def _boxes_overlap(
    a: tuple[float, float, float, float], b: tuple[float, float, float, float]
) -> bool:
    return not (a[2] <= b[0] or b[2] <= a[0] or a[3] <= b[1] or b[3] <= a[1])


class MapPicture:
    """A picture of a grid with overlays in map-frame metres.

    Example::

        pic = MapPicture(spec, layer_rgb(data), legend=OCCUPANCY_LEGEND)
        pic.path(points, colour=(0, 120, 255), label="trajectory")
        pic.pose(x, y, yaw, label="robot"); pic.title("robot map"); pic.save("map.png")

    Overlays given a ``label`` appear in the legend (once per label).
    """

    def __init__(
        self,
        spec: GridSpec,
        rgb: npt.NDArray[np.uint8],
        scale: int | None = None,
        legend: Sequence[LegendItem] = (),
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
        self.legend: list[LegendItem] = list(legend)
        self._title = ""
        self._labels: list[tuple[float, float, float, float]] = []

    @staticmethod
    def of_layer(spec: GridSpec, data: npt.ArrayLike, scale: int | None = None) -> MapPicture:
        """An occupancy layer (ROS int8 values) with the free / occupied / unknown legend."""
        return MapPicture(spec, layer_rgb(data), scale, OCCUPANCY_LEGEND)

    @staticmethod
    def of_costmap(spec: GridSpec, cost: npt.ArrayLike, scale: int | None = None) -> MapPicture:
        """A nav2 costmap (uint8) with the cost legend."""
        return MapPicture(spec, costmap_rgb(cost), scale, COSTMAP_LEGEND)

    def add_legend(self, label: str | None, colour: RGB, kind: str = "patch") -> None:
        """A legend entry (ignored when ``label`` is empty or already there)."""
        if label and all(item.label != label for item in self.legend):
            self.legend.append(LegendItem(label, tuple(int(c) for c in colour), kind))  # type: ignore[arg-type]

    def to_px(self, xy: npt.ArrayLike) -> list[tuple[float, float]]:
        """Map-frame metres (N, 2) -> image pixel coordinates."""
        g = self.spec.world_to_grid(xy)
        px = g[:, 0] * self.scale
        py = (self.spec.height - g[:, 1]) * self.scale
        return list(zip(px.tolist(), py.tolist(), strict=True))

    def tint(
        self, mask: npt.ArrayLike, colour: RGB, alpha: float = 0.5, label: str | None = None
    ) -> None:
        """Blend a colour over the cells where ``mask[iy, ix]`` is true."""
        m = np.asarray(mask, dtype=bool)[::-1]
        if self.scale != 1:
            m = np.repeat(np.repeat(m, self.scale, axis=0), self.scale, axis=1)
        arr = np.asarray(self.image).astype(np.float32)
        arr[m] = arr[m] * (1 - alpha) + np.asarray(colour, dtype=np.float32) * alpha
        self.image = Image.fromarray(arr.astype(np.uint8), mode="RGB")
        self.draw = ImageDraw.Draw(self.image)
        blend = tuple(int(255 * (1 - alpha) + c * alpha) for c in colour)
        self.add_legend(label, blend, "patch")  # type: ignore[arg-type]

    def path(
        self,
        points: npt.ArrayLike,
        colour: RGB = (0, 110, 255),
        width: int = 2,
        label: str | None = None,
    ) -> None:
        """A polyline through map-frame points."""
        pts = self.to_px(points)
        if len(pts) >= 2:
            self.draw.line(pts, fill=colour, width=width)
        elif pts:
            self.point(np.asarray(points).reshape(-1, 2)[0], colour)
        self.add_legend(label, colour, "line")

    def point(
        self,
        xy: Sequence[float] | npt.ArrayLike,
        colour: RGB = (255, 0, 0),
        radius: float = 3,
        label: str | None = None,
    ) -> None:
        """A filled dot."""
        ((px, py),) = self.to_px(np.asarray(xy, dtype=float).reshape(1, 2))
        self.draw.ellipse([px - radius, py - radius, px + radius, py + radius], fill=colour)
        self.add_legend(label, colour, "marker")

    def pose(
        self,
        x: float,
        y: float,
        yaw: float,
        colour: RGB = (220, 0, 0),
        length_m: float | None = None,
        label: str | None = None,
    ) -> None:
        """An arrow at (x, y) pointing along yaw."""
        length = length_m if length_m is not None else max(0.3, 8 * self.spec.resolution)
        tip = (x + length * math.cos(yaw), y + length * math.sin(yaw))
        p0, p1 = self.to_px([[x, y], tip])
        self.draw.line([p0, p1], fill=colour, width=2)
        r = 3
        self.draw.ellipse([p0[0] - r, p0[1] - r, p0[0] + r, p0[1] + r], outline=colour, width=2)
        self.add_legend(label, colour, "marker")

    def polygon(
        self,
        points: npt.ArrayLike,
        outline: RGB = (255, 140, 0),
        fill: RGB | None = None,
        width: int = 2,
        label: str | None = None,
    ) -> None:
        """A closed outline (optionally filled)."""
        pts = self.to_px(points)
        if len(pts) >= 3:
            self.draw.polygon(pts, outline=outline, fill=fill, width=width)
        self.add_legend(label, fill if fill is not None else outline, "patch" if fill else "line")

    def text(
        self,
        xy: Sequence[float] | npt.ArrayLike,
        label: str,
        colour: RGB = (20, 20, 160),
        size: int = 12,
    ) -> None:
        """A label next to a map point, moved where it covers no earlier label, inside the image.

        When the label had to move away from its point, a thin leader line joins them.
        """
        ((px, py),) = self.to_px(np.asarray(xy, dtype=float).reshape(1, 2))
        font = _font(size)
        x0, y0, x1, y1 = self.draw.textbbox((0, 0), label, font=font)
        w, h = x1 - x0 + 2, y1 - y0 + 2
        W, H = self.image.size
        step = h + 2
        candidates = [(3.0, -h - 2.0), (3.0, 2.0), (-w - 3.0, -h - 2.0), (-w - 3.0, 2.0)]
        for k in range(1, 12):
            candidates += [(3.0, -h - 2.0 - k * step), (3.0, 2.0 + k * step)]
        chosen = None
        for dx, dy in candidates:
            bx = min(max(px + dx, 0.0), max(W - w, 0.0))
            by = min(max(py + dy, 0.0), max(H - h, 0.0))
            box = (bx, by, bx + w, by + h)
            if not any(_boxes_overlap(box, other) for other in self._labels):
                chosen = box
                break
        if chosen is None:  # crowded: keep the first place, still inside the image
            bx = min(max(px + 3.0, 0.0), max(W - w, 0.0))
            by = min(max(py - h - 2.0, 0.0), max(H - h, 0.0))
            chosen = (bx, by, bx + w, by + h)
        bx, by = chosen[0], chosen[1]
        if abs(by - (py - h - 2.0)) > step or abs(bx - (px + 3.0)) > w:
            near_y = by + h if by + h < py else by
            self.draw.line([(px, py), (bx + 2, near_y)], fill=colour, width=1)
        self.draw.rectangle(chosen, fill=(255, 255, 255))
        self.draw.text((bx + 1 - x0, by + 1 - y0), label, fill=colour, font=font)
        self._labels.append(chosen)

    def title(self, label: str, size: int = 14) -> None:
        """The picture's title (above the map)."""
        del size
        self._title = label

    # -- output ------------------------------------------------------------------------------
    def png_bytes(self) -> bytes:
        """The bare map image with its overlays (no axes, legend or title) as PNG."""
        buf = io.BytesIO()
        self.image.save(buf, format="PNG")
        return buf.getvalue()

    def figure(self) -> Figure:
        """The decorated picture as a matplotlib Figure (title, metre axes, scale bar, legend)."""
        from matplotlib.lines import Line2D
        from matplotlib.patches import Patch
        from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

        spec = self.spec
        W, H = self.image.size
        dpi = 100.0
        left, right, bottom, top = 70.0, 20.0, 50.0, 40.0
        labels = [item.label for item in self.legend] + [f"{spec.frame_id} origin (0, 0)"]
        legend_w = 40.0 + 6.5 * min(max(len(t) for t in labels), 48)
        fig_w, fig_h = W + left + right + legend_w, H + bottom + top
        from matplotlib.figure import Figure

        fig = Figure(figsize=(fig_w / dpi, fig_h / dpi), dpi=dpi)
        ax = fig.add_axes((left / fig_w, bottom / fig_h, W / fig_w, H / fig_h))
        ox, oy, yaw = spec.origin
        rotated = abs(math.remainder(yaw, 2 * math.pi)) > 1e-9
        x0, y0 = (0.0, 0.0) if rotated else (ox, oy)
        wm, hm = spec.width * spec.resolution, spec.height * spec.resolution
        ax.imshow(
            np.asarray(self.image),
            extent=(x0, x0 + wm, y0, y0 + hm),
            interpolation="nearest",
            aspect="equal",
        )
        frame = "grid frame" if rotated else spec.frame_id
        ax.set_xlabel(
            f"x ({frame}, m)" + (f"; grid yaw {math.degrees(yaw):.1f} deg" if rotated else "")
        )
        ax.set_ylabel(f"y ({frame}, m)")
        ax.tick_params(labelsize=8)
        if self._title:
            ax.set_title(self._title, fontsize=10)
        length = nice_length(wm)
        ax.add_artist(
            AnchoredSizeBar(
                ax.transData,
                length,
                f"{length:g} m",
                "lower right",
                pad=0.4,
                color="black",
                frameon=True,
                size_vertical=max(hm / 150.0, spec.resolution),
                fontproperties={"size": 8},
            )
        )
        # the map frame's origin, where it is inside the picture
        if rotated:
            c, s_ = math.cos(-yaw), math.sin(-yaw)
            gx, gy = c * (-ox) - s_ * (-oy), s_ * (-ox) + c * (-oy)
        else:
            gx, gy = 0.0, 0.0
        handles: list[object] = []
        if x0 <= gx <= x0 + wm and y0 <= gy <= y0 + hm:
            ax.plot([gx], [gy], marker="+", color=(0.85, 0.0, 0.0), markersize=12, mew=2)
            handles.append(
                Line2D(
                    [],
                    [],
                    marker="+",
                    color=(0.85, 0, 0),
                    linestyle="",
                    markersize=10,
                    mew=2,
                    label=f"{spec.frame_id} origin (0, 0)",
                )
            )
        for item in self.legend:
            r, g, b = item.colour
            col = (r / 255.0, g / 255.0, b / 255.0)
            if item.kind == "line":
                handles.append(Line2D([], [], color=col, linewidth=2, label=item.label))
            elif item.kind == "marker":
                handles.append(
                    Line2D(
                        [], [], color=col, marker="o", linestyle="", markersize=6, label=item.label
                    )
                )
            else:
                handles.append(Patch(facecolor=col, edgecolor=(0.3, 0.3, 0.3), label=item.label))
        if handles:
            fig.legend(
                handles=handles,
                loc="upper left",
                bbox_to_anchor=((left + W + 10.0) / fig_w, 1.0 - top / fig_h),
                fontsize=8,
                frameon=False,
            )
        return fig

    def save(self, path: str | Path) -> Path:
        """Write the decorated picture in the format its suffix names (:func:`picture_format`)."""
        p = Path(path)
        fmt = picture_format(p)
        p.parent.mkdir(parents=True, exist_ok=True)
        fig = self.figure()
        fig.savefig(p, format=fmt.lower(), dpi=100, facecolor="white")
        return p


def save_layer_png(
    path: str | Path, spec: GridSpec, data: npt.ArrayLike, title: str | None = None
) -> Path:
    """Write the picture of an int8 layer (occupancy legend, scale bar, metre axes)."""
    pic = MapPicture.of_layer(spec, data)
    if title:
        pic.title(title)
    return pic.save(path)
