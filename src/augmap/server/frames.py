"""The ``/ws`` frames (see :mod:`augmap.server.ws` for the protocol) and the objects' GeoJSON.

Pure builders: each takes the values a frame shows and returns the JSON object. The catch-up
frames read the session, so :func:`catch_up_frames` runs on the session thread.
"""

from __future__ import annotations

import base64
from typing import Any

import numpy as np
import numpy.typing as npt

from augmap.errors import AugmapError
from augmap.grid.spec import GridSpec, Window
from augmap.merge.objects import ObjectFootprint
from augmap.session import Session

#: the session's int8 layers the API serves, and the two derived ones
INT8_LAYERS = ("robot", "hmd", "edits", "objects", "dynamic", "augmented")
LAYERS = (*INT8_LAYERS, "keepout", "costmap")

Frame = dict[str, Any]


def delta_frame(version: int, layer: str, win: Window, part: npt.NDArray[Any]) -> Frame:
    """One layer's changed window: cells row-major from (ix0, iy0), base64 of int8/uint8."""
    a = np.ascontiguousarray(part)
    return {
        "layer": layer,
        "window": win.as_list(),
        "dtype": "uint8" if a.dtype == np.uint8 else "int8",
        "data": base64.b64encode(a.tobytes()).decode("ascii"),
    }


def change_frame(version: int) -> Frame:
    """One session update: its ``deltas`` and the ``edits`` / ``objects`` flags are added."""
    return {"type": "change", "version": version, "deltas": []}


def reset_frame(version: int, spec: GridSpec) -> Frame:
    """``/ws``: the client must refetch everything (the grid or the run changed)."""
    return {"type": "reset", "version": version, "spec": spec.to_dict()}


def objects_frame(version: int) -> Frame:
    """``/ws``: the objects changed."""
    return {"type": "objects", "version": version}


def path_frame(version: int, points: list[list[float]]) -> Frame:
    """``/ws``: a new planned path (map-frame points, m)."""
    return {"type": "path", "version": version, "points": points}


def pose_frame(
    version: int, which: str, x: float, y: float, yaw: float, z: float, frame_id: str, stamp: float
) -> Frame:
    """``/ws``: the robot's or the headset's pose."""
    return {
        "type": "pose",
        "version": version,
        "which": which,
        "x": x,
        "y": y,
        "yaw": yaw,
        "z": z,
        "frame_id": frame_id,
        "stamp": stamp,
    }


def hello_frame(session: Session, since: int | None) -> Frame:
    """``/ws``: the first frame a client gets (version, grid, layers, ``since``, the run id)."""
    return {
        "type": "hello",
        "version": int(session.version),
        "spec": session.spec.to_dict(),
        "layers": list(LAYERS),
        "since": since,
        "instance": session.instance,
    }


def catch_up_frames(session: Session, since: int | None) -> tuple[int, list[Frame]]:
    """(version, frames) a ``/ws`` client needs first: hello, then what changed since ``since``
    as one ``change`` with ``catch_up: true`` (or a ``reset``). Session thread."""
    v = int(session.version)
    spec = session.spec
    frames = [hello_frame(session, since)]
    if since is None or since == v:
        return v, frames
    if since > v:  # a client of an earlier run: transient state is gone, refetch
        frames.append(reset_frame(v, spec))
        return v, frames
    try:
        events = session.changes_since(since)
    except (AugmapError, ValueError, KeyError):
        events = None
    if events is None or any(ev.layer == "spec" for ev in events):
        frames.append(reset_frame(v, spec))
        return v, frames
    windows: dict[str, Window] = {}
    flags: set[str] = set()
    for ev in events:
        if ev.layer in ("edits", "objects"):
            flags.add(ev.layer)
        if ev.layer in LAYERS and not ev.window.empty:
            windows[ev.layer] = ev.window.union(windows.get(ev.layer))
    change: Frame = {
        "type": "change",
        "version": v,
        "catch_up": True,
        "deltas": [
            delta_frame(v, name, win, session.layer(name, win)) for name, win in windows.items()
        ],
    }
    for name in sorted(flags):
        change[name] = True
    frames.append(change)
    return v, frames


def objects_geojson(objects: list[ObjectFootprint], spec: GridSpec | None = None) -> Frame:
    """The objects as GeoJSON (:func:`augmap.semantic.export.footprints_to_geojson`), each
    feature with a ``label`` for map viewers."""
    from augmap.semantic.export import footprints_to_geojson

    doc = footprints_to_geojson(objects, spec)
    for f in doc["features"]:
        f["properties"]["label"] = f["properties"]["class"]
    return doc
