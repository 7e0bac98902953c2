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
    # each feature carries its class colour from the palette, distinct within the file
    cols = {f["properties"]["class"]: f["properties"]["colour"] for f in doc["features"]}
    assert len(set(cols.values())) == len(cols) == 2
    from augmap.semantic.palette import class_colours

    assert cols == {k: "#{:02x}{:02x}{:02x}".format(*c) for k, c in class_colours(cols).items()}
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
        ("{oops", r"x.geojson: not valid JSON: line 1 column 2"),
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
            '"properties": {"class": "a", "id": [1]}}]}',
            "properties.id must be an integer or a non-empty string",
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
    assert (r.id, r.action, r.confidence) == (7, "free", 1.0)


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


def test_merge_reads_the_geojson_semantic_writes(tmp_path: Path) -> None:
    """``augmap merge --objects objects.geojson`` takes the file as ``write_geojson`` wrote it:
    the fused chair and table become occupied cells of the augmented map."""
    from typer.testing import CliRunner

    from augmap.cli import app
    from augmap.grid.mapio import read_map, write_map

    f = fused()
    objs = [o for o in f.objects() if o.class_name in ("chair", "table")]
    geo = write_geojson(tmp_path / "objects.geojson", objs, SPEC)
    robot = write_map(tmp_path / "robot.yaml", np.zeros(SPEC.shape, np.int8), SPEC)
    res = CliRunner().invoke(
        app,
        ["merge", "--robot", str(robot), "--objects", str(geo), "--out", str(tmp_path / "m")],
    )
    assert res.exit_code == 0, res.output
    stats = json.loads((tmp_path / "m" / "stats.json").read_text())
    assert stats["objects"] == len(objs) == 2
    aug = read_map(tmp_path / "m" / "augmented.yaml")
    for o in objs:
        ix, iy = SPEC.world_to_cell([o.centroid])[0]
        assert aug.data[iy, ix] == 100, o.class_name
    assert stats["augmented"]["occupied"] > 0


def test_read_objects_takes_both_formats_and_names_bad_ones(tmp_path: Path) -> None:
    from augmap.merge.objects import ObjectAction
    from augmap.semantic.export import footprints_to_geojson, read_objects

    legacy = tmp_path / "o.json"
    legacy.write_text(
        json.dumps(
            {
                "objects": [
                    {"id": "d", "class_name": "door", "polygon": [[0, 0], [1, 0], [1, 1]]},
                    {
                        "id": "p",
                        "class_name": "person",
                        "polygon": [[0, 0], [1, 0], [1, 1]],
                        "action": "dynamic",
                    },
                    {
                        "id": "r",
                        "class_name": "rug",
                        "polygon": [[0, 0], [1, 0], [1, 1]],
                        "action": "passable",
                    },
                ]
            }
        )
    )
    fps = read_objects(legacy)
    assert [(o.id, o.action) for o in fps] == [("d", ObjectAction.OCCUPY), ("r", "free")]
    # a session's footprints written as GeoJSON read back the same
    geo = tmp_path / "s.geojson"
    geo.write_text(json.dumps(footprints_to_geojson(fps, SPEC)))
    assert read_objects(geo) == fps
    bad = tmp_path / "b.json"
    bad.write_text('{"things": []}')
    with pytest.raises(InputError, match=r"b\.json: expected a GeoJSON FeatureCollection"):
        read_objects(bad)
    img = tmp_path / "b.png"
    img.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    with pytest.raises(
        InputError, match=r"b\.png: this is a PNG image, not an objects file \(JSON\)"
    ):
        read_objects(img)
