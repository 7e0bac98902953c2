"""Pictures: colours, orientation, overlays."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from augmap.grid.render import MapPicture, costmap_rgb, layer_rgb, save_layer_png
from augmap.grid.spec import GridSpec


def test_layer_colours_and_orientation(tmp_path: Path) -> None:
    spec = GridSpec(0.1, 4, 3)
    data = np.full(spec.shape, -1, dtype=np.int8)
    data[0, 0] = 100  # bottom-left cell
    data[2, 3] = 0  # top-right cell
    p = save_layer_png(tmp_path / "a.png", spec, data)
    img = np.asarray(Image.open(p).convert("RGB"))
    scale = img.shape[1] // 4
    assert img.shape[0] == 3 * scale
    assert tuple(img[-1, 0]) == (0, 0, 0)  # bottom-left black
    assert tuple(img[0, -1]) == (255, 255, 255)  # top-right white
    assert tuple(img[scale + 1, scale + 1]) == (205, 205, 205)  # unknown grey
    rgb = layer_rgb(np.array([[50]], dtype=np.int8))
    assert 120 < rgb[0, 0, 0] < 135


def test_overlays_draw_where_expected(tmp_path: Path) -> None:
    spec = GridSpec(0.1, 50, 50, (-2.5, -2.5, 0.0))
    pic = MapPicture.of_layer(spec, np.zeros(spec.shape, np.int8), scale=2)
    pic.path(np.array([[-2.0, 0.0], [2.0, 0.0]]), colour=(255, 0, 0))
    pic.polygon(np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, 2.0]]), outline=(0, 255, 0))
    pic.pose(0.0, -1.0, 0.0, colour=(0, 0, 255))
    pic.text((0.0, -2.0), "chair")
    mask = np.zeros(spec.shape, bool)
    mask[0:5, 0:5] = True
    pic.tint(mask, (255, 0, 255), 1.0)
    out = np.asarray(Image.open(pic.save(tmp_path / "o.png")).convert("RGB"))
    ((px, py),) = pic.to_px(np.array([[0.0, 0.0]]))
    assert tuple(out[int(py), int(px)]) == (255, 0, 0)  # on the path at the map origin
    assert tuple(out[-2, 2]) == (255, 0, 255)  # tinted bottom-left cells
    assert (out == (0, 0, 255)).all(axis=2).any()
    assert (out == (0, 255, 0)).all(axis=2).any()


def test_costmap_colours() -> None:
    c = costmap_rgb(np.array([[0, 100, 253, 254, 255]], dtype=np.uint8))
    assert tuple(c[0, 0]) == (255, 255, 255)
    assert tuple(c[0, 3]) == (0, 0, 0)
    assert tuple(c[0, 4]) == (205, 205, 205)
    assert c[0, 1, 1] < 255
