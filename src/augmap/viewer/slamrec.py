"""``augmap slam --mcap FILE``: the scans, the trajectory and the map as it grows, in log time.

:class:`SlamRecording` is given each scan with the pose the mapper returned for it
(:meth:`SlamRecording.on_scan`) and writes, at the log's own timestamps:

- ``/scan`` (``foxglove.LaserScan`` in ``laser``), ``/robot/pose`` and ``/tf`` (map -> odom ->
  base_link -> laser, with odom = map: the mapper's corrections are in map -> base_link);
- every ``map_every`` seconds of log time, and once at the end, ``/augmap/map`` (the robot map
  from the current, loop-closed node poses) and ``/augmap/scene`` (the trajectory so far and the
  accepted loop closures as segments between the poses they join);
- ``/augmap/log`` lines for every loop closure accepted since the last map.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from augmap.geometry import Pose2
from augmap.viewer.record import Recording


def loop_segments(mapper: Any) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """Accepted loop closures as (submap origin, node position) pairs in the map frame."""
    graph = getattr(mapper, "graph", None)
    if graph is None:
        return []
    out = []
    for c in getattr(graph, "constraints", []):
        if c.kind != "loop":
            continue
        ends = []
        for kind, idx in (c.a, c.b):
            poses = graph.submaps if kind == "s" else graph.nodes
            p = poses.get(idx)
            if p is None:
                break
            ends.append((float(p.x), float(p.y)))
        if len(ends) == 2:
            out.append((ends[0], ends[1]))
    return out


class SlamRecording:
    """An MCAP file of a SLAM run (see the module docstring)."""

    def __init__(self, path: str | Path, map_every: float = 10.0) -> None:
        self._t_ns = 0
        self.rec = Recording(path, clock=lambda: self._t_ns)
        self.map_every = float(map_every)
        self._last_map: float | None = None
        self._loops = 0

    def on_scan(self, mapper: Any, scan: Any, pose: Pose2) -> None:
        """One scan and the pose the mapper returned for it."""
        self._t_ns = int(round(float(scan.timestamp) * 1e9))
        self.rec.log_scan(
            np.asarray(scan.ranges, dtype=np.float64),
            float(scan.angle_min),
            float(scan.angle_increment),
            float(scan.range_max),
        )
        self.rec.log_robot(pose, getattr(scan, "laser_offset", None))
        t = float(scan.timestamp)
        if self._last_map is None or t - self._last_map >= self.map_every:
            self._last_map = t
            self._snapshot(mapper)

    def _snapshot(self, mapper: Any) -> None:
        spec, data = mapper.occupancy()
        self.rec.log_occupancy(spec, data)
        xy = np.array([[p.x, p.y] for p in mapper.node_poses()], dtype=np.float64).reshape(-1, 2)
        loops = loop_segments(mapper)
        self.rec.log_trajectory(xy, loops)
        if len(loops) > self._loops:
            self.rec.log_event(
                f"{len(loops) - self._loops} loop closure(s) accepted", "info", "slam"
            )
            self._loops = len(loops)

    def finish(self, mapper: Any) -> Path:
        """The final (optimised) map and trajectory; closes the file."""
        self._t_ns += 1
        self._snapshot(mapper)
        self.rec.close()
        return self.rec.path
