"""GeoJSON export/import of fused objects and the semantic map picture."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from augmap.errors import InputError
from augmap.geometry import Pose2
from augmap.semantic.export import class_colour, read_geojson, save_semantic_png, write_geojson
from tests.semantic.scene import Box
from tests.semantic.test_fusion import CHAIR, SPEC, fuse


def fused():  # type: ignore[no-untyped-def]
    table = [Box(4, "table", (1.0, 1.0, 0.0), (1.8, 1.6, 0.75))]
    return fuse(CHAIR + table, [Pose2(1.4, -1.2, math.pi / 3), Pose2(1.5, -0.5, 0.2)] * 2)


def test_geojson_round_trip(tmp_path: Path) -> None:
    f = fused()
    objs = f.objects()
    assert {o.class_name for o in objs} == {"chair", "table"}
    p = write_geojson(tmp_path / "map.objects.geojson", objs, SPEC, source="test")
    doc = json.loads(p.read_text())
    assert doc["source"] == "test" and doc["crs"]["properties"]["name"] == "map"
    back = read_geojson(p)
    assert [(r.id, r.class_name, r.action) for r in back] == [
        (o.id, o.class_name, o.action) for o in objs
    ]
    for r, o in zip(back, objs, strict=True):
        assert r.polygon.symmetric_difference(o.polygon).area < 1e-9
        assert r.confidence == pytest.approx(o.confidence, abs=1e-4)
        np.testing.assert_allclose(r.footprint_points(), o.footprint_points(), atol=1e-6)


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ("{oops", r"x.geojson:1: not valid JSON"),
        ('{"type": "Feature"}', "type must be 'FeatureCollection'"),
        ('{"type": "FeatureCollection", "features": 3}', "features must be a list"),
        (
            '{"type": "FeatureCollection", "features": [{"geometry": {"type": "Point"}}]}',
            r"features\[0\].geometry.type must be 'Polygon'",
        ),
        (
            '{"type": "FeatureCollection", "features": [{"geometry": {"type": "Polygon", '
            '"coordinates": [[[0, 0], [1, 0], [0, 0]]]}, "properties": {"class": "a"}}]}',
            ">= 3 distinct",
        ),
        (
            '{"type": "FeatureCollection", "features": [{"geometry": {"type": "Polygon", '
            '"coordinates": [[[0, 0], [1, 0], [1, 1]]]}, "properties": {}}]}',
            "properties.class",
        ),
        (
            '{"type": "FeatureCollection", "features": [{"geometry": {"type": "Polygon", '
            '"coordinates": [[[0, 0], [1, 0], [1, 1]]]}, '
            '"properties": {"class": "a", "action": "fly"}}]}',
            "properties.action must be one of",
        ),
        (
            '{"type": "FeatureCollection", "features": [{"geometry": {"type": "Polygon", '
            '"coordinates": [[["a", 0], [1, 0], [1, 1]]]}, "properties": {"class": "a"}}]}',
            "coordinates",
        ),
        (
            '{"type": "FeatureCollection", "features": [{"geometry": {"type": "Polygon", '
            '"coordinates": [[[0, 0], [1, 0], [1, 1]]]}, '
            '"properties": {"class": "a", "id": "x1"}}]}',
            "properties.id must be an integer",
        ),
    ],
)
def test_bad_geojson_names_file_feature_and_field(
    tmp_path: Path, content: str, needle: str
) -> None:
    p = tmp_path / "x.geojson"
    p.write_text(content)
    with pytest.raises(InputError, match=needle):
        read_geojson(p)


def test_missing_geojson(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="does not exist"):
        read_geojson(tmp_path / "none.geojson")


def test_hand_written_geojson_gets_default_actions(tmp_path: Path) -> None:
    p = tmp_path / "h.geojson"
    p.write_text(
        json.dumps(
            {
                "type": "FeatureCollection",
                "features": [
                    {
                        "type": "Feature",
                        "id": 7,
                        "geometry": {
                            "type": "Polygon",
                            "coordinates": [[[0, 0], [1, 0], [1, 1], [0, 0]]],
                        },
                        "properties": {"class": "door"},
                    }
                ],
            }
        )
    )
    (r,) = read_geojson(p)
    assert (r.id, r.action, r.confidence) == (7, "passable", 1.0)


def test_semantic_png_shows_class_colours(tmp_path: Path) -> None:
    f = fused()
    out = save_semantic_png(
        tmp_path / "sem.png",
        SPEC,
        f.objects(),
        f.obstacle_int8(),
        f.labels,
        f.class_names,
        title="test",
    )
    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape[0] >= SPEC.height and img.shape[1] >= SPEC.width
    for name in ("chair", "table"):
        col = np.array(class_colour(name))
        assert np.any(np.all(img == col, axis=-1)), name
    assert class_colour("sofa") == class_colour("sofa") != class_colour("lamp")
