"""The websockets: ``/ws`` (map deltas, and edit/undo/redo requests) and rosbridge v2 on
``/rosbridge``, ``/rosbridge/ros1``, ``/rosbridge/ros2`` and ``/``; and the web editor."""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Any

from fastapi import APIRouter, WebSocket
from starlette.responses import FileResponse

from augmap.server import actions
from augmap.server.config import STATIC_DIR
from augmap.server.errors import ApiError, error_answer
from augmap.server.rosbridge import serve_websocket
from augmap.server.rosmsg import Dialect
from augmap.server.state import ServerState, can_write, server
from augmap.server.ws import DeltaClient

router = APIRouter()


@router.websocket("/ws")
async def ws_deltas(websocket: WebSocket) -> None:
    """``/ws``: the session's change frames (``?since=VERSION`` to resume) and client requests."""
    st = server(websocket)
    since_raw = websocket.query_params.get("since")
    since: int | None = None
    if since_raw is not None:
        try:
            since = int(since_raw)
        except ValueError:
            await websocket.close(code=1008, reason=f"since: not an integer: {since_raw[:20]!r}")
            return
    await st.deltas.serve(websocket, lambda: st.runner.catch_up(since), can_write(websocket))


def ws_request(
    st: ServerState, which: str
) -> Callable[[DeltaClient, dict[str, Any]], Awaitable[dict[str, Any]]]:
    """The ``/ws`` request frame ``{"type": which, ...}``: answered like its REST route."""

    async def handle(client: DeltaClient, msg: dict[str, Any]) -> dict[str, Any]:
        try:
            if not client.can_write:
                raise ApiError(
                    401, f"/ws {which}: this server requires a token for writes (?token=)"
                )
            if which == "edits":
                extra = set(msg) - {"type", "id", "edits", "author"}
                if extra:
                    raise ApiError(422, f"/ws edits: unknown fields {sorted(extra)}")
                body = {"edits": msg.get("edits"), "author": msg.get("author")}
                ids, v = await actions.apply_json(st, body, "ws", "/ws edits")
                return {"type": "ack", "ids": ids, "version": v}
            if set(msg) - {"type", "id", "author"}:
                raise ApiError(422, f'/ws {which}: expected {{"type", "id", "author"}}')
            author = msg.get("author")
            if author is not None and not isinstance(author, str):
                raise ApiError(422, f"/ws {which}: field 'author': expected a string")
            rec, v = await actions.undo_redo(st, which, author)
            return {"type": "ack", "edit": rec, "version": v}
        except Exception as e:
            status, why = error_answer(e)
            return {"type": "error", "status": status, "error": why}

    return handle


async def _rosbridge(websocket: WebSocket, dialect: Dialect | None) -> None:
    await serve_websocket(server(websocket).bridge, websocket, dialect, can_write(websocket))


@router.websocket("/rosbridge")
async def rosbridge_default(websocket: WebSocket) -> None:
    """The rosbridge v2 protocol in the server's default dialect."""
    await _rosbridge(websocket, None)


@router.websocket("/rosbridge/ros1")
async def rosbridge_ros1(websocket: WebSocket) -> None:
    """The rosbridge v2 protocol, ROS 1 message names."""
    await _rosbridge(websocket, "ros1")


@router.websocket("/rosbridge/ros2")
async def rosbridge_ros2(websocket: WebSocket) -> None:
    """The rosbridge v2 protocol, ROS 2 message names."""
    await _rosbridge(websocket, "ros2")


@router.websocket("/")
async def rosbridge_root(websocket: WebSocket) -> None:
    """The rosbridge v2 protocol on ``/`` (where roslibjs connects by default)."""
    await _rosbridge(websocket, None)


@router.get("/", include_in_schema=False)
async def index() -> FileResponse:
    """The web editor."""
    return FileResponse(STATIC_DIR / "index.html", media_type="text/html")
