"""MCAP recordings that open in Foxglove with no conversion.

:class:`Recording` writes the augmap channels (:class:`~augmap.viewer.channels.Channels`) to an
MCAP file through the Foxglove SDK: protobuf messages with their schemas embedded, so any MCAP
reader can decode them. It follows a session through a
:class:`~augmap.viewer.channels.SessionPublisher` when given one, at the caller's clock (the
simulator's time in ``augmap demo``, the log's time in ``augmap slam``)::

    with Recording("run.mcap", session, clock=lambda: sim_ns) as rec:
        ...                       # drive the session
        rec.publisher.flush()     # at each step: what changed goes into the file
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import foxglove
import numpy as np
import numpy.typing as npt
from foxglove import Context

from augmap.geometry import Pose2
from augmap.grid.spec import GridSpec
from augmap.viewer import messages as m
from augmap.viewer.channels import Channels, SessionPublisher


class Recording:
    """An MCAP file of the augmap channels (and of a session, when given one)."""

    def __init__(
        self,
        path: str | Path,
        session: Any | None = None,
        clock: Callable[[], int] = time.time_ns,
        full_interval: float = 1.0,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.context = Context()
        self._writer = foxglove.open_mcap(
            str(self.path), allow_overwrite=True, context=self.context
        )
        self.channels = Channels(self.context)
        self.clock = clock
        self.publisher: SessionPublisher | None = None
        if session is not None:
            self.publisher = SessionPublisher(session, self.channels, clock, full_interval).attach()
            self.publisher.flush(force=True)
        self._closed = False

    def close(self) -> None:
        """Write the final state and finish the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            if self.publisher is not None:
                self.publisher.detach()
                self.publisher.flush(force=True)
        finally:
            self._writer.close()

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- without a session (augmap slam) -------------------------------------------------------
    def log_occupancy(self, spec: GridSpec, occupancy: npt.NDArray[np.int8]) -> None:
        """A map that has no session behind it: its occupancy as ``/augmap/map``."""
        t = self.clock()
        grid = m.grid_message(spec, {"occupancy": np.asarray(occupancy, dtype=np.int8)}, t)
        self.channels.map.log(grid, log_time=t)

    def log_robot(self, pose: Pose2, laser: Pose2 | None = None, frame_id: str = "map") -> None:
        """The robot's pose and its TF chain (map -> odom -> base_link -> laser)."""
        t = self.clock()
        tfs = [
            m.frame_transform(frame_id, "odom", Pose2(0.0, 0.0, 0.0), t),
            m.frame_transform("odom", "base_link", pose, t),
            m.frame_transform("base_link", "laser", laser or Pose2(0.0, 0.0, 0.0), t),
        ]
        self.channels.tf.log(m.frame_transforms(tfs), log_time=t)
        self.channels.robot_pose.log(m.pose_in_frame(frame_id, pose, t), log_time=t)

    def log_scan(
        self,
        ranges: npt.ArrayLike,
        angle_min: float,
        angle_increment: float,
        max_range: float | None = None,
    ) -> None:
        """A laser scan in the ``laser`` frame."""
        t = self.clock()
        scan = m.laser_scan("laser", ranges, angle_min, angle_increment, t, max_range)
        self.channels.scan.log(scan, log_time=t)

    def log_trajectory(
        self,
        points: npt.ArrayLike,
        loops: Sequence[tuple[tuple[float, float], tuple[float, float]]] = (),
        frame_id: str = "map",
    ) -> None:
        """The trajectory so far as a line strip, and loop-closure edges as segments."""
        t = self.clock()
        xy = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        ents = [m.path_entity("trajectory", xy.tolist(), frame_id, t)] if len(xy) >= 2 else []
        ents += [m.loop_entity(k, a, b, frame_id, t) for k, (a, b) in enumerate(loops)]
        self.channels.scene.log(m.scene_update(ents, t), log_time=t)

    def log_event(self, text: str, level: str = "info", name: str = "augmap") -> None:
        """A line for Foxglove's log panel."""
        t = self.clock()
        self.channels.log.log(m.log_message(text, t, level, name), log_time=t)

    def log_metrics(self, values: dict[str, float]) -> None:
        """Figures for the plot panel."""
        t = self.clock()
        self.channels.metrics.log({k: float(v) for k, v in values.items()}, log_time=t)
