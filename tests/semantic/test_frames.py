"""Real 7-Scenes frames: readers, the gravity-aligned map frame, cross-frame agreement, CLI."""

from __future__ import annotations

import itertools
import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from augmap.cli import app
from augmap.errors import InputError
from augmap.grid.mapio import read_map
from augmap.semantic.camera import Intrinsics
from augmap.semantic.frames import (
    estimate_floor,
    frame_consistency,
    gravity_transform,
    list_frames,
    read_depth,
    read_gravity,
    read_pose,
)

Get = Callable[..., Path]


@pytest.fixture(scope="module")
def scene(dataset: Get) -> Path:
    return dataset("rgbd", "7scenes-redkitchen")


def test_reads_the_frame_folder(scene: Path) -> None:
    files = list_frames(scene / "frames")
    assert len(files) == 100 and files[0].name == "frame-000000"
    assert all(f.color is not None for f in files)
    d = read_depth(files[0].depth)
    assert d.dtype == np.float32 and d.shape == (480, 640)
    assert 0.5 < float(np.median(d[d > 0])) < 4.0  # metres, not millimetres
    p = read_pose(files[0].pose)
    np.testing.assert_allclose(p[:3, :3] @ p[:3, :3].T, np.eye(3), atol=1e-12)


def test_gravity_transform_makes_z_up_and_the_floor_flat(scene: Path) -> None:
    g = read_gravity(scene / "gravity-direction.txt")
    t = gravity_transform(g, read_pose(scene / "frames" / "frame-000000.pose.txt")[:3, 2])
    np.testing.assert_allclose(t[:3, :3] @ g, [0, 0, -1], atol=1e-9)
    np.testing.assert_allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-12)
    assert np.linalg.det(t[:3, :3]) == pytest.approx(1.0)
    # the floor is a horizontal plane: the lowest points of a frame that sees it lie at one height
    from augmap.semantic.projection import project

    intr = Intrinsics.from_file(scene / "camera-intrinsics.txt")
    f = list_frames(scene / "frames")[0]
    pts = project(read_depth(f.depth), intr, t @ read_pose(f.pose), stride=4)
    floor = estimate_floor(pts.z)
    near_floor = pts.z[np.abs(pts.z - floor) < 0.1]
    assert near_floor.size > 500
    assert float(np.std(near_floor)) < 0.03  # flat to a few cm: gravity really is vertical
    assert -1.7 < floor < -1.3  # the first camera was held about 1.5 m above the floor


def test_overlapping_frames_land_in_the_same_cells(scene: Path) -> None:
    """Band points of frame k that frame k+1 also sees lie within 2 cm (median) of its points."""
    files = list_frames(scene / "frames")
    intr = Intrinsics.from_file(scene / "camera-intrinsics.txt")
    t = gravity_transform(read_gravity(scene / "gravity-direction.txt"))
    t[2, 3] = 1.5  # floor near z = 0
    medians, p90s = [], []
    for a, b in itertools.pairwise(files[:9]):
        c = frame_consistency(
            read_depth(a.depth),
            t @ read_pose(a.pose),
            read_depth(b.depth),
            t @ read_pose(b.pose),
            intr,
            (0.05, 2.0),
            stride=4,
        )
        assert c["shared"] > 1000
        medians.append(c["median_m"])
        p90s.append(c["p90_m"])
    # measured on this data: median about 0.3 cm, p90 about 1 cm (the cell is 5 cm)
    assert float(np.median(medians)) < 0.02
    assert float(np.median(p90s)) < 0.05


def test_bad_pose_and_gravity_files_are_named(tmp_path: Path) -> None:
    p = tmp_path / "frame-000001.pose.txt"
    p.write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0\n")
    with pytest.raises(InputError, match=r"frame-000001.pose.txt:4: pose row has 3 numbers"):
        read_pose(p)
    p.write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n")
    with pytest.raises(InputError, match="3 rows, expected 4"):
        read_pose(p)
    p.write_text("2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    with pytest.raises(InputError, match="not a proper rotation"):
        read_pose(p)
    p.write_text("1 0 0 0\n0 1 0 nan?\n0 0 1 0\n0 0 0 1\n")
    with pytest.raises(InputError, match=":2: not a number"):
        read_pose(p)
    g = tmp_path / "g.txt"
    g.write_text("0 0 0\n")
    with pytest.raises(InputError, match="not all zero"):
        read_gravity(g)
    with pytest.raises(InputError, match=r"no frame-XXXXXX\.depth\.png"):
        list_frames(tmp_path)
    (tmp_path / "frame-000002.depth.png").write_bytes(b"")
    with pytest.raises(InputError, match="no pose file"):
        list_frames(tmp_path)


def test_cli_projects_a_real_folder(scene: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    r = CliRunner().invoke(
        app,
        [
            "semantic",
            "project",
            "--frames",
            str(scene / "frames"),
            "--out",
            str(out),
            "--every",
            "10",
            "--band",
            "0.1",
            "1.8",
        ],
    )
    assert r.exit_code == 0, r.output
    assert "frames" in r.output and "agree within" in r.output
    m = read_map(out / "semantic.yaml")
    counts = m.counts()
    assert counts["occupied"] > 200 and counts["free"] > 50
    stats = json.loads((out / "stats.json").read_text())
    assert stats["frames"] == 10 and stats["band"] == [0.1, 1.8]
    assert stats["consecutive_consistency"]["median_m"] < 0.05
    assert json.loads((out / "objects.geojson").read_text())["features"] == []
    assert (out / "semantic.png").stat().st_size > 1000
    # projecting into a given map keeps that map's grid
    r2 = CliRunner().invoke(
        app,
        [
            "semantic",
            "project",
            "--frames",
            str(scene / "frames"),
            "--out",
            str(tmp_path / "o2"),
            "--map",
            str(out / "semantic.yaml"),
            "--max-frames",
            "3",
            "--model",
            "angle",
        ],
    )
    assert r2.exit_code == 0, r2.output
    assert read_map(tmp_path / "o2" / "semantic.yaml").spec == m.spec


def test_cli_bad_input(scene: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    r = runner.invoke(
        app,
        ["semantic", "project", "--frames", str(tmp_path / "none"), "--out", str(tmp_path / "o")],
    )
    assert r.exit_code != 0 and "does not exist" in str(r.exception)
    r = runner.invoke(
        app,
        [
            "semantic",
            "project",
            "--frames",
            str(scene / "frames"),
            "--out",
            str(tmp_path / "o"),
            "--model",
            "fisheye",
        ],
    )
    assert isinstance(r.exception, InputError) and "--model" in str(r.exception)
    # a folder without gravity file nor --transform
    d = tmp_path / "frames"
    d.mkdir()
    for ext in ("depth.png", "pose.txt"):
        shutil.copy(scene / "frames" / f"frame-000000.{ext}", d / f"frame-000000.{ext}")
    shutil.copy(scene / "camera-intrinsics.txt", tmp_path / "camera-intrinsics.txt")
    r = runner.invoke(
        app, ["semantic", "project", "--frames", str(d), "--out", str(tmp_path / "o")]
    )
    assert isinstance(r.exception, InputError) and "--transform" in str(r.exception)
    tf = tmp_path / "t.txt"
    tf.write_text("1 0 0 0\n0 1 0 0\n0 0 1 1.5\n0 0 0 1\n")
    r = runner.invoke(
        app,
        [
            "semantic",
            "project",
            "--frames",
            str(d),
            "--out",
            str(tmp_path / "o"),
            "--transform",
            str(tf),
        ],
    )
    assert r.exit_code == 0, r.output


def test_cli_with_an_onnx_detector_fuses_objects(scene: Path, tmp_path: Path) -> None:
    from tests.semantic.test_detectors import build_model, known_outputs

    out0, out1 = known_outputs()
    model = build_model(tmp_path / "tiny.onnx", out0, out1, "{0: 'chair', 1: 'person'}")
    out = tmp_path / "out"
    r = CliRunner().invoke(
        app,
        [
            "semantic",
            "project",
            "--frames",
            str(scene / "frames"),
            "--out",
            str(out),
            "--max-frames",
            "3",
            "--onnx",
            str(model),
        ],
    )
    assert r.exit_code == 0, r.output
    feats = json.loads((out / "objects.geojson").read_text())["features"]
    classes = {f["properties"]["class"] for f in feats}
    assert "chair" in classes
    acts = {f["properties"]["class"]: f["properties"]["action"] for f in feats}
    assert acts["chair"] == "occupy"
    assert all(f["properties"]["views"] >= 1 for f in feats)


def test_alignment_to_an_identical_colour_camera_changes_nothing(
    scene: Path, tmp_path: Path
) -> None:
    from augmap.semantic.frames import project_folder

    ident = np.eye(4)
    a = project_folder(scene / "frames", max_frames=3)
    b = project_folder(
        scene / "frames",
        max_frames=3,
        color_from_depth=ident,
        color_intrinsics=Intrinsics.from_file(scene / "camera-intrinsics.txt"),
    )
    assert b.stats["aligned_to_color"] and not a.stats["aligned_to_color"]
    np.testing.assert_array_equal(a.fusion.hits, b.fusion.hits)
    # a colour camera 2.5 cm to the side: the same surfaces, slightly different pixels
    shifted = np.eye(4)
    shifted[0, 3] = -0.025
    c = project_folder(scene / "frames", max_frames=3, color_from_depth=shifted)
    occ_a = a.fusion.obstacle_int8() >= 65
    occ_c = c.fusion.obstacle_int8() >= 65
    assert np.count_nonzero(occ_a & occ_c) / np.count_nonzero(occ_a | occ_c) > 0.8
