"""The up axis from a mesh's floor (``--up auto``) and the tilted-floor warning.

Synthetic rooms are built as a headset meshes them (surfaces seen from inside: the floor and
tops face up, walls face in, the ceiling faces down, no undersides), then turned into y-up, z-up,
x-down frames and tilted; the real cases are the copyroom scan (SOURCES.md gives its up vector)
and a mesh made from real 7-Scenes depth frames (its gravity-direction.txt).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from augmap.cli import app
from augmap.grid.mapio import read_map
from augmap.hmd.mesh import (
    estimate_floor_z,
    load_mesh,
    load_mesh_with_report,
    rotation_to_up,
    up_transform,
)
from augmap.hmd.upaxis import estimate_up, up_warning

COPYROOM_UP = (-0.005, -0.804, -0.595)  # SOURCES.md: estimated up vector in mesh coordinates


def quad(corners: list[tuple[float, float, float]]) -> trimesh.Trimesh:
    """A planar quad (two triangles) with the winding given (normal by the right-hand rule)."""
    return trimesh.Trimesh(np.array(corners, dtype=float), [[0, 1, 2], [0, 2, 3]], process=False)


def seen_box(
    lo: tuple[float, float, float], hi: tuple[float, float, float]
) -> list[trimesh.Trimesh]:
    """A piece of furniture as a headset meshes it: top and sides, no underside."""
    b = trimesh.creation.box(extents=np.subtract(hi, lo))
    b.apply_translation(np.add(lo, hi) / 2.0)
    keep = b.face_normals[:, 2] > -0.5
    return [trimesh.Trimesh(b.vertices, b.faces[keep], process=False)]


def scanned_room(ceiling: float = 0.7, seed: int = 0) -> trimesh.Trimesh:
    """A 7 x 5 x 2.6 m room meshed from inside, z up, floor at z = 0: the floor, four walls,
    ``ceiling`` of the ceiling (headsets mesh only part of it), a table, a desk, a cabinet and a
    bed; vertices jittered by 5 mm (a headset mesh's noise)."""
    sx, sy, h = 7.0, 5.0, 2.6
    parts = [
        quad([(0, 0, 0), (sx, 0, 0), (sx, sy, 0), (0, sy, 0)]),  # floor, up
        quad([(0, 0, 0), (0, 0, h), (sx, 0, h), (sx, 0, 0)]),  # y = 0 wall, facing +y
        quad([(0, sy, 0), (sx, sy, 0), (sx, sy, h), (0, sy, h)]),  # facing -y
        quad([(0, 0, 0), (0, sy, 0), (0, sy, h), (0, 0, h)]),  # x = 0 wall, facing +x
        quad([(sx, 0, 0), (sx, 0, h), (sx, sy, h), (sx, sy, 0)]),  # facing -x
        quad([(0, 0, h), (0, sy * ceiling, h), (sx, sy * ceiling, h), (sx, 0, h)]),  # down
    ]
    parts += seen_box((2.0, 1.5, 0.72), (3.2, 2.5, 0.75))
    parts += seen_box((0.1, 3.8, 0.0), (1.7, 4.9, 0.76))
    parts += seen_box((5.9, 0.2, 0.0), (6.9, 0.8, 1.9))
    parts += seen_box((4.0, 3.0, 0.0), (6.0, 4.9, 0.5))
    mesh = trimesh.util.concatenate(parts)
    # subdivide so the jitter makes a noisy surface, not a few tilted triangles
    v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, 0.25)
    rng = np.random.default_rng(seed)
    v = v + rng.normal(0.0, 0.005, v.shape)
    return trimesh.Trimesh(v, f, process=False)


def rot(axis: tuple[float, float, float], deg: float) -> np.ndarray:
    """4x4 rotation by ``deg`` about ``axis``."""
    return np.asarray(trimesh.transformations.rotation_matrix(math.radians(deg), axis))


def angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two directions (deg)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    c = float(a @ b / np.linalg.norm(a) / np.linalg.norm(b))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


# the file frames: z-up -> file; each with a heading turn so no wall lies on an axis
FRAMES = {
    "z-up": rot((0, 0, 1), 23.0),
    "y-up": np.linalg.inv(up_transform("y")) @ rot((0, 0, 1), -61.0),
    "-x-up": np.linalg.inv(up_transform("-x")) @ rot((0, 0, 1), 130.0),
    "z-up tilted 10 deg": rot((1, 1, 0), 10.0) @ rot((0, 0, 1), 23.0),
    "y-up tilted 10 deg": np.linalg.inv(up_transform("y")) @ rot((0.3, 1, 0), -10.0),
    "tilted 36 deg (copyroom-like)": rot((1, 0.2, 0), 126.0),
}


@pytest.mark.parametrize("name", list(FRAMES))
def test_the_floor_normal_is_recovered_in_any_file_frame(name: str) -> None:
    to_file = FRAMES[name]
    mesh = scanned_room().apply_transform(to_file)
    truth = to_file[:3, :3] @ [0.0, 0.0, 1.0]
    est = estimate_up(mesh)
    assert est is not None
    assert angle(np.array(est.up), truth) < 0.3, (name, est.up, truth)
    assert est.floor_area == pytest.approx(35.0, rel=0.05)  # the floor alone, not the tops
    assert est.runner_up < 0.7  # a wall's cone is far behind
    # the floor's height along the normal: the floor plane passes through the file frame's
    # image of z = 0
    assert est.floor_offset == pytest.approx(float(to_file[:3, 3] @ truth), abs=0.01)


@pytest.mark.parametrize("name", list(FRAMES))
def test_up_auto_loads_a_level_mesh_with_its_floor_at_zero_and_no_warning(
    name: str, tmp_path: Path
) -> None:
    to_file = FRAMES[name]
    path = tmp_path / "room.ply"
    scanned_room(seed=1).apply_transform(to_file).export(path)
    mesh, report = load_mesh_with_report(path, up="auto")
    est = estimate_up(mesh)
    assert est is not None and angle(np.array(est.up), np.array([0, 0, 1.0])) < 0.3
    assert abs(estimate_floor_z(mesh) - float(np.asarray(report.transform)[2, 3])) < 1.0
    # the file -> z-up transform found is the true one up to a turn about z
    m = np.asarray(report.transform)[:3, :3] @ to_file[:3, :3]
    assert angle(m @ [0, 0, 1.0], np.array([0, 0, 1.0])) < 0.3
    assert up_warning(mesh, "--up auto") is None
    # and a wrong --up says so: the floor is tilted, missing, or faces elsewhere (upside down,
    # the ceiling looks level; on its side, a wall does)
    for wrong_up in ("x", "-z"):
        wrong, _ = load_mesh_with_report(path, up=wrong_up)
        msg = up_warning(wrong, f"--up {wrong_up}")
        assert msg is not None and "try --up auto" in msg, wrong_up


def test_an_exactly_y_up_mesh_gets_exactly_the_up_y_frame() -> None:
    to_file = np.linalg.inv(up_transform("y"))
    mesh = scanned_room().apply_transform(to_file)
    est = estimate_up(mesh)
    assert est is not None
    r = rotation_to_up(est.up)
    # the heading of --up y is kept: only the (sub-degree) tilt of the noise is taken out
    assert angle(r @ [1.0, 0, 0], up_transform("y")[:3, :3] @ [1.0, 0, 0]) < 0.3


@pytest.mark.parametrize("tilt", [1.0, 2.0, 4.0, 10.0])
def test_a_tilted_floor_warns_beyond_a_few_degrees(tilt: float) -> None:
    mesh = scanned_room().apply_transform(rot((0.6, 0.8, 0), tilt))
    mesh.metadata["file_name"] = "room.ply"
    msg = up_warning(mesh, "--up z")
    if tilt <= 2.0:
        assert msg is None
    else:
        assert msg is not None and f"tilted {tilt:.1f} deg" in msg and "room.ply" in msg
        # the rise across the floor: the floor's reach (4.3 m from its centre) times tan(tilt)
        rise = float(msg.split("rises ")[1].split(" m")[0])
        assert rise == pytest.approx(4.30 * math.tan(math.radians(tilt)), rel=0.1)


def test_the_ceiling_does_not_win_when_it_was_meshed_whole() -> None:
    # a fully meshed ceiling faces down with the floor's area: the tops decide
    mesh = scanned_room(ceiling=1.0).apply_transform(FRAMES["y-up tilted 10 deg"])
    est = estimate_up(mesh)
    truth = FRAMES["y-up tilted 10 deg"][:3, :3] @ [0.0, 0.0, 1.0]
    assert est is not None and angle(np.array(est.up), truth) < 0.3


def test_a_mesh_with_no_surface_near_the_axis_gives_none() -> None:
    mesh = quad([(0, 0, 0), (0, 0, 1), (1, 0, 1), (1, 0, 0)])  # one wall, facing +y
    assert estimate_up(mesh, near=(0, 0, 1), max_angle=math.radians(45)) is None
    est = estimate_up(mesh)
    assert est is not None and angle(np.array(est.up), np.array([0, 1.0, 0])) < 0.1


# -- real data --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def copyroom(dataset: Callable[..., Path]) -> Path:
    return dataset("meshes", "copyroom", "copyroom_c2000_opt.ply")


def test_copyroom_floor_normal_matches_the_published_up_vector(copyroom: Path) -> None:
    est = estimate_up(load_mesh(copyroom))
    assert est is not None
    assert angle(np.array(est.up), np.array(COPYROOM_UP)) < 1.0
    assert est.runner_up < 0.8


def test_copyroom_cli_up_auto_against_up_minus_y(copyroom: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    outs = {}
    for up in ("auto", "-y"):
        out = tmp_path / f"cr{up}.yaml"
        r = runner.invoke(
            app, ["hmd", "project", str(copyroom), "--out", str(out), "--up", up, "--json"]
        )
        assert r.exit_code == 0, r.output
        outs[up] = (r, read_map(out))
    auto, minus_y = outs["auto"][0], outs["-y"][0]
    assert "tilted" not in auto.stderr
    assert "tilted 36." in minus_y.stderr and "--up -y" in minus_y.stderr
    info = json.loads(auto.stdout.strip().splitlines()[-1])
    assert angle(np.array(info["up_found"]), np.array(COPYROOM_UP)) < 1.0
    # the level room: free floor and walls; the tilted one is a slanted slice, mostly walls
    c_auto, c_y = outs["auto"][1].counts(), outs["-y"][1].counts()
    assert c_auto["free"] > 1000 and c_auto["occupied"] > 1000
    assert c_auto["free"] > 1.5 * c_y["free"]


def depth_frames_mesh(
    root: Path, every: int = 5, step: int = 4, first: int = 0
) -> tuple[trimesh.Trimesh, np.ndarray]:
    """A mesh of real depth frames (each a grid of triangles between neighbouring pixels of
    similar depth, in the world frame of the poses) and the cameras' mean up (optical -y)."""
    k = np.loadtxt(root / "camera-intrinsics.txt")
    stems = sorted(p.name[: -len(".depth.png")] for p in (root / "frames").glob("*.depth.png"))
    vs, fs, ups, n = [], [], [], 0
    for stem in stems[first::every]:
        d = cv2.imread(str(root / "frames" / f"{stem}.depth.png"), cv2.IMREAD_UNCHANGED)
        d = np.where(d == 65535, 0, d).astype(np.float64)[::step, ::step] / 1000.0
        h, w = d.shape
        v, u = np.mgrid[0:h, 0:w] * step
        p = np.stack([(u - k[0, 2]) * d / k[0, 0], (v - k[1, 2]) * d / k[1, 1], d], -1)
        t = np.loadtxt(root / "frames" / f"{stem}.pose.txt")
        vs.append(p.reshape(-1, 3) @ t[:3, :3].T + t[:3, 3])
        ups.append(-t[:3, 1])
        i = np.arange(h * w).reshape(h, w)
        a, b, c, e = i[:-1, :-1], i[:-1, 1:], i[1:, :-1], i[1:, 1:]
        f = np.concatenate([np.stack([a, c, b], -1), np.stack([b, c, e], -1)]).reshape(-1, 3)
        z = d.reshape(-1)[f]
        ok = (z > 0).all(axis=1) & (np.ptp(z, axis=1) < 0.03 * z.max(axis=1) + 0.01)
        fs.append(f[ok] + n)
        n += h * w
    mesh = trimesh.Trimesh(np.concatenate(vs), np.concatenate(fs), process=False)
    return mesh, np.mean(ups, axis=0)


@pytest.mark.parametrize("first", [0, 5])
def test_real_depth_frames_floor_normal_with_the_cameras_as_prior(
    dataset: Callable[..., Path], first: int
) -> None:
    # two disjoint sets of ten real frames
    root = dataset("rgbd", "7scenes-redkitchen")
    gravity = np.loadtxt(root / "gravity-direction.txt")
    mesh, cam_up = depth_frames_mesh(root, every=10, step=6, first=first)
    # the cameras look down at the counters (their mean up is about 23 deg off): only a prior
    assert 15.0 < angle(cam_up, -gravity) < 35.0
    est = estimate_up(mesh, near=cam_up, max_angle=math.radians(35.0))
    assert est is not None
    assert angle(np.array(est.up), -gravity) < 2.5
    # without it, single views of cabinet fronts can hold about as much area as the floor and
    # the counters: the estimate is right, or it says it is unsure
    alone = estimate_up(mesh)
    assert alone is not None
    mesh.metadata["up_estimate"] = alone
    msg = up_warning(mesh, "--up auto")
    if angle(np.array(alone.up), -gravity) > 2.5:
        assert msg is not None and "uncertain" in msg


def test_exact_normals_of_larger_walls_do_not_hide_the_floor() -> None:
    # a noise-free 3 x 3 x 3.2 m room: each wall (9.6 m^2) holds more area than the floor and
    # the tops (9.5 m^2); exact normals fill one direction bin that every cone around it sees,
    # so each wall is a plateau of equal peaks that must count once, not crowd the floor out
    h = 3.2
    parts = [
        quad([(0, 0, 0), (3, 0, 0), (3, 3, 0), (0, 3, 0)]),
        quad([(0, 0, 0), (0, 0, h), (3, 0, h), (3, 0, 0)]),
        quad([(0, 3, 0), (3, 3, 0), (3, 3, h), (0, 3, h)]),
        quad([(0, 0, 0), (0, 3, 0), (0, 3, h), (0, 0, h)]),
        quad([(3, 0, 0), (3, 0, h), (3, 3, h), (3, 3, 0)]),
        quad([(0, 0, h), (0, 0.9, h), (3, 0.9, h), (3, 0, h)]),  # 30 % of the ceiling
        quad([(1, 1, 0.7), (2, 1, 0.7), (2, 1.5, 0.7), (1, 1.5, 0.7)]),  # a 0.5 m^2 top
    ]
    to_file = rot((1, 2, 0), 17.0)
    mesh = trimesh.util.concatenate(parts).apply_transform(to_file)
    est = estimate_up(mesh)
    assert est is not None
    assert angle(np.array(est.up), to_file[:3, :3] @ [0.0, 0, 1]) < 0.01
