"""nav2 map_server files: round trips, nav2's loading rules, real maps, bad input."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from PIL import Image

from augmap.errors import InputError
from augmap.grid.mapio import read_map, write_map
from augmap.grid.spec import GridSpec


def parse_pgm(path: Path) -> np.ndarray:
    """Independent P5 reader: header tokens (comments skipped), then raw bytes."""
    raw = path.read_bytes()
    tokens: list[bytes] = []
    i = 0
    while len(tokens) < 4:
        while raw[i : i + 1].isspace():
            i += 1
        if raw[i : i + 1] == b"#":
            while raw[i : i + 1] not in (b"\n", b"\r"):
                i += 1
            continue
        j = i
        while not raw[j : j + 1].isspace():
            j += 1
        tokens.append(raw[i:j])
        i = j
    i += 1  # single whitespace after maxval
    assert tokens[0] == b"P5"
    w, h, maxval = int(tokens[1]), int(tokens[2]), int(tokens[3])
    assert maxval < 256
    return np.frombuffer(raw[i : i + w * h], dtype=np.uint8).reshape(h, w)


def nav2_expected_counts(yaml_path: Path) -> dict[str, int]:
    doc = yaml.safe_load(yaml_path.read_text())
    px = parse_pgm(yaml_path.parent / doc["image"]).astype(np.float64)
    shade = px / 255.0
    occ = shade if doc.get("negate", 0) else 1.0 - shade
    occupied = int((occ > doc["occupied_thresh"]).sum())
    free = int((occ < doc["free_thresh"]).sum())
    return {"free": free, "occupied": occupied, "unknown": px.size - free - occupied}


@pytest.mark.parametrize(
    "parts",
    [
        ("maps", "willow_garage", "willow-2010-02-18-0.10.yaml"),
        ("maps", "hbrs_brsu_c069", "map.yaml"),
    ],
)
def test_real_maps_match_nav2_rules(dataset: Any, parts: tuple[str, ...]) -> None:
    path = dataset(*parts)
    m = read_map(path)
    expected = nav2_expected_counts(path)
    assert m.counts() == expected
    px = parse_pgm(m.image_path)
    assert m.spec.shape == px.shape
    # row flip: the image's bottom row is the grid's row 0
    bottom = np.where(1 - px[-1] / 255.0 > m.occupied_thresh, 100, -2)
    assert ((m.data[0] == 100) == (bottom == 100)).all()


def test_willow_geometry(dataset: Any) -> None:
    m = read_map(dataset("maps", "willow_garage", "willow-2010-02-18-0.10.yaml"))
    assert (m.spec.width, m.spec.height, m.spec.resolution) == (566, 608, 0.1)
    assert m.spec.origin == (0.0, 0.0, 0.0)
    assert m.free_thresh == 0.196 and m.mode == "trinary"


maps = arrays(
    np.int8, st.tuples(st.integers(1, 30), st.integers(1, 30)), elements=st.integers(-1, 100)
)
trinary_maps = arrays(
    np.int8,
    st.tuples(st.integers(1, 30), st.integers(1, 30)),
    elements=st.sampled_from([-1, 0, 100]),
)


def _spec(data: np.ndarray) -> GridSpec:
    return GridSpec(0.05, data.shape[1], data.shape[0], (-1.5, 2.25, 0.1))


@settings(max_examples=40, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(trinary_maps, st.sampled_from(["pgm", "png"]))
def test_trinary_round_trip(tmp_path: Path, data: np.ndarray, fmt: str) -> None:
    p = write_map(tmp_path / "m.yaml", data, _spec(data), image_format=fmt)
    m = read_map(p)
    np.testing.assert_array_equal(m.data, data)
    assert m.spec == _spec(data)


@settings(max_examples=40, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(maps)
def test_raw_round_trip(tmp_path: Path, data: np.ndarray) -> None:
    p = write_map(tmp_path / "m.yaml", data, _spec(data), mode="raw")
    m = read_map(p)
    assert m.mode == "raw"
    np.testing.assert_array_equal(m.data, data)


@settings(max_examples=40, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(maps)
def test_scale_round_trip(tmp_path: Path, data: np.ndarray) -> None:
    # with thresholds 0 and 1 scale mode is lossless on 0..100
    p = write_map(
        tmp_path / "m.yaml", data, _spec(data), mode="scale", occupied_thresh=1.0, free_thresh=0.0
    )
    m = read_map(p)
    np.testing.assert_array_equal(m.data, data)


@settings(max_examples=30, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(maps)
def test_trinary_save_rule(tmp_path: Path, data: np.ndarray) -> None:
    p = write_map(tmp_path / "m.yaml", data, _spec(data))
    px = np.asarray(Image.open(p.with_suffix(".pgm")))[::-1]
    assert set(np.unique(px)) <= {0, 205, 254}
    np.testing.assert_array_equal(px == 254, (data >= 0) & (data <= 25))
    np.testing.assert_array_equal(px == 0, data >= 65)


def _write(
    tmp_path: Path, doc: dict[str, Any], img: Image.Image | None = None, name: str = "m.png"
) -> Path:
    if img is not None:
        img.save(tmp_path / name)
    p = tmp_path / "m.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


BASE = {
    "image": "m.png",
    "resolution": 0.1,
    "origin": [0, 0, 0],
    "negate": 0,
    "occupied_thresh": 0.65,
    "free_thresh": 0.196,
}


def test_trinary_alpha_is_averaged_in(tmp_path: Path) -> None:
    # grey 100 opaque: occ = 1 - 100/255 = 0.61 -> unknown; with alpha averaged in it is brighter
    la = np.zeros((1, 3, 2), dtype=np.uint8)
    la[0, 0] = (100, 255)  # shade (100 + 255) / 2 = 177.5 -> occ 0.30 -> unknown
    la[0, 1] = (0, 0)  # black transparent: shade 0 -> occupied
    la[0, 2] = (255, 255)  # white opaque -> free
    p = _write(tmp_path, BASE, Image.fromarray(la, mode="LA"))
    assert read_map(p).data.tolist() == [[-1, 100, 0]]
    doc = dict(BASE, mode="scale")
    p = _write(tmp_path, doc, Image.fromarray(la, mode="LA"))
    # scale: the transparent pixel is unknown; grey 100 -> occ 0.608 -> graded value
    expected_mid = int(np.rint(((1 - 100 / 255) - 0.196) / (0.65 - 0.196) * 100))
    assert read_map(p).data.tolist() == [[expected_mid, -1, 0]]


def test_rgb_negate_and_raw(tmp_path: Path) -> None:
    rgb = np.array([[[255, 255, 255], [0, 0, 0], [30, 60, 90]]], dtype=np.uint8)
    p = _write(tmp_path, dict(BASE, negate=1), Image.fromarray(rgb, mode="RGB"))
    # negate: white is occupied; mean(30, 60, 90) = 60 -> occ 0.235 -> unknown
    assert read_map(p).data.tolist() == [[100, 0, -1]]
    p = _write(tmp_path, dict(BASE, mode="raw"), Image.fromarray(rgb, mode="RGB"))
    assert read_map(p).data.tolist() == [[-1, 0, 60]]


def test_rows_are_flipped(tmp_path: Path) -> None:
    img = np.full((3, 2), 254, dtype=np.uint8)
    img[0, 0] = 0  # top-left pixel -> highest row of the grid
    p = _write(tmp_path, BASE, Image.fromarray(img, mode="L"))
    m = read_map(p)
    assert m.data[2, 0] == 100 and m.data[0, 0] == 0


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        ({"image": None}, "missing key 'image'"),
        ({"resolution": None}, "missing key 'resolution'"),
        ({"origin": None}, "missing key 'origin'"),
        ({"occupied_thresh": None}, "missing key 'occupied_thresh'"),
        ({"free_thresh": None}, "missing key 'free_thresh'"),
        ({"origin": [0, 0]}, "'origin' must be a list of 3"),
        ({"origin": [0, 0, 0, 0]}, "'origin' must be a list of 3"),
        ({"origin": [0, "a", 0]}, "'origin' must hold 3 finite"),
        ({"resolution": 0}, "'resolution' must be positive"),
        ({"resolution": -0.05}, "'resolution' must be positive"),
        ({"resolution": "fine"}, "'resolution' must be a number"),
        ({"occupied_thresh": 1.5}, "'occupied_thresh' must be in \\[0, 1\\]"),
        ({"free_thresh": -0.1}, "'free_thresh' must be in \\[0, 1\\]"),
        ({"free_thresh": 0.7}, "'free_thresh' \\(0.7\\) must be below"),
        ({"mode": "fancy"}, "'mode' must be one of"),
        ({"negate": 3}, "'negate' must be"),
        ({"image": "nothere.pgm"}, "does not exist"),
    ],
)
def test_bad_yaml_fields(tmp_path: Path, change: dict[str, Any], needle: str) -> None:
    doc = dict(BASE)
    for k, v in change.items():
        if v is None:
            doc.pop(k)
        else:
            doc[k] = v
    p = _write(tmp_path, doc, Image.fromarray(np.zeros((2, 2), np.uint8), mode="L"))
    with pytest.raises(InputError, match=needle) as e:
        read_map(p)
    assert str(p) in str(e.value)


def test_unreadable_image_and_bad_yaml(tmp_path: Path) -> None:
    (tmp_path / "m.png").write_bytes(b"not an image at all")
    p = _write(tmp_path, BASE)
    with pytest.raises(InputError, match="not a readable image"):
        read_map(p)
    p.write_text("image: [unclosed\n")
    with pytest.raises(InputError, match="not valid YAML"):
        read_map(p)
    p.write_text("- just\n- a list\n")
    with pytest.raises(InputError, match=r"a map YAML is a mapping of keys .* got a list"):
        read_map(p)
    with pytest.raises(InputError, match="cannot read map YAML"):
        read_map(tmp_path / "missing.yaml")


def test_write_refuses_bad_arguments(tmp_path: Path) -> None:
    data = np.zeros((2, 2), np.int8)
    with pytest.raises(InputError, match="shape"):
        write_map(tmp_path / "a.yaml", data, GridSpec(0.1, 3, 2))
    with pytest.raises(InputError, match="mode"):
        write_map(tmp_path / "a.yaml", data, GridSpec(0.1, 2, 2), mode="fancy")
    with pytest.raises(InputError, match="alpha"):
        write_map(tmp_path / "a.yaml", data, GridSpec(0.1, 2, 2), mode="scale", image_format="pgm")


def test_yaml_written_in_nav2_key_order(tmp_path: Path) -> None:
    p = write_map(
        tmp_path / "a.yaml", np.zeros((2, 2), np.int8), GridSpec(0.05, 2, 2, (1.0, 2.0, 0.0))
    )
    keys = [line.split(":")[0] for line in p.read_text().splitlines()]
    assert keys == [
        "image",
        "mode",
        "resolution",
        "origin",
        "negate",
        "occupied_thresh",
        "free_thresh",
    ]
    doc = yaml.safe_load(p.read_text())
    assert doc["origin"] == [1.0, 2.0, 0.0] and doc["image"] == "a.pgm"


def test_trinary_unknown_reloads_as_unknown(tmp_path: Path) -> None:
    data = np.array([[-1, 0, 100, 40]], dtype=np.int8)
    p = write_map(tmp_path / "u.yaml", data, GridSpec(0.05, 4, 1))
    doc = yaml.safe_load(p.read_text())
    assert doc["free_thresh"] == 0.196 and doc["occupied_thresh"] == 0.65
    # the reload under nav2's rules keeps grey 205 unknown (0.25 would turn it free)
    assert read_map(p).data.tolist() == [[-1, 0, 100, -1]]
