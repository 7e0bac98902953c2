"""Intrinsics, depth conversion and z-buffered depth-to-colour alignment."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from augmap.errors import InputError
from augmap.geometry import pose3_matrix
from augmap.semantic.camera import (
    Intrinsics,
    align_depth_to_color,
    align_depth_to_color_numpy,
    backproject,
    depth_from_millimetres,
    valid_depth,
)

K = Intrinsics(585.0, 585.0, 319.5, 239.5, 640, 480)


def test_from_fov_round_trips_the_field_of_view() -> None:
    k = Intrinsics.from_fov(87.0, 640, 480, vfov=58.0)
    assert math.degrees(k.hfov) == pytest.approx(87.0)
    assert math.degrees(k.vfov) == pytest.approx(58.0)
    assert (k.cx, k.cy) == (319.5, 239.5)
    sq = Intrinsics.from_fov(60.0, 640, 480)
    assert sq.fx == sq.fy


def test_scaled_keeps_the_rays() -> None:
    half = K.scaled(320, 240)
    # the ray through the centre of full-res pixel (2u + 0.5, 2v + 0.5) is the half-res pixel (u, v)
    u, v = 100.0, 50.0
    full_u, full_v = 2 * u + 0.5, 2 * v + 0.5
    assert (u - half.cx) / half.fx == pytest.approx((full_u - K.cx) / K.fx)
    assert (v - half.cy) / half.fy == pytest.approx((full_v - K.cy) / K.fy)


def test_reads_7scenes_intrinsics(dataset) -> None:  # type: ignore[no-untyped-def]
    k = Intrinsics.from_file(dataset("rgbd", "7scenes-redkitchen", "camera-intrinsics.txt"))
    assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == (585, 585, 320, 240, 640, 480)


def test_reads_json_and_ros_yaml(tmp_path) -> None:  # type: ignore[no-untyped-def]
    j = tmp_path / "k.json"
    j.write_text(
        json.dumps({"fx": 600, "fy": 601, "cx": 320, "cy": 240, "width": 640, "height": 480})
    )
    assert Intrinsics.from_file(j).fy == 601
    y = tmp_path / "camera_info.yaml"
    y.write_text(
        "image_width: 424\nimage_height: 240\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
        "  data: [300, 0, 212, 0, 302, 120, 0, 0, 1]\n"
    )
    k = Intrinsics.from_file(y)
    assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == (300, 302, 212, 120, 424, 240)


@pytest.mark.parametrize(
    ("name", "text", "needle"),
    [
        ("k.txt", "585 0 320\n0 x 240\n0 0 1\n", "k.txt:2: not a number"),
        ("k.txt", "585 0 320\n0 585 240\n", "3x3"),
        ("k.json", '{"fx": 1, "fy": 1, "cx": 0}', "the intrinsics lack cy"),
        ("k.txt", "-inf 0 320\n0 585 240\n0 0 1\n", "fx must be a positive number, got -inf"),
        ("k.json", '{"fx": -5, "fy": 1, "cx": 0, "cy": 0}', "fx must be a positive"),
        ("k.json", "{not json", "cannot parse"),
        ("k.yaml", "K: [1, 2, 3]\n", "9 numbers"),
    ],
)
def test_bad_intrinsics_files_name_the_problem(tmp_path, name: str, text: str, needle: str) -> None:  # type: ignore[no-untyped-def]
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(InputError, match=needle) as e:
        Intrinsics.from_file(p)
    assert str(e.value).startswith(str(p)) and str(e.value).count(str(p)) == 1, e.value


def test_a_bad_matrix_value_names_the_file(tmp_path) -> None:  # type: ignore[no-untyped-def]
    p = tmp_path / "camera-intrinsics.txt"
    p.write_text("0 0 320\n0 525 240\n0 0 1\n")
    with pytest.raises(InputError, match=r"camera-intrinsics\.txt: intrinsics field fx"):
        Intrinsics.from_file(p)


def test_missing_intrinsics_file(tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(InputError, match="does not exist"):
        Intrinsics.from_file(tmp_path / "nope.txt")


def test_bad_fields() -> None:
    with pytest.raises(InputError, match="width"):
        Intrinsics(500, 500, 1, 1, 0, 10)
    with pytest.raises(InputError, match="field of view"):
        Intrinsics.from_fov(190.0, 640, 480)


def test_depth_from_millimetres_marks_invalid() -> None:
    raw = np.array([[0, 1000, 65535, 1500]], dtype=np.uint16)
    d = depth_from_millimetres(raw)
    assert d.dtype == np.float32
    np.testing.assert_allclose(d, [[0, 1.0, 0, 1.5]])
    assert valid_depth(d).tolist() == [[False, True, False, True]]


@settings(max_examples=30, deadline=None)
@given(st.floats(0.3, 8.0), st.integers(0, 639), st.integers(0, 479))
def test_backproject_inverts_the_pinhole(z: float, u: int, v: int) -> None:
    d = np.zeros(K.shape, dtype=np.float32)
    d[v, u] = z
    p = backproject(d, K)[v, u]
    assert K.fx * p[0] / p[2] + K.cx == pytest.approx(u, abs=1e-4)
    assert K.fy * p[1] / p[2] + K.cy == pytest.approx(v, abs=1e-4)
    assert p[2] == pytest.approx(np.float32(z))
    assert np.isnan(backproject(d, K)[0 if v else 1, 0 if u else 1]).all()


@pytest.mark.parametrize("splat", ["pixel", "point"])
def test_identity_alignment_is_the_identity(splat: str) -> None:
    rng = np.random.default_rng(1)
    d = rng.uniform(0.5, 4.0, K.shape).astype(np.float32)
    d[rng.random(K.shape) < 0.1] = 0.0
    d[5, 5] = np.nan
    out = align_depth_to_color(d, K, K, np.eye(4), splat=splat)  # type: ignore[arg-type]
    expect = np.nan_to_num(d, nan=0.0)
    np.testing.assert_allclose(out, expect, rtol=1e-6)


def test_kernel_matches_numpy_reference_under_a_real_transform() -> None:
    rng = np.random.default_rng(2)
    d = rng.uniform(0.5, 4.0, K.shape).astype(np.float32)
    d[rng.random(K.shape) < 0.2] = 0.0
    t = pose3_matrix((0.025, -0.01, 0.004), (0.01, -0.02, 0.005, 1.0))
    kc = Intrinsics(615.0, 614.0, 322.0, 238.0, 640, 480)
    a = align_depth_to_color(d, K, kc, t, splat="point")
    b = align_depth_to_color_numpy(d, K, kc, t)
    assert np.count_nonzero(a) > 0.5 * d.size
    np.testing.assert_allclose(a, b, rtol=1e-6)


def test_zbuffer_keeps_the_nearest_and_leaves_occlusion_holes() -> None:
    """A near square (1 m) in front of a wall (3 m), colour camera 5 cm to the right."""
    d = np.full(K.shape, 3.0, dtype=np.float32)
    d[200:280, 280:360] = 1.0
    t = np.eye(4)
    t[0, 3] = -0.05  # colour = depth shifted: a point at X lands at X - 0.05 in colour
    out = align_depth_to_color(d, K, K, t)
    shift_near = K.fx * 0.05 / 1.0  # 29.25 px
    shift_far = K.fx * 0.05 / 3.0  # 9.75 px
    row = out[240]
    # the near square moves left by ~29 px and wins over the wall pixels it covers
    c0 = int(np.ceil(280 - shift_near))
    c1 = int(np.floor(360 - shift_near)) - 1
    assert np.all(row[c0 + 1 : c1] == 1.0)
    # behind its right edge the wall seen by the colour camera was hidden from the depth
    # camera: a hole of about shift_near - shift_far pixels, left invalid
    hole = np.flatnonzero(row[c1 : c1 + 40] == 0.0)
    assert abs(len(hole) - (shift_near - shift_far)) <= 2
    # elsewhere the wall is there at 3 m
    assert np.all(row[100:200] == 3.0)
    # the right border of the colour image has nothing from the depth camera
    assert np.all(out[:, -9:] == 0.0)


def test_pixel_splat_fills_a_higher_resolution_colour_image() -> None:
    kd = K.scaled(320, 240)
    d = np.full(kd.shape, 2.0, dtype=np.float32)
    pix = align_depth_to_color(d, kd, K, splat="pixel")
    pt = align_depth_to_color(d, kd, K, splat="point")
    assert np.count_nonzero(pix) / pix.size > 0.99
    assert np.count_nonzero(pt) / pt.size < 0.3  # centre points alone leave 3 of 4 pixels empty


def test_alignment_errors() -> None:
    d = np.zeros((10, 10), dtype=np.float32)
    with pytest.raises(InputError, match="shape"):
        align_depth_to_color(d, K, K)
    with pytest.raises(InputError, match="4x4"):
        align_depth_to_color(np.zeros(K.shape, np.float32), K, K, np.eye(3))
    with pytest.raises(InputError, match="splat"):
        align_depth_to_color(np.zeros(K.shape, np.float32), K, K, splat="blob")  # type: ignore[arg-type]


def _reference_splat(
    d: np.ndarray, kd: Intrinsics, kc: Intrinsics, rt: np.ndarray, pixel: bool
) -> np.ndarray:
    """The alignment written out per pixel in plain Python floats (the kernel's arithmetic):
    both corners projected, the footprint between them filled, the nearest depth kept."""
    out = np.zeros(kc.shape, dtype=np.float32)
    half = 0.5 if pixel else 0.0
    shrink = 1e-6 if pixel else 0.0
    corners = (-half, half) if pixel else (0.0,)
    for v in range(d.shape[0]):
        for u in range(d.shape[1]):
            z = float(d[v, u])
            if not (z > 0.0) or not math.isfinite(z):
                continue
            fus, fvs, zs = [], [], []
            for off in corners:
                a = (u + off - kd.cx) / kd.fx
                b = (v + off - kd.cy) / kd.fy
                pc = [z * (a * rt[i, 0] + (b * rt[i, 1] + rt[i, 2])) + rt[i, 3] for i in range(3)]
                if pc[2] <= 0.0:
                    break
                fus.append(kc.fx * pc[0] * (1.0 / pc[2]) + kc.cx + 0.5)
                fvs.append(kc.fy * pc[1] * (1.0 / pc[2]) + kc.cy + 0.5)
                zs.append(pc[2])
            else:
                fumin, fumax = min(fus) + shrink, max(fus) - shrink
                fvmin, fvmax = min(fvs) + shrink, max(fvs) - shrink
                if fumax < 0.0 or fvmax < 0.0 or fumin >= kc.width or fvmin >= kc.height:
                    continue
                zf = np.float32(sum(zs) / len(zs))
                u0, v0 = max(math.floor(fumin), 0), max(math.floor(fvmin), 0)
                u1 = min(math.floor(max(fumax, fumin)), kc.width - 1)
                v1 = min(math.floor(max(fvmax, fvmin)), kc.height - 1)
                for iv in range(v0, v1 + 1):
                    for iu in range(u0, u1 + 1):
                        if out[iv, iu] == 0.0 or zf < out[iv, iu]:
                            out[iv, iu] = zf
    return out


@pytest.mark.parametrize("splat", ["pixel", "point"])
@pytest.mark.parametrize("colour_size", [(40, 30), (80, 60), (24, 18)])
def test_kernel_equals_a_per_pixel_reference_at_any_resolution(
    splat: str, colour_size: tuple[int, int]
) -> None:
    """Bit for bit, with footprints of one pixel, 2 x 2 and larger (higher colour resolution),
    near surfaces over far ones, holes, NaN and points behind the colour camera."""
    rng = np.random.default_rng(7)
    kd = Intrinsics(36.0, 35.0, 19.5, 14.5, 40, 30)
    kc = Intrinsics(38.0, 37.5, 20.2, 14.1, 40, 30).scaled(*colour_size)
    d = rng.uniform(0.4, 3.0, kd.shape).astype(np.float32)
    d[8:20, 10:25] = 0.6
    d[rng.random(kd.shape) < 0.15] = 0.0
    d[3, 4] = np.nan
    d[4, 4] = np.inf
    d[5, 5] = 0.001  # lands behind the colour camera (zc <= 0)
    rt = pose3_matrix((-0.04, 0.01, -0.01), (0.02, -0.03, 0.01, 1.0))
    got = align_depth_to_color(d, kd, kc, rt, splat=splat)  # type: ignore[arg-type]
    want = _reference_splat(d, kd, kc, rt, splat == "pixel")
    assert np.count_nonzero(want) > 0.1 * want.size
    np.testing.assert_array_equal(got, want)


def test_alignment_into_a_reused_buffer() -> None:
    rng = np.random.default_rng(3)
    d = rng.uniform(0.5, 4.0, K.shape).astype(np.float32)
    t = pose3_matrix((0.025, -0.01, 0.004), (0.01, -0.02, 0.005, 1.0))
    buf = np.full(K.shape, 7.0, dtype=np.float32)  # stale content must not survive
    out = align_depth_to_color(d, K, K, t, out=buf)
    assert out is buf
    np.testing.assert_array_equal(out, align_depth_to_color(d, K, K, t))
    with pytest.raises(InputError, match="out must be"):
        align_depth_to_color(d, K, K, t, out=np.zeros((10, 10), dtype=np.float32))
    with pytest.raises(InputError, match="out must be"):
        align_depth_to_color(d, K, K, t, out=np.zeros(K.shape, dtype=np.float64))  # type: ignore[arg-type]
