"""Real data: the BundleFusion copyroom scan with its real camera path as head poses.

The mesh is not gravity-aligned; SOURCES.md gives its up vector in mesh coordinates, which
becomes a ``--transform`` matrix here. The camera path (4,480 poses, one malformed) is read from
the zip in place.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.ndimage import binary_dilation, binary_erosion
from typer.testing import CliRunner

from augmap.cli import app
from augmap.grid.mapio import read_map
from augmap.grid.occupancy import OCCUPIED
from augmap.grid.spec import GridSpec
from augmap.hmd.mesh import available_backends, estimate_floor_z, load_mesh, make_engine
from augmap.hmd.poses import PoseSeries, read_poses, transform_poses
from augmap.hmd.project import grid_for_mesh
from augmap.hmd.sensor import HmdSensorConfig, VirtualLidar, full_projection, optical_to_head

UP = (-0.005, -0.804, -0.595)  # SOURCES.md: estimated up vector in mesh coordinates


def up_to_z(up: tuple[float, float, float]) -> np.ndarray:
    """4x4 rotation taking ``up`` to +z (Rodrigues)."""
    u = np.asarray(up, dtype=float)
    u /= np.linalg.norm(u)
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(u, z)
    s, c = np.linalg.norm(v), float(u @ z)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    m = np.eye(4)
    m[:3, :3] = np.eye(3) + k + k @ k * ((1 - c) / s**2)
    return m


@pytest.fixture(scope="module")
def files(dataset: Callable[..., Path]) -> tuple[Path, Path]:
    return (
        dataset("meshes", "copyroom", "copyroom_c2000_opt.ply"),
        dataset("meshes", "copyroom", "copyroom_gt_poses.zip"),
    )


@pytest.fixture(scope="module")
def transform_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("copyroom") / "up.txt"
    np.savetxt(p, up_to_z(UP), header="copyroom mesh -> z up")
    return p


@pytest.fixture(scope="module")
def scene(
    files: tuple[Path, Path], transform_file: Path
) -> tuple[trimesh.Trimesh, PoseSeries, np.ndarray]:
    mesh = load_mesh(files[0], transform=transform_file)
    series = read_poses(files[1])
    heads = optical_to_head(transform_poses(np.loadtxt(transform_file), series.poses))
    return mesh, series, heads


def test_mesh_and_path_load(scene: tuple[trimesh.Trimesh, PoseSeries, np.ndarray]) -> None:
    mesh, series, heads = scene
    assert len(mesh.faces) == 30947
    assert len(series) == 4479
    assert [name for name, _ in series.skipped] == ["frame-001655.pose.txt"]
    floor = estimate_floor_z(mesh)
    height = heads[:, 2, 3] - floor
    # SOURCES.md: the camera is 0.8-1.7 m above the floor.
    assert 0.75 < height.min() < 0.9 and 1.6 < height.max() < 1.8
    # The camera looks roughly horizontally: gaze within 60 deg of the horizon on most frames.
    assert (np.abs(heads[:, 2, 0]) < np.sin(np.radians(60))).mean() > 0.95


@pytest.mark.slow
def test_rays_mode_agrees_with_full_projection(
    scene: tuple[trimesh.Trimesh, PoseSeries, np.ndarray],
) -> None:
    mesh, _, heads = scene
    floor = estimate_floor_z(mesh)
    spec = grid_for_mesh(mesh, 0.05)
    cfg = HmdSensorConfig(floor_z=floor)
    full = full_projection(mesh, spec, cfg.z_min, cfg.z_max, floor_z=floor)
    lidar = VirtualLidar(spec, cfg)
    engine = make_engine(mesh)
    for h in heads[::40]:  # 112 sweeps along the real path
        lidar.observe(engine, h)
    tri = lidar.layer_trinary()
    occ_r, occ_f = tri == OCCUPIED, full == OCCUPIED
    iou = (occ_r & occ_f).sum() / (occ_r | occ_f).sum()
    assert iou > 0.92  # measured 0.95
    # Nothing is marked away from in-band geometry.
    assert not (occ_r & ~binary_dilation(occ_f, np.ones((3, 3), bool))).any()
    # Free cells over in-band geometry: inside it (one cell in from its border) almost none
    # (measured 6 of ~1400), and at its borders (a cell partly covered by a table edge) few
    # (measured 2 % of the in-band cells).
    inner = binary_erosion(occ_f, np.ones((3, 3), bool))
    assert ((tri == 0) & inner).sum() <= 12
    assert ((tri == 0) & occ_f).sum() <= 0.03 * occ_f.sum()
    # and the walk covered the room's free floor
    assert (tri == 0).sum() > 0.8 * (full == 0).sum()


def test_engines_agree_on_a_real_sweep(
    scene: tuple[trimesh.Trimesh, PoseSeries, np.ndarray],
) -> None:
    mesh, _, heads = scene
    lidar = VirtualLidar(GridSpec(0.05, 10, 10), HmdSensorConfig(floor_z=0.0))
    p, d, _ = lidar.rays(heads[1000])
    backends = [b for b in available_backends() if b != "numpy"]
    hits = {b: make_engine(mesh, b).intersect(p, d) for b in backends}
    ref = make_engine(mesh, "numpy").intersect(p, d[::97])
    for b, h in hits.items():
        assert h.hit.mean() > 0.9, b  # the scan has holes (windows, unscanned corners)
        assert (h.hit == hits[backends[0]].hit).mean() > 0.999
        sub = h.distance[::97]
        both = np.isfinite(sub) & np.isfinite(ref.distance)
        np.testing.assert_allclose(sub[both], ref.distance[both], atol=2e-4, err_msg=b)
        assert (h.triangle[::97] == ref.triangle).mean() > 0.99, b


@pytest.mark.slow
def test_cli_on_the_real_path(
    files: tuple[Path, Path], transform_file: Path, tmp_path: Path
) -> None:
    out = tmp_path / "copyroom.yaml"
    r = CliRunner().invoke(
        app,
        [
            "hmd",
            "project",
            str(files[0]),
            "--out",
            str(out),
            "--transform",
            str(transform_file),
            "--poses",
            str(files[1]),
            "--pose-frame",
            "optical",
            "--every",
            "100",
            "--json",
            "--quiet",
        ],
    )
    assert r.exit_code == 0, r.output
    info = json.loads(r.stdout.strip().splitlines()[-1])
    assert info["skipped_poses"] == 1 and info["sweeps"] == 45
    m = read_map(out)
    assert m.counts()["occupied"] > 1500 and m.counts()["free"] > 1000
    assert (tmp_path / "copyroom.png").stat().st_size > 1000
