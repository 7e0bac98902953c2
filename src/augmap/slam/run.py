"""Run the mapper over a whole log and write the results (the body of ``augmap slam``).

Outputs in the folder: ``map.yaml`` + ``map.pgm`` (nav2 trinary), ``map.png`` (picture with the
trajectory), ``trajectory.txt`` (TUM, one line per input scan), ``posegraph.json``, ``stats.json``
and ``config.yaml`` (the configuration used).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
import tracemalloc
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from augmap.errors import InputError
from augmap.geometry import Pose2
from augmap.slam.config import SlamConfig
from augmap.slam.logs import ScanRecord
from augmap.slam.mapper import Mapper


@dataclass
class LoadedLog:
    """Scans of a log or bag plus what the reader reported."""

    path: Path
    scans: list[ScanRecord]
    bad_lines: list[tuple[int, str]]
    kind: str
    stopped: str | None = None  # why a damaged log was read only up to a point (skip_bad_lines)


def is_bag(path: Path) -> bool:
    """ROS 1 ``.bag``, MCAP, or a ROS 2 bag folder (``metadata.yaml``)."""
    return path.suffix in (".bag", ".mcap", ".db3") or (
        path.is_dir() and (path / "metadata.yaml").is_file()
    )


def load_scans(
    path: str | Path,
    skip_bad_lines: bool = False,
    scan_topic: str | None = None,
    odom_topic: str | None = None,
    angle_increment_deg: float | None = None,
) -> LoadedLog:
    """Read a CARMEN log or a ROS bag (chosen by the path).

    ``angle_increment_deg`` replaces every scan's angular step (keeping its first beam's angle):
    for scans whose driver or converter wrote the step wrong (a 180-beam, 1 deg scan stored as
    spanning 180 deg end to end).
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file or folder")
    if angle_increment_deg is not None and not (
        math.isfinite(angle_increment_deg) and 0.0 < abs(angle_increment_deg) <= 10.0
    ):
        raise InputError(
            f"--angle-increment must be a beam spacing in degrees (0 < |step| <= 10), got "
            f"{angle_increment_deg}"
        )
    if is_bag(p):
        from augmap.slam.bags import read_bag

        bag = read_bag(p, scan_topic=scan_topic, odom_topic=odom_topic)
        loaded = LoadedLog(p, bag.scans, [], "bag")
    else:
        from augmap.slam.logs import read_carmen

        log = read_carmen(p, skip_bad_lines=skip_bad_lines)
        loaded = LoadedLog(p, log.scans, log.bad_lines, "carmen", log.stopped)
    if angle_increment_deg is not None:
        step = math.radians(angle_increment_deg)
        loaded.scans = [dataclasses.replace(s, angle_increment=step) for s in loaded.scans]
    return loaded


def log_duration(scans: Sequence[ScanRecord]) -> float:
    """Time spanned by the scans (s)."""
    if len(scans) < 2:
        return 0.0
    ts = np.array([s.timestamp for s in scans])
    return float(ts.max() - ts.min())


def run_mapper(
    scans: Sequence[ScanRecord],
    config: SlamConfig | None = None,
    progress: Callable[[int], None] | None = None,
    measure_memory: bool = False,
    on_scan: Callable[[Mapper, ScanRecord, Pose2], None] | None = None,
) -> tuple[Mapper, dict[str, Any]]:
    """Feed every scan, finish, and return the mapper with run statistics.

    ``on_scan(mapper, scan, pose)`` sees each scan with the pose the mapper returned (for a
    recording, :class:`augmap.viewer.slamrec.SlamRecording`).
    """
    if measure_memory:
        tracemalloc.start()
    mapper = Mapper(config)
    t0 = time.perf_counter()
    for i, s in enumerate(scans):
        pose = mapper.add_scan(s)
        if on_scan is not None:
            on_scan(mapper, s, pose)
        if progress is not None:
            progress(i + 1)
    mapper.finish()
    wall = time.perf_counter() - t0
    dur = log_duration(scans)
    stats: dict[str, Any] = mapper.stats()
    stats.update(
        {
            "wall_s": round(wall, 3),
            "log_duration_s": round(dur, 3),
            "realtime_factor": round(dur / wall, 2) if wall > 0 else None,
        }
    )
    if measure_memory:
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        stats["peak_traced_mb"] = round(peak / 2**20, 1)
    return mapper, stats


Edge = tuple[tuple[float, float], tuple[float, float]]


def loop_edges(mapper: Mapper) -> tuple[list[Edge], list[Edge]]:
    """Loop-closure edges as (submap origin, scan position) in the map frame: those kept in the
    graph and those removed as inconsistent."""
    gone = set(mapper.graph.removed)
    kept: list[Edge] = []
    removed: list[Edge] = []
    for i, c in enumerate(mapper.graph.constraints):
        if c.kind != "loop":
            continue
        s = mapper.graph.submaps.get(c.a[1])
        n = mapper.graph.nodes.get(c.b[1])
        if s is None or n is None:
            continue
        edge = ((s.x, s.y), (n.x, n.y))
        (removed if i in gone else kept).append(edge)
    return kept, removed


def write_outputs(
    mapper: Mapper,
    out: str | Path,
    stats: dict[str, Any],
    frame: str = "robot",
    resolution: float | None = None,
) -> dict[str, Path]:
    """Write map, picture, trajectory, pose graph, stats and config into ``out``."""
    from augmap.grid.mapio import write_map
    from augmap.grid.render import MapPicture
    from augmap.slam.evaluate import write_tum

    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    spec, data = mapper.occupancy(resolution)
    paths: dict[str, Path] = {}
    paths["map"] = write_map(d / "map.yaml", data, spec, mode="trinary")
    traj = mapper.trajectory(frame)
    pic = MapPicture.of_layer(spec, data)
    kept, removed = loop_edges(mapper)
    for a, b in kept:
        pic.path(np.array([a, b]), colour=(0, 170, 60), width=1, label="loop closure")
    if traj:
        pts = np.array([[p.x, p.y] for _, p in traj])
        pic.path(pts, colour=(0, 110, 255), width=1, label="trajectory")
    for a, b in removed:
        pic.path(np.array([a, b]), colour=(230, 30, 30), width=2, label="loop closure removed")
    pic.title(
        f"augmap slam: {stats.get('scans', 0)} scans, {stats.get('loop_closures', 0)} loop closures"
    )
    paths["png"] = pic.save(d / "map.png")
    paths["trajectory"] = write_tum(d / "trajectory.txt", traj)
    pg = d / "posegraph.json"
    pg.write_text(json.dumps(mapper.graph.to_json()), encoding="utf-8")
    paths["posegraph"] = pg
    st = d / "stats.json"
    st.write_text(json.dumps(stats, indent=2), encoding="utf-8")
    paths["stats"] = st
    cf = d / "config.yaml"
    cf.write_text(mapper.config.to_yaml(), encoding="utf-8")
    paths["config"] = cf
    return paths
