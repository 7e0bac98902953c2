"""Semantic mapping benchmarks: one JSON line per figure.

- ``semantic_frame_640x480_10_masks``: one 640 x 480 RGB-D frame with 10 instance masks aligned
  (depth -> colour, z-buffered), projected and fused into the map with
  ``SemanticFusion.integrate_rgbd`` (buffers kept between frames); ``two_calls_ms`` is the same
  frame as ``align_depth_to_color`` + ``integrate`` (a fresh aligned image per frame); peer: the
  10 ms budget of the paper's 10 Hz loop.
- ``align_depth_to_color``: the numba kernel against a pure-numpy z-buffer (np.minimum.at).
- ``project_pinhole``: full-frame projection against numpy back-projection + transform.
- ``angle_model_error_*``: horizontal position error of the paper's pixel-to-angle model against
  exact pinhole projection, at the image centre and at the edges (a plane 3 m ahead, and the
  real 7-Scenes frames when present).
- ``semantic_completeness_*`` / ``object_position_error``: a chair seen from behind only, then
  from three and eight sides (the paper: 68.7 % -> 94.1 %, 3.1 cm).

Run: ``.venv/bin/python bench/semantic.py [--repeat N]``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from augmap.geometry import Pose2, pose3_matrix
from augmap.grid.spec import GridSpec
from augmap.semantic.camera import Intrinsics, align_depth_to_color, align_depth_to_color_numpy
from augmap.semantic.detectors import GroundTruthDetector, RGBDFrame
from augmap.semantic.fusion import SemanticFusion
from augmap.semantic.projection import (
    camera_mount,
    map_from_camera,
    model_error_profile,
    project_pinhole,
)

# a D455-like pair: depth and colour at 640 x 480, 5.9 cm apart
DEPTH_K = Intrinsics(390.0, 390.0, 320.0, 240.0, 640, 480)
COLOR_K = Intrinsics(385.0, 385.0, 318.0, 242.0, 640, 480)
COLOR_FROM_DEPTH = pose3_matrix((-0.059, 0.0002, 0.0004), (0.001, -0.002, 0.0005, 1.0))
MOUNT = camera_mount(0.15, 0.0, 1.0, pitch=0.3)


def emit(
    bench: str,
    value: float,
    unit: str,
    peer: str | None = None,
    ratio: float | None = None,
    **extra: Any,
) -> None:
    row: dict[str, Any] = {
        "bench": bench,
        "value": round(value, 6),
        "unit": unit,
        "peer": peer,
        "ratio": None if ratio is None else round(ratio, 4),
    }
    row.update(extra)
    print(json.dumps(row), flush=True)


BEST: dict[str, float] = {}


def timeit(fn: Callable[[], object], repeat: int, key: str = "") -> float:
    """Median wall time (ms) of ``fn`` after one warm-up call (the fastest run goes to BEST)."""
    fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    if key:
        BEST[key] = round(float(np.min(ts) * 1e3), 3)
    return float(np.median(ts) * 1e3)


Boxes = list[tuple[int, str, tuple[float, float, float], tuple[float, float, float]]]


def render(boxes: Boxes, t: np.ndarray, k: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """z-depth and instance ids of a floor + axis-aligned boxes, camera map <- optical ``t``."""
    u, v = np.meshgrid(np.arange(k.width, dtype=np.float64), np.arange(k.height, dtype=np.float64))
    d = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], -1).reshape(-1, 3)
    d = d @ t[:3, :3].T
    o = t[:3, 3]
    best = np.full(d.shape[0], np.inf)
    inst = np.zeros(d.shape[0], np.int32)
    with np.errstate(divide="ignore", invalid="ignore"):
        tf = -o[2] / d[:, 2]
        ok = tf > 0
        best[ok] = tf[ok]
        for iid, _, lo, hi in boxes:
            a = (np.asarray(lo) - o) / d
            b = (np.asarray(hi) - o) / d
            tmin = np.nanmax(np.minimum(a, b), axis=1)
            tmax = np.nanmin(np.maximum(a, b), axis=1)
            hit = (tmax >= tmin) & (tmin > 0) & (tmin < best)
            best[hit] = tmin[hit]
            inst[hit] = iid
    depth = np.where(np.isfinite(best) & (best < 10.0), best, 0.0)
    inst[depth == 0] = 0
    return depth.reshape(k.shape).astype(np.float32), inst.reshape(k.shape)


def ten_boxes() -> Boxes:
    """Ten objects in two staggered rows (the back row taller), all in view."""
    names = ("chair", "table", "cabinet", "bin", "box")
    out: Boxes = []
    for i in range(10):
        back = i >= 5
        x = 3.4 if back else 1.8
        y = -1.25 + 0.5 * (i % 5) + (0.0 if back else 0.25)
        h = 1.1 if back else 0.5
        out.append((i + 1, names[i % 5], (x - 0.15, y - 0.15, 0.0), (x + 0.15, y + 0.15, h)))
    return out


def bench_frame(repeat: int) -> None:
    boxes = ten_boxes()
    pose = Pose2(0.0, 0.0, 0.0)
    t_color = map_from_camera(pose, MOUNT)
    t_depth = t_color @ np.linalg.inv(COLOR_FROM_DEPTH)
    depth, _ = render(boxes, t_depth, DEPTH_K)
    _, inst = render(boxes, t_color, COLOR_K)
    classes = {b[0]: b[1] for b in boxes}
    dets = GroundTruthDetector(min_pixels=1).detect(RGBDFrame(instance=inst, classes=classes))
    spec = GridSpec.covering((-1.0, -4.0, 8.0, 4.0), 0.05)
    fusion = SemanticFusion(spec)

    def loop() -> None:
        fusion.integrate_rgbd(depth, dets, DEPTH_K, COLOR_K, pose, MOUNT, COLOR_FROM_DEPTH)

    def two_calls() -> None:
        aligned = align_depth_to_color(depth, DEPTH_K, COLOR_K, COLOR_FROM_DEPTH)
        fusion.integrate(aligned, dets, COLOR_K, pose, MOUNT)

    ms = timeit(loop, repeat, "frame")
    two_ms = timeit(two_calls, repeat, "two_calls")
    emit(
        "semantic_frame_640x480_10_masks",
        ms,
        "ms",
        "10 ms budget (10 Hz loop)",
        ms / 10.0,
        masks=len(dets),
        mask_pixels=int(sum(d.area for d in dets)),
        best_ms=BEST["frame"],
        path="SemanticFusion.integrate_rgbd",
        two_calls_ms=round(two_ms, 3),
        two_calls_best_ms=BEST["two_calls"],
    )
    aligned = align_depth_to_color(depth, DEPTH_K, COLOR_K, COLOR_FROM_DEPTH)
    a_ms = timeit(
        lambda: align_depth_to_color(depth, DEPTH_K, COLOR_K, COLOR_FROM_DEPTH), repeat, "align"
    )
    p_ms = timeit(
        lambda: align_depth_to_color_numpy(depth, DEPTH_K, COLOR_K, COLOR_FROM_DEPTH),
        max(3, repeat // 3),
    )
    emit(
        "align_depth_to_color",
        a_ms,
        "ms",
        "numpy np.minimum.at z-buffer",
        a_ms / p_ms,
        peer_value=round(p_ms, 3),
        best_ms=BEST["align"],
    )
    f_ms = timeit(lambda: fusion.integrate(aligned, dets, COLOR_K, pose, MOUNT), repeat, "fuse")
    emit(
        "fusion_integrate",
        f_ms,
        "ms",
        "10 ms budget (10 Hz loop)",
        f_ms / 10.0,
        best_ms=BEST["fuse"],
    )
    pr_ms = timeit(lambda: project_pinhole(aligned, COLOR_K, pose, MOUNT), repeat, "proj")

    def numpy_project() -> np.ndarray:
        k = COLOR_K
        z = aligned.astype(np.float64)
        uu, vv = np.meshgrid(np.arange(k.width), np.arange(k.height))
        ok = z > 0
        pts = np.stack([(uu[ok] - k.cx) / k.fx * z[ok], (vv[ok] - k.cy) / k.fy * z[ok], z[ok]], 1)
        return pts @ t_color[:3, :3].T + t_color[:3, 3]

    np_ms = timeit(numpy_project, repeat)
    emit(
        "project_pinhole",
        pr_ms,
        "ms",
        "numpy back-projection + transform",
        pr_ms / np_ms,
        peer_value=round(np_ms, 3),
        best_ms=BEST["proj"],
    )


def bench_model_error() -> None:
    k = Intrinsics(585.0, 585.0, 319.5, 239.5, 640, 480)
    plane = np.full(k.shape, 3.0, np.float32)
    prof = model_error_profile(plane, k, camera_mount(z=1.0), bins=5)
    emit(
        "angle_model_error_centre",
        prof[0]["mean_m"],
        "m",
        "pinhole (exact)",
        None,
        scene="plane 3 m ahead",
        radius="0-20 %",
        p95_m=round(prof[0]["p95_m"], 4),
    )
    emit(
        "angle_model_error_edge",
        prof[-1]["mean_m"],
        "m",
        "pinhole (exact)",
        None,
        scene="plane 3 m ahead",
        radius="80-100 %",
        p95_m=round(prof[-1]["p95_m"], 4),
    )
    from augmap.datasets import dataset_path

    folder = dataset_path("rgbd", "7scenes-redkitchen", "frames")
    if folder is None:
        return
    from augmap.semantic.frames import list_frames, read_depth

    files = list_frames(folder)[::10]
    bins: list[list[float]] = [[] for _ in range(5)]
    for f in files:
        for i, b in enumerate(model_error_profile(read_depth(f.depth), k, camera_mount(z=1.0), 5)):
            if b["pixels"]:
                bins[i].append(b["mean_m"])
    emit(
        "angle_model_error_centre",
        float(np.mean(bins[0])),
        "m",
        "pinhole (exact)",
        None,
        scene=f"7-Scenes redkitchen, {len(files)} frames",
        radius="0-20 %",
    )
    emit(
        "angle_model_error_edge",
        float(np.mean(bins[-1])),
        "m",
        "pinhole (exact)",
        None,
        scene=f"7-Scenes redkitchen, {len(files)} frames",
        radius="80-100 %",
    )


def bench_completeness() -> None:
    from shapely.geometry import box

    from augmap.eval.metrics import object_iou, position_error, semantic_completeness

    k = Intrinsics(385.0, 385.0, 319.5, 239.5, 640, 480)
    cx, cy, s = 3.013, 0.021, 0.45
    chair: Boxes = [
        (1, "chair", (cx - s / 2, cy - s / 2, 0.0), (cx + s / 2, cy + s / 2, 0.45)),
        (1, "chair", (cx + s / 2 - 0.05, cy - s / 2, 0.45), (cx + s / 2, cy + s / 2, 0.9)),
    ]
    truth = box(cx - s / 2, cy - s / 2, cx + s / 2, cy + s / 2)
    spec = GridSpec.covering((0.0, -3.0, 6.0, 3.0), 0.05)
    mount = camera_mount(0.0, 0.0, 1.0, pitch=0.35)
    det = GroundTruthDetector(min_pixels=5)
    back = Pose2(cx + 1.8, cy, math.pi)
    oblique = Pose2(cx + 1.3, cy + 1.3, -3 * math.pi / 4)
    side = Pose2(cx, cy + 1.8, -math.pi / 2)
    ring = [
        Pose2(cx + 1.8 * math.cos(a), cy + 1.8 * math.sin(a), a + math.pi)
        for a in np.linspace(0, 2 * math.pi, 8, endpoint=False)
    ]
    for name, poses in (
        ("back_view", [back]),
        ("back_oblique_side", [back, oblique, side]),
        ("eight_views", ring),
    ):
        f = SemanticFusion(spec)
        for p in poses:
            d, inst = render(chair, map_from_camera(p, mount), k)
            f.integrate(
                d, det.detect(RGBDFrame(depth=d, instance=inst, classes={1: "chair"})), k, p, mount
            )
        comp = semantic_completeness(spec, f.class_mask("chair"), truth)
        emit(
            f"semantic_completeness_{name}",
            comp,
            "fraction",
            "paper: 0.687 one view, 0.941 multi-view",
            None,
            views=len(poses),
        )
        objs = [o for o in f.objects() if o.class_name == "chair"]
        if objs and len(poses) > 1:
            o = max(objs, key=lambda x: x.cells)
            emit(
                f"object_position_error_{name}",
                position_error(o.centroid, (cx, cy)),
                "m",
                "paper: 0.031 m",
                None,
                iou=round(object_iou(o, truth), 4),
                cell_m=spec.resolution,
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=30)
    args = ap.parse_args()
    bench_frame(args.repeat)
    bench_model_error()
    bench_completeness()


if __name__ == "__main__":
    main()
