"""The up axis from a mesh's floor (``hmd project --up auto``): accuracy and time.

One JSON object per line: {"bench", "value", "unit", ...}. Every figure is measured in this run:

- ``hmd_up_synthetic_err_deg``: generated rooms (3-10 m by 3-8 m, 2.4-3.2 m high, 2-8 pieces of
  furniture, 0-100 % of the ceiling meshed, vertex noise 0-2 cm), each in a random file frame
  (one of the six axis conventions, tilted 0-40 degrees about a random horizontal axis, turned
  about up at random); value: the median angle between the floor normal found and the truth;
  ``p95``, ``max``, ``wrong`` (rooms more than 2 degrees off) and ``wrong_unflagged`` (wrong and
  not reported as uncertain). Peer: the nearest of the six axes (what a fixed ``--up`` gives at
  best), ``peer_median``; ratio = ours / peer (lower is better).
- ``hmd_up_copyroom_err_deg``: the real copyroom scan against the up vector SOURCES.md gives;
  ``seconds``: the estimate's wall time (30,947 faces).
- ``hmd_up_depth_frames_err_deg``: meshes of ten real 7-Scenes depth frames each (ten disjoint
  sets) against the dataset's gravity direction: ``prior`` with the cameras' mean up as the
  prior (median and max), ``alone`` from the mesh alone, ``alone_wrong`` and
  ``alone_wrong_unflagged``.

    python bench/hmd_up.py [--rooms 60]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

from augmap.datasets import dataset_path
from augmap.hmd.mesh import load_mesh, up_transform
from augmap.hmd.upaxis import AMBIGUOUS_SHARE, estimate_up


def emit(**kw: object) -> None:
    """One figure as a JSON line."""
    print(json.dumps(kw), flush=True)


def quad(c: list[tuple[float, float, float]]) -> trimesh.Trimesh:
    """A planar quad, normal by the right-hand rule."""
    return trimesh.Trimesh(np.array(c, dtype=float), [[0, 1, 2], [0, 2, 3]], process=False)


def room(rng: np.random.Generator) -> trimesh.Trimesh:
    """A random room meshed from inside (z up, floor at 0), furniture without undersides."""
    sx, sy, h = rng.uniform(3, 10), rng.uniform(3, 8), rng.uniform(2.4, 3.2)
    ceil = rng.uniform(0.0, 1.0)
    parts = [
        quad([(0, 0, 0), (sx, 0, 0), (sx, sy, 0), (0, sy, 0)]),
        quad([(0, 0, 0), (0, 0, h), (sx, 0, h), (sx, 0, 0)]),
        quad([(0, sy, 0), (sx, sy, 0), (sx, sy, h), (0, sy, h)]),
        quad([(0, 0, 0), (0, sy, 0), (0, sy, h), (0, 0, h)]),
        quad([(sx, 0, 0), (sx, 0, h), (sx, sy, h), (sx, sy, 0)]),
    ]
    if ceil > 0.05:
        parts.append(quad([(0, 0, h), (0, sy * ceil, h), (sx, sy * ceil, h), (sx, 0, h)]))
    for _ in range(int(rng.integers(2, 9))):
        ex = rng.uniform([0.3, 0.3, 0.3], [2.0, 1.5, 2.0])
        lo = rng.uniform([0, 0, 0], [max(sx - ex[0], 0.01), max(sy - ex[1], 0.01), 0.0])
        b = trimesh.creation.box(extents=ex)
        b.apply_translation(lo + ex / 2)
        parts.append(trimesh.Trimesh(b.vertices, b.faces[b.face_normals[:, 2] > -0.5]))
    m = trimesh.util.concatenate(parts)
    v, f = trimesh.remesh.subdivide_to_size(m.vertices, m.faces, 0.25)
    v = v + rng.normal(0.0, rng.uniform(0.0, 0.02), v.shape)
    return trimesh.Trimesh(v, f, process=False)


def angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two directions (deg)."""
    c = float(a @ b / np.linalg.norm(a) / np.linalg.norm(b))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def synthetic(n: int, seed: int = 0) -> None:
    """The generated rooms (module docstring)."""
    rng = np.random.default_rng(seed)
    errs, peer, wrong, unflagged = [], [], 0, 0
    axes = ("x", "y", "z", "-x", "-y", "-z")
    for _ in range(n):
        axis = rng.normal(size=3)
        axis[2] = 0.0
        tilt = trimesh.transformations.rotation_matrix(math.radians(rng.uniform(0, 40)), axis)
        yaw = trimesh.transformations.rotation_matrix(rng.uniform(-math.pi, math.pi), (0, 0, 1))
        conv = np.linalg.inv(up_transform(str(rng.choice(axes))))
        to_file = conv @ tilt @ yaw
        truth = to_file[:3, :3] @ [0.0, 0.0, 1.0]
        est = estimate_up(room(rng).apply_transform(to_file))
        assert est is not None
        e = angle(np.array(est.up), truth)
        errs.append(e)
        peer.append(min(angle(np.array(v), truth) for v in np.vstack([np.eye(3), -np.eye(3)])))
        if e > 2.0:
            wrong += 1
            unflagged += est.runner_up <= AMBIGUOUS_SHARE
    med, pmed = float(np.median(errs)), float(np.median(peer))
    emit(
        bench="hmd_up_synthetic_err_deg",
        value=round(med, 3),
        unit="deg",
        p95=round(float(np.percentile(errs, 95)), 3),
        max=round(float(np.max(errs)), 3),
        rooms=n,
        wrong=wrong,
        wrong_unflagged=int(unflagged),
        peer="nearest axis",
        peer_median=round(pmed, 2),
        ratio=round(med / pmed, 4),
    )


def copyroom() -> None:
    """The real copyroom scan against SOURCES.md's up vector."""
    p = dataset_path("meshes", "copyroom", "copyroom_c2000_opt.ply")
    if p is None:
        emit(bench="hmd_up_copyroom_err_deg", skipped="copyroom mesh absent")
        return
    mesh = load_mesh(p)
    t = time.perf_counter()
    est = estimate_up(mesh)
    dt = time.perf_counter() - t
    assert est is not None
    emit(
        bench="hmd_up_copyroom_err_deg",
        value=round(angle(np.array(est.up), np.array([-0.005, -0.804, -0.595])), 3),
        unit="deg",
        seconds=round(dt, 3),
        faces=len(mesh.faces),
        runner_up=round(est.runner_up, 3),
    )


def depth_frames() -> None:
    """Ten disjoint sets of ten real depth frames, meshed, against the gravity direction."""
    root = dataset_path("rgbd", "7scenes-redkitchen")
    if root is None:
        emit(bench="hmd_up_depth_frames_err_deg", skipped="7-Scenes frames absent")
        return
    # the same meshing of the frames as the test suite's
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "hmd"))
    from test_upaxis import depth_frames_mesh

    up = -np.loadtxt(root / "gravity-direction.txt")
    prior, alone, wrong, unflagged = [], [], 0, 0
    for first in range(10):
        mesh, cam_up = depth_frames_mesh(root, every=10, step=6, first=first)
        a = estimate_up(mesh)
        b = estimate_up(mesh, near=cam_up, max_angle=math.radians(35.0))
        assert a is not None and b is not None
        prior.append(angle(np.array(b.up), up))
        alone.append(angle(np.array(a.up), up))
        if alone[-1] > 2.5:
            wrong += 1
            unflagged += a.runner_up <= AMBIGUOUS_SHARE
    emit(
        bench="hmd_up_depth_frames_err_deg",
        value=round(float(np.median(prior)), 3),
        unit="deg",
        prior_max=round(float(np.max(prior)), 3),
        alone_median=round(float(np.median(alone)), 3),
        alone_wrong=wrong,
        alone_wrong_unflagged=int(unflagged),
        sets=10,
    )


def main() -> None:
    """Run every figure."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rooms", type=int, default=60)
    args = ap.parse_args()
    synthetic(args.rooms)
    copyroom()
    depth_frames()


if __name__ == "__main__":
    main()
