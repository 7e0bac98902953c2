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


def _copy_frames(scene: Path, d: Path, names: list[str], poses: bool = True) -> None:
    d.mkdir(parents=True)
    for n in names:
        exts = ["depth.png", "color.jpg"] + (["pose.txt"] if poses else [])
        for ext in exts:
            shutil.copy(scene / "frames" / f"{n}.{ext}", d / f"{n}.{ext}")


NAMES = ["frame-000000", "frame-000010", "frame-000020"]


def test_depth_scale_poses_file_and_one_based_intrinsics_give_the_same_map(
    scene: Path, tmp_path: Path
) -> None:
    """TUM-scaled depth (1/5000 m) with --depth-scale, a TUM trajectory instead of pose files,
    and the same camera written 1-based with --one-based: the same map as the plain folder."""
    import cv2

    from augmap.geometry import matrix_to_quat

    ref_dir = tmp_path / "ref" / "frames"
    _copy_frames(scene, ref_dir, NAMES)
    shutil.copy(scene / "gravity-direction.txt", ref_dir.parent)
    k = Intrinsics.from_file(scene / "camera-intrinsics.txt")
    (ref_dir.parent / "camera-intrinsics.txt").write_text(
        f"{k.fx} 0 {k.cx}\n0 {k.fy} {k.cy}\n0 0 1\n"
    )
    alt_dir = tmp_path / "alt" / "frames"
    _copy_frames(scene, alt_dir, NAMES, poses=False)
    shutil.copy(scene / "gravity-direction.txt", alt_dir.parent)
    one_based = tmp_path / "K1.txt"
    one_based.write_text(f"{k.fx} 0 {k.cx + 1}\n0 {k.fy} {k.cy + 1}\n0 0 1\n")
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for i, n in enumerate(NAMES):
        raw = cv2.imread(str(scene / "frames" / f"{n}.depth.png"), cv2.IMREAD_UNCHANGED)
        tum = np.where((raw == 0) | (raw == 65535), 0, np.minimum(raw.astype(np.int64) * 5, 65000))
        cv2.imwrite(str(alt_dir / f"{n}.depth.png"), tum.astype(np.uint16))
        p = read_pose(scene / "frames" / f"{n}.pose.txt")
        q = matrix_to_quat(p[:3, :3])
        lines.append(f"{i * 0.033:.3f} " + " ".join(f"{v:.9f}" for v in (*p[:3, 3], *q)))
    traj = tmp_path / "traj.txt"
    traj.write_text("\n".join(lines) + "\n")
    runner = CliRunner()
    ra = runner.invoke(
        app, ["semantic", "project", "--frames", str(ref_dir), "--out", str(tmp_path / "a")]
    )
    assert ra.exit_code == 0, ra.output
    rb = runner.invoke(
        app,
        [
            "semantic",
            "project",
            "--frames",
            str(alt_dir),
            "--out",
            str(tmp_path / "b"),
            "--depth-scale",
            "0.0002",
            "--poses",
            str(traj),
            "--intrinsics",
            str(one_based),
            "--one-based",
        ],
    )
    assert rb.exit_code == 0, rb.output
    a, b = read_map(tmp_path / "a" / "semantic.yaml"), read_map(tmp_path / "b" / "semantic.yaml")
    assert a.spec.shape == b.spec.shape
    np.testing.assert_allclose(a.spec.origin, b.spec.origin, atol=1e-5)
    occ_a, occ_b = a.data >= 65, b.data >= 65
    assert np.count_nonzero(occ_a) > 300
    assert np.count_nonzero(occ_a & occ_b) / np.count_nonzero(occ_a | occ_b) > 0.97
    # without --one-based the principal point is a pixel off: a visibly different map
    rc = runner.invoke(
        app,
        [
            "semantic",
            "project",
            "--frames",
            str(alt_dir),
            "--out",
            str(tmp_path / "c"),
            "--depth-scale",
            "0.0002",
            "--poses",
            str(traj),
            "--intrinsics",
            str(one_based),
        ],
    )
    assert rc.exit_code == 0, rc.output
    sa = json.loads((tmp_path / "a" / "stats.json").read_text())
    sc = json.loads((tmp_path / "c" / "stats.json").read_text())
    assert sc["intrinsics"]["cx"] == pytest.approx(sa["intrinsics"]["cx"] + 1)
    # --max-depth drops the far points
    rd = runner.invoke(
        app,
        [
            "semantic",
            "project",
            "--frames",
            str(ref_dir),
            "--out",
            str(tmp_path / "d"),
            "--max-depth",
            "1.5",
        ],
    )
    assert rd.exit_code == 0, rd.output
    sd = json.loads((tmp_path / "d" / "stats.json").read_text())
    assert 0 < sd["points"] < 0.8 * sa["points"]


def test_a_fixed_camera_without_poses(tmp_path: Path) -> None:
    """--camera-height/--camera-pitch: a box rendered by a camera 1.0 m up, tilted 20 degrees,
    lands where it stands (the map's x along the camera's view, the floor at z = 0)."""
    import math

    import cv2

    from augmap.geometry import Pose2
    from augmap.semantic.projection import camera_mount
    from tests.semantic.scene import SMALL, Box, render

    mount = camera_mount(0.0, 0.0, 1.0, pitch=math.radians(20))
    box = Box(1, "box", (1.8, -0.25, 0.0), (2.3, 0.25, 0.6))
    depth, inst = render([box], Pose2(), SMALL, mount)
    d = tmp_path / "frames"
    d.mkdir()
    for i in range(2):
        cv2.imwrite(str(d / f"frame-00000{i}.depth.png"), np.rint(depth * 1000).astype(np.uint16))
        cv2.imwrite(str(d / f"frame-00000{i}.png"), inst.astype(np.uint16))
    (d / "classes.json").write_text('{"1": "box"}')
    (tmp_path / "K.txt").write_text(f"{SMALL.fx} 0 {SMALL.cx}\n0 {SMALL.fy} {SMALL.cy}\n0 0 1\n")
    out = tmp_path / "out"
    r = CliRunner().invoke(
        app,
        [
            "semantic",
            "project",
            "--frames",
            str(d),
            "--intrinsics",
            str(tmp_path / "K.txt"),
            "--camera-height",
            "1.0",
            "--camera-pitch",
            "20",
            "--masks",
            str(d),
            "--out",
            str(out),
        ],
    )
    assert r.exit_code == 0, r.output
    (feat,) = json.loads((out / "objects.geojson").read_text())["features"]
    cx, cy = feat["properties"]["centroid"]
    # the camera sees the box's front and top: the footprint starts at its front face
    assert 1.78 < min(x for x, _ in feat["geometry"]["coordinates"][0]) < 1.83
    assert abs(cy) < 0.02 and 1.8 < cx < 2.3
    assert feat["properties"]["times_seen"] == 2
    stats = json.loads((out / "stats.json").read_text())
    assert stats["floor_m"] == 0.0
    # a pitch out of range is refused with the option named
    r = CliRunner().invoke(
        app,
        [
            "semantic",
            "project",
            "--frames",
            str(d),
            "--intrinsics",
            str(tmp_path / "K.txt"),
            "--camera-height",
            "1.0",
            "--camera-pitch",
            "95",
            "--out",
            str(out),
        ],
    )
    assert r.exit_code != 0 and "camera pitch" in str(r.exception)


def test_bad_trajectory_files_are_named(tmp_path: Path) -> None:
    from augmap.semantic.frames import read_trajectory

    p = tmp_path / "traj.txt"
    p.write_text("0 1 2 3 0 0 0 1\n0 1 2\n")
    with pytest.raises(InputError, match=r"traj\.txt:2: a pose line has 7 or 8"):
        read_trajectory(p)
    p.write_text("0 1 2 3 0 0 0 0\n")
    with pytest.raises(InputError, match=r"traj\.txt:1: the quaternion"):
        read_trajectory(p)
    p.write_text("1 0 0 0 0 2 0 0 0 0 1 0\n")
    with pytest.raises(InputError, match="not a proper rotation"):
        read_trajectory(p)
    p.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(InputError, match="this is binary data, not a poses file"):
        read_trajectory(p)
    poses = read_trajectory(_write(tmp_path / "k.txt", "1 0 0 1 0 1 0 2 0 0 1 3\n"))
    np.testing.assert_allclose(poses[0][:3, 3], [1, 2, 3])


def _write(p: Path, text: str) -> Path:
    p.write_text(text)
    return p
