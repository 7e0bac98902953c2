"""Pictures: colours, orientation, overlays, and the decorations people read them by."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from PIL import Image

from augmap.errors import InputError
from augmap.grid.render import (
    COSTMAP_LEGEND,
    OCCUPANCY_LEGEND,
    UNKNOWN_RGB,
    MapPicture,
    costmap_rgb,
    layer_rgb,
    nice_length,
    save_layer_png,
)
from augmap.grid.spec import GridSpec


def _bare(pic: MapPicture) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(pic.png_bytes())).convert("RGB"))


def test_layer_colours_and_orientation() -> None:
    spec = GridSpec(0.1, 4, 3)
    data = np.full(spec.shape, -1, dtype=np.int8)
    data[0, 0] = 100  # bottom-left cell
    data[2, 3] = 0  # top-right cell
    img = _bare(MapPicture.of_layer(spec, data))
    scale = img.shape[1] // 4
    assert img.shape[0] == 3 * scale
    assert tuple(img[-1, 0]) == (0, 0, 0)  # bottom-left black
    assert tuple(img[0, -1]) == (255, 255, 255)  # top-right white
    assert tuple(img[scale + 1, scale + 1]) == UNKNOWN_RGB
    rgb = layer_rgb(np.array([[50]], dtype=np.int8))
    assert 120 < rgb[0, 0, 0] < 135


def test_free_and_unknown_are_far_apart_and_unknown_is_off_the_grey_ramp() -> None:
    ramp = layer_rgb(np.arange(0, 101, dtype=np.int8)[None, :])[0].astype(float)
    unknown = np.asarray(UNKNOWN_RGB, dtype=float)
    # no occupancy value draws close to the unknown colour (Euclidean RGB distance)
    assert np.min(np.linalg.norm(ramp - unknown, axis=1)) > 20
    assert np.linalg.norm(unknown - 255.0) > 60


def test_overlays_draw_where_expected() -> None:
    spec = GridSpec(0.1, 50, 50, (-2.5, -2.5, 0.0))
    pic = MapPicture.of_layer(spec, np.zeros(spec.shape, np.int8), scale=2)
    pic.path(np.array([[-2.0, 0.0], [2.0, 0.0]]), colour=(255, 0, 0), label="path")
    pic.polygon(np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, 2.0]]), outline=(0, 255, 0))
    pic.pose(0.0, -1.0, 0.0, colour=(0, 0, 255))
    pic.text((0.0, -2.0), "chair")
    mask = np.zeros(spec.shape, bool)
    mask[0:5, 0:5] = True
    pic.tint(mask, (255, 0, 255), 1.0, label="zone")
    out = _bare(pic)
    ((px, py),) = pic.to_px(np.array([[0.0, 0.0]]))
    assert tuple(out[int(py), int(px)]) == (255, 0, 0)  # on the path at the map origin
    assert tuple(out[-2, 2]) == (255, 0, 255)  # tinted bottom-left cells
    assert (out == (0, 0, 255)).all(axis=2).any()
    assert (out == (0, 255, 0)).all(axis=2).any()
    assert [i.label for i in pic.legend] == [*(i.label for i in OCCUPANCY_LEGEND), "path", "zone"]


def test_costmap_colours() -> None:
    c = costmap_rgb(np.array([[0, 100, 253, 254, 255]], dtype=np.uint8))
    assert tuple(c[0, 0]) == (255, 255, 255)
    assert tuple(c[0, 3]) == (0, 0, 0)
    assert tuple(c[0, 4]) == UNKNOWN_RGB
    assert c[0, 1, 1] < 255


def test_decorated_picture_has_title_legend_scale_bar_axes_and_origin() -> None:
    spec = GridSpec(0.05, 200, 120, (-3.0, -2.0, 0.0))
    pic = MapPicture.of_costmap(spec, np.zeros(spec.shape, np.uint8))
    pic.path(np.array([[0.0, 0.0], [4.0, 1.0]]), label="planned path")
    pic.title("a costmap")
    fig = pic.figure()
    FigureCanvasAgg(fig).draw()
    (ax,) = fig.axes
    assert ax.get_title() == "a costmap"
    assert "(map, m)" in ax.get_xlabel() and "(map, m)" in ax.get_ylabel()
    # metre ticks across the map's extent
    lo, hi = ax.get_xlim()
    assert (lo, hi) == pytest.approx((-3.0, 7.0))
    (legend,) = fig.legends
    texts = [t.get_text() for t in legend.get_texts()]
    assert texts[0] == "map origin (0, 0)"
    assert texts[1:] == [*(i.label for i in COSTMAP_LEGEND), "planned path"]
    # the legend is beside the map, never over it
    r = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    lb, ab = legend.get_window_extent(r), ax.get_window_extent(r)
    assert lb.x0 >= ab.x1
    bars = [a for a in ax.artists if type(a).__name__ == "AnchoredSizeBar"]
    assert len(bars) == 1
    label = bars[0].txt_label.get_text()  # type: ignore[attr-defined]
    assert label == "2 m"  # a fifth of 10 m, rounded to 1/2/5


def test_rotated_grid_says_its_frame() -> None:
    spec = GridSpec(0.1, 30, 20, (1.0, 2.0, 0.5))
    fig = MapPicture.of_layer(spec, np.zeros(spec.shape, np.int8)).figure()
    assert "grid yaw 28.6 deg" in fig.axes[0].get_xlabel()


@pytest.mark.parametrize(("span", "bar"), [(10.0, 2.0), (56.6, 10.0), (3.0, 0.5), (0.4, 0.05)])
def test_scale_bar_lengths_are_round(span: float, bar: float) -> None:
    assert nice_length(span) == pytest.approx(bar)


def test_labels_do_not_overlap_and_stay_inside() -> None:
    spec = GridSpec(0.05, 100, 60)
    pic = MapPicture.of_layer(spec, np.zeros(spec.shape, np.int8), scale=4)
    for k in range(6):  # six labels at nearly the same point, and one at the right edge
        pic.text((2.0 + 0.01 * k, 1.5), f"appeared chair {k}")
    pic.text((4.99, 2.99), "bin #38 at the corner")
    boxes = pic._labels
    W, H = pic.image.size
    for i, a in enumerate(boxes):
        assert a[0] >= 0 and a[1] >= 0 and a[2] <= W and a[3] <= H
        for b in boxes[i + 1 :]:
            assert a[2] <= b[0] or b[2] <= a[0] or a[3] <= b[1] or b[3] <= a[1]


def test_save_writes_the_format_the_suffix_names(tmp_path: Path) -> None:
    spec = GridSpec(0.1, 20, 10)
    data = np.zeros(spec.shape, np.int8)
    for suffix, magic in [(".png", b"\x89PNG"), (".jpg", b"\xff\xd8\xff"), (".pdf", b"%PDF")]:
        p = save_layer_png(tmp_path / f"m{suffix}", spec, data, title="t")
        assert p.read_bytes()[: len(magic)] == magic
    with pytest.raises(InputError, match=r"suffix '\.gif'"):
        save_layer_png(tmp_path / "m.gif", spec, data)
    assert not (tmp_path / "m.gif").exists()
