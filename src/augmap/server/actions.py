"""What a client may ask of the session, the same over REST, ``/ws`` and rosbridge.

Each action checks the server's limits, then runs on the session thread through the runner.
Errors are raised as the library's (and :class:`~augmap.server.errors.ApiError` for limits);
:func:`augmap.server.errors.error_answer` turns them into one status for every path.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from augmap.edits.ops import ParsedEdit, edit_from_model, parse_edits
from augmap.grid.spec import GridSpec
from augmap.server.bodies import EditsBody, PoseIn
from augmap.server.errors import ApiError
from augmap.server.hmd import HmdBridge, head_matrix
from augmap.server.state import ServerState
from augmap.session import Session


def _check_counts(st: ServerState, n_edits: int, points: list[int]) -> None:
    cfg = st.config
    if n_edits > cfg.max_edits_per_request:
        raise ApiError(
            413,
            f"edits: {n_edits} edits in one request exceed the limit of "
            f"{cfg.max_edits_per_request}",
        )
    for i, n in enumerate(points):
        if n > cfg.max_points_per_edit:
            raise ApiError(
                413,
                f"edits[{i}]: field 'points': {n} points exceed the "
                f"limit of {cfg.max_points_per_edit}",
            )


async def apply_parsed(
    st: ServerState, parsed: list[ParsedEdit], author: str | None, source: str
) -> tuple[list[int], int]:
    """Apply validated edits; (ids, version) once they are durable."""
    if not parsed:
        raise ApiError(422, f"{source}: no edits")
    who = (author or st.config.author)[:200]
    session = st.session

    def apply() -> tuple[list[int], int]:
        ids = session.apply_edits(parsed, who)
        return [int(i) for i in ids], int(session.version)

    return await st.runner.call(apply)


async def apply_body(st: ServerState, body: EditsBody, author: str | None) -> tuple[list[int], int]:
    """``POST /api/edits``: a validated body (the body's author wins over the header's)."""
    _check_counts(st, len(body.edits), [len(getattr(e, "points", ())) for e in body.edits])
    parsed = [ParsedEdit(edit_from_model(m), m.author) for m in body.edits]
    return await apply_parsed(st, parsed, body.author or author, "edits")


async def apply_json(
    st: ServerState, obj: Any, author: str | None, source: str
) -> tuple[list[int], int]:
    """Edits as decoded JSON (``/ws`` and rosbridge): ``{"edits": [...], "author"?}`` or a list."""
    items = obj.get("edits") if isinstance(obj, dict) else obj
    if not isinstance(items, list):
        raise ApiError(422, f'{source}: expected {{"edits": [...]}} or a list of edits')
    _check_counts(
        st,
        len(items),
        [len(e["points"]) if isinstance(e, dict) and isinstance(e.get("points"), list) else 0
         for e in items],
    )  # fmt: skip
    if isinstance(obj, dict) and "author" in obj:
        obj = dict(obj)
        a = obj.pop("author")
        if a is not None and not isinstance(a, str):
            raise ApiError(422, f"{source}: field 'author': expected a string, got {a!r}")
        author = a or author
    return await apply_parsed(st, parse_edits(obj, source), author, source)


async def undo_redo(
    st: ServerState, which: str, author: str | None
) -> tuple[dict[str, Any] | None, int]:
    """Undo or redo (of ``author``); the edit it changed (or None) and the version."""
    session = st.session

    def run() -> tuple[dict[str, Any] | None, int]:
        changes = session.undo(author) if which == "undo" else session.redo(author)
        rec = changes.records[0].to_json() if changes.records else None
        return rec, int(session.version)

    return await st.runner.call(run)


async def set_robot_map(
    st: ServerState, data: npt.NDArray[np.int8], spec: GridSpec
) -> dict[str, Any]:
    """A new robot map (within the pixel budget); the version and grid after it."""
    if spec.width * spec.height == 0:
        raise ApiError(422, "map: an empty grid (0 cells)")
    if spec.width * spec.height > st.config.max_map_pixels:
        raise ApiError(
            413,
            f"map: a grid of {spec.width} x {spec.height} cells is more than the budget of "
            f"{st.config.max_map_pixels} (augmap serve --max-map-pixels N raises it)",
        )
    session = st.session

    def apply() -> dict[str, Any]:
        session.set_robot_map(data, spec)
        return {"version": int(session.version), "spec": session.spec.to_dict()}

    return await st.runner.call(apply)


def apply_hmd_pose(session: Session, hmd: HmdBridge, p: PoseIn) -> dict[str, Any]:
    """Move the wearer (and sweep the virtual LiDAR when a mesh is loaded); session thread."""
    head = p.matrix if p.matrix is not None else head_matrix(p.pose, p.z, p.quat)
    head_map = hmd.head_in_map(head, p.frame_id if p.frame_id != session.spec.frame_id else "map")
    session.set_hmd_pose(head_map)
    out: dict[str, Any] = {"mapped": False}
    layer = hmd.sweep(head_map, session.spec)
    if layer is not None:
        session.set_hmd_layer(layer)
        out["mapped"] = True
    elif hmd.mapper is not None and not hmd.alignment.tracking:
        out["not_mapped"] = (
            f"headset alignment is {hmd.alignment.state.value}: {hmd.alignment.reason}"
        )
    out["version"] = int(session.version)
    return out


async def set_pose(st: ServerState, which: str, p: PoseIn) -> dict[str, Any]:
    """The robot's or the headset's pose."""
    session = st.session
    if which == "hmd":
        return await st.runner.call(apply_hmd_pose, session, st.hmd, p)

    def apply() -> dict[str, Any]:
        session.set_robot_pose(p.pose)
        return {"version": int(session.version)}

    return await st.runner.call(apply)
