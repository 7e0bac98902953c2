"""Mesh loading (formats, frames, validation) and the ray engines."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from augmap.errors import InputError, NotAvailableError
from augmap.hmd.mesh import (
    UP_AXES,
    available_backends,
    estimate_floor_z,
    load_mesh,
    load_mesh_with_report,
    load_report,
    make_engine,
    read_transform,
    unit_directions,
    up_transform,
)

from .conftest import box, room

AXES = {
    "x": (1, 0, 0),
    "y": (0, 1, 0),
    "z": (0, 0, 1),
    "-x": (-1, 0, 0),
    "-y": (0, -1, 0),
    "-z": (0, 0, -1),
}


# -- frames ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("up", UP_AXES)
def test_up_axis_goes_to_plus_z_as_a_rotation(up: str) -> None:
    m = up_transform(up)
    r = m[:3, :3]
    np.testing.assert_allclose(r @ np.array(AXES[up], float), [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_y_up_is_x_minus_z_y() -> None:
    r = up_transform("y")[:3, :3]
    p = np.array([0.3, -1.2, 2.5])
    np.testing.assert_allclose(r @ p, [0.3, -2.5, -1.2])


def test_left_handed_mirrors_z_before_rotation() -> None:
    m = up_transform("y", left_handed=True)[:3, :3]
    # Unity: x right, y up, z forward -> x right, y forward, z up.
    np.testing.assert_allclose(m @ [0, 0, 1.0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(m @ [0, 1.0, 0], [0, 0, 1], atol=1e-12)
    assert np.linalg.det(m) == pytest.approx(-1.0)


def test_bad_up_axis_is_rejected() -> None:
    with pytest.raises(InputError, match="'w'"):
        up_transform("w")


# -- formats --------------------------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".obj", ".ply", ".stl", ".glb"])
def test_formats_round_trip(tmp_path: Path, suffix: str) -> None:
    src = box((0, 0, 0), (1.0, 2.0, 3.0))
    path = tmp_path / f"box{suffix}"
    src.export(path)
    mesh, rep = load_mesh_with_report(path)
    assert rep.faces == 12
    assert rep.dropped == 0
    np.testing.assert_allclose(mesh.bounds, src.bounds, atol=1e-6)
    assert load_report(mesh) == rep


def test_y_up_file_becomes_z_up(tmp_path: Path) -> None:
    # A HoloLens-style y-up export: a 1 x 3 x 2 box whose height (3) is along +y.
    src = box((0, 0, -2.0), (1.0, 3.0, 0.0))
    path = tmp_path / "holo.obj"
    src.export(path)
    mesh = load_mesh(path, up="y")
    np.testing.assert_allclose(mesh.bounds, [[0, 0, 0], [1, 2, 3]], atol=1e-9)
    assert mesh.volume == pytest.approx(6.0)


def test_left_handed_keeps_normals_outward(tmp_path: Path) -> None:
    path = tmp_path / "unity.obj"
    box((0, 0, 0), (1.0, 1.0, 1.0)).export(path)
    mesh = load_mesh(path, up="y", left_handed=True)
    assert mesh.volume > 0.99  # winding flipped with the mirror: still outward
    np.testing.assert_allclose(mesh.bounds, [[0, 0, 0], [1, 1, 1]], atol=1e-9)


def test_transform_file(tmp_path: Path) -> None:
    path = tmp_path / "b.ply"
    box((0, 0, 0), (1.0, 1.0, 1.0)).export(path)
    t = np.eye(4)
    t[:3, 3] = [10, 20, 30]
    tf = tmp_path / "t.txt"
    tf.write_text("# mesh -> map\n" + "\n".join(" ".join(str(v) for v in row) for row in t) + "\n")
    mesh = load_mesh(path, transform=tf)
    np.testing.assert_allclose(mesh.bounds, [[10, 20, 30], [11, 21, 31]], atol=1e-9)
    assert load_report(mesh).transform[0][3] == 10.0  # type: ignore[union-attr]
    with pytest.raises(InputError, match="not both"):
        load_mesh(path, up="y", transform=tf)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("1 0 0 0\n0 1 0 0\n0 0 x 0\n0 0 0 1\n", r"t\.txt:3: not a number: 'x'"),
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n", "16 numbers"),
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 1 1\n", "last row"),
        ("0 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", "singular"),
        # a subnormal pivot: the determinant divides by zero (a warning, an error here)
        ("0 -1 0 1.5\n1e-308 0 0 -0.25\n0 0 1 0\n0 0 0 1\n", "singular"),
        ("1e300 0 0 0\n0 1e-300 0 0\n0 0 1 0\n0 0 0 1\n", "singular"),
        ("1 0 0 0\n0 1 0 0\n0 0 1 nan\n0 0 0 1\n", "not finite"),
    ],
)
def test_bad_transform_files(tmp_path: Path, text: str, match: str) -> None:
    tf = tmp_path / "t.txt"
    tf.write_text(text)
    with pytest.raises(InputError, match=match):
        read_transform(tf)


def test_missing_transform_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not found"):
        read_transform(tmp_path / "none.txt")


# -- validation -----------------------------------------------------------------------------------
def test_broken_faces_are_dropped_and_counted(tmp_path: Path) -> None:
    path = tmp_path / "broken.obj"
    path.write_text(
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv nan 0 0\nv 2 0 0\n"
        "f 1 2 3\n"  # good
        "f 1 2 9\n"  # out of range
        "f 1 2 4\n"  # NaN vertex
        "f 1 1 2\n"  # repeated index
        "f 1 2 5\n"  # collinear: zero area
    )
    mesh, rep = load_mesh_with_report(path)
    assert (rep.faces, rep.dropped_out_of_range, rep.dropped_nonfinite, rep.dropped_degenerate) == (
        1,
        1,
        1,
        2,
    )
    assert len(mesh.faces) == 1
    assert np.isfinite(mesh.vertices).all()


def test_ply_out_of_range_is_dropped(tmp_path: Path) -> None:
    path = tmp_path / "b.ply"
    path.write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n"
        "0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 1 7\n"
    )
    _, rep = load_mesh_with_report(path)
    assert rep.faces == 1
    assert rep.dropped_out_of_range == 1


def test_bad_obj_line_is_named(tmp_path: Path) -> None:
    path = tmp_path / "bad.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 99\nf 1 two 3\n")
    with pytest.raises(InputError, match=r"bad\.obj:6: face index 'two' is not a whole number"):
        load_mesh(path)


@pytest.mark.parametrize(
    ("name", "text", "match"),
    [
        ("empty.obj", "", "no triangle mesh|empty"),
        ("allbad.obj", "v 0 0 0\nv 1 0 0\nf 1 1 2\n", "no usable face"),
        (
            "cloud.ply",
            "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\n"
            "property float y\nproperty float z\nend_header\n0 0 0\n1 1 1\n",
            "not a triangle mesh",
        ),
    ],
)
def test_unusable_meshes_raise(tmp_path: Path, name: str, text: str, match: str) -> None:
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(InputError, match=match):
        load_mesh(path)


def test_missing_and_unsupported_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not found"):
        load_mesh(tmp_path / "none.obj")
    p = tmp_path / "mesh.fbx"
    p.write_text("x")
    with pytest.raises(InputError, match=r"unsupported mesh format '\.fbx'"):
        load_mesh(p)


# -- floor ----------------------------------------------------------------------------------------
def test_floor_is_the_dominant_up_facing_surface() -> None:
    m = room()
    m.apply_translation([0, 0, 0.37])
    assert estimate_floor_z(m) == pytest.approx(0.37, abs=1e-6)


def test_floor_wins_over_a_large_table_top() -> None:
    # Floor strip partly scanned (4 m^2), table top 3 m^2 higher up: the lower one is the floor.
    m = trimesh.util.concatenate([box((0, 0, -0.1), (2, 2, 0.0)), box((3, 0, 0.7), (6, 1, 0.75))])
    assert estimate_floor_z(m) == pytest.approx(0.0, abs=1e-6)


def test_no_floor_raises() -> None:
    m = trimesh.Trimesh(vertices=[[0, 0, 0], [1, 0, 0], [0, 0, 1]], faces=[[0, 1, 2]])
    with pytest.raises(InputError, match="floor"):
        estimate_floor_z(m)


# -- ray engines ----------------------------------------------------------------------------------
def _random_rays(
    n: int, seed: int, centre: tuple[float, float, float]
) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    o = np.asarray(centre) + rng.uniform(-0.3, 0.3, size=(n, 3))
    return o, d


def test_numpy_engine_analytic_plane() -> None:
    plane = trimesh.Trimesh(
        vertices=[[-10, -10, 1], [10, -10, 1], [10, 10, 1], [-10, 10, 1]],
        faces=[[0, 1, 2], [0, 2, 3]],
    )
    eng = make_engine(plane, "numpy")
    pitch = np.radians([10, 30, 60, 90, -20])
    d = unit_directions(np.zeros(5), pitch)
    h = eng.intersect(np.zeros(3), d)
    expect = np.where(pitch > 0, 1.0 / np.sin(pitch), np.inf)
    np.testing.assert_allclose(h.distance, expect, rtol=1e-12)
    assert (h.triangle[:4] >= 0).all()
    assert h.triangle[4] == -1
    assert np.isnan(h.points[4]).all()
    np.testing.assert_allclose(h.points[:4, 2], 1.0)


@pytest.mark.parametrize("backend", ["embree", "open3d"])
def test_fast_engines_match_numpy(backend: str) -> None:
    if backend not in available_backends():
        pytest.skip(f"{backend} backend not installed")
    m = room(size=(4.0, 3.0))
    o, d = _random_rays(600, 1, (1.0, 1.0, 1.2))
    ref = make_engine(m, "numpy").intersect(o, d)
    got = make_engine(m, backend).intersect(o, d)
    assert got.triangle.shape == (600,)
    np.testing.assert_array_equal(got.hit, ref.hit)
    np.testing.assert_allclose(got.distance[ref.hit], ref.distance[ref.hit], atol=1e-4)
    np.testing.assert_allclose(got.points[ref.hit], ref.points[ref.hit], atol=1e-4)
    # On shared edges the triangle may differ; elsewhere the same face.
    assert (got.triangle == ref.triangle).mean() > 0.97


def test_engines_on_rays_from_outside_that_miss() -> None:
    m = box((0, 0, 0), (1, 1, 1))
    for b in available_backends():
        h = make_engine(m, b).intersect([[5, 5, 5], [-1, 0.5, 0.5]], [[1, 0, 0], [1, 0, 0]])
        assert h.triangle[0] == -1 and math.isinf(h.distance[0]), b
        assert h.distance[1] == pytest.approx(1.0, abs=1e-5), b


def test_engine_choice() -> None:
    m = box((0, 0, 0), (1, 1, 1))
    assert make_engine(m, "auto").name == available_backends()[0]
    with pytest.raises(InputError, match="ray backend"):
        make_engine(m, "optix")


def test_open3d_absent_is_clear() -> None:
    if "open3d" in available_backends():
        pytest.skip("open3d is installed here")
    with pytest.raises(NotAvailableError, match="open3d"):
        make_engine(box((0, 0, 0), (1, 1, 1)), "open3d")
