"""Head-pose files: TUM, pose folders and zips, malformed entries skipped and counted."""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import numpy as np
import pytest

from augmap.errors import InputError
from augmap.hmd.mesh import up_transform
from augmap.hmd.poses import read_pose_dir, read_poses, read_tum, transform_poses

GOOD = "1 0 0 0.5\n0 1 0 1.5\n0 0 1 1.6\n0 0 0 1\n"


def test_pose_folder_sorted_and_bad_files_counted(tmp_path: Path) -> None:
    (tmp_path / "frame-000002.pose.txt").write_text(GOOD.replace("0.5", "2.5"))
    (tmp_path / "frame-000001.pose.txt").write_text(GOOD)
    (tmp_path / "frame-000003.pose.txt").write_text(
        "-1.#IND -1.#IND -1.#IND -1.#IND\n-1.#IND -1.#IND -1.#IND -1.#IND\n"
        "-1.#INF -1.#INF -1.#INF -1.#INF\n-1.#IND -1.#IND -1.#IND -1.#IND\n"
    )
    (tmp_path / "frame-000004.pose.txt").write_text("1 0 0 0\n0 1 0 0\n")
    (tmp_path / "frame-000005.pose.txt").write_text(GOOD.replace("0 1 0 1.5", "0 2 0 1.5"))
    (tmp_path / "notes.txt").write_text("ignored")
    s = read_poses(tmp_path)
    assert s.names == ["frame-000001.pose.txt", "frame-000002.pose.txt"]
    np.testing.assert_array_equal(s.stamps, [1.0, 2.0])
    assert s.poses[1, 0, 3] == 2.5
    reasons = dict(s.skipped)
    assert "'-1.#IND' is not a number" in reasons["frame-000003.pose.txt"]
    assert "8 numbers" in reasons["frame-000004.pose.txt"]
    assert "orthonormal" in reasons["frame-000005.pose.txt"]


def test_pose_zip(tmp_path: Path) -> None:
    z = tmp_path / "poses.zip"
    with zipfile.ZipFile(z, "w") as f:
        f.writestr("seq/frame-000010.pose.txt", GOOD)
        f.writestr("seq/frame-000011.pose.txt", "garbage")
        f.writestr("seq/info.txt", "x")
    s = read_poses(z)
    assert len(s) == 1 and s.stamps[0] == 10.0
    assert s.skipped[0][0] == "frame-000011.pose.txt"
    assert len(s.every(1)) == 1
    with pytest.raises(InputError, match="stride"):
        s.every(0)


def test_tum_lines(tmp_path: Path) -> None:
    p = tmp_path / "path.txt"
    q = (0.0, 0.0, math.sin(0.25), math.cos(0.25))
    p.write_text(
        "# t x y z qx qy qz qw\n"
        f"1.0 1 2 1.6 {q[0]} {q[1]} {q[2]} {q[3]}\n"
        "2.0 1 2 1.6 0 0 0\n"  # 7 fields
        "3.0 1 2 nan 0 0 0 1\n"
        "4.0 1 2 x 0 0 0 1\n"
        "5.0 1 2 1.6 0 0 0 2\n"
    )
    s = read_tum(p)
    assert len(s) == 1
    assert s.poses[0, 0, 3] == 1.0 and s.poses[0, 2, 3] == 1.6
    assert math.atan2(s.poses[0, 1, 0], s.poses[0, 0, 0]) == pytest.approx(0.5)
    lines = [name.split(":")[1] for name, _ in s.skipped]
    assert lines == ["3", "4", "5", "6"]


def test_missing_inputs(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"none: no such pose file, folder or \.zip"):
        read_poses(tmp_path / "none")
    with pytest.raises(InputError, match=r"no \.pose\.txt"):
        read_pose_dir(tmp_path)
    bad = tmp_path / "bad.zip"
    bad.write_text("not a zip")
    with pytest.raises(InputError, match="not a readable zip"):
        read_pose_dir(bad)


def test_transform_poses_follows_the_mesh_frame() -> None:
    pose = np.eye(4)
    pose[:3, 3] = [1.0, 1.6, -2.0]  # y-up file: 1.6 m up
    m = up_transform("y")
    out = transform_poses(m, pose[None])[0]
    np.testing.assert_allclose(out[:3, 3], [1.0, 2.0, 1.6])
    np.testing.assert_allclose(out[:3, :3], m[:3, :3])
    mirror = up_transform("y", left_handed=True)
    o2 = transform_poses(mirror, pose[None])[0]
    assert np.linalg.det(o2[:3, :3]) == pytest.approx(1.0)
    np.testing.assert_allclose(o2[:3, 0], mirror[:3, :3] @ [1, 0, 0])
    np.testing.assert_allclose(o2[:3, 2], mirror[:3, :3] @ [0, 0, 1])
