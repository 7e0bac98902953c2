"""The ``/ws`` map-delta stream: fan-out to many websocket clients with bounded queues.

Every change the session reports becomes one JSON text frame, rendered once and put on each
client's queue. A client whose queue is full (it reads slower than the map changes) is closed
with code 1013 ("try again later") and reconnects with ``?since=<version>`` to catch up; it never
slows the others, because nothing waits on a slow socket except that client's own writer task.

Frames, server -> client (``type`` names them):

- ``hello``: ``{type, version, spec, layers}`` on connect.
- ``change``: one session update, ``{type, version, deltas: [{layer, window: [ix0, iy0, ix1,
  iy1], dtype: "int8"|"uint8", data: base64 of the window's cells, row-major from (ix0, iy0)},
  ...], edits?: true, objects?: true}`` (``edits`` / ``objects``: the edit log or the object
  list changed too). After a reconnect with ``since``, one ``change`` with ``catch_up: true``
  holds the union of what changed, as it is now.
- ``reset``: ``{type, version, spec}``: the grid changed size; fetch the layers again.
- ``pose``: ``{type, version, which: "robot"|"hmd", x, y, yaw, frame_id}``.
- ``path``: ``{type, version, points}``: a path planned through ``/api/plan``.
- ``pong``: the answer to ``{"type": "ping"}`` (with the client's ``t`` echoed).
- ``ack`` / ``error``: the answer to a request frame (below), with its ``id`` echoed;
  ``error`` has ``status`` (the HTTP status the same request gets over REST) and ``error``.

Frames, client -> server: ``{"type": "ping", "t"?}`` and the requests the server registers
(``augmap serve``: ``{"type": "edits", "id"?, "edits": [...], "author"?}``, ``{"type":
"undo"|"redo", "id"?, "author"?}``, answered like ``POST /api/edits`` and ``/api/undo``). A
frame is at most ``max_frame`` bytes of bounded JSON; anything else is answered with an
``error`` frame and the connection stays open.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import logging
import time
from collections.abc import Awaitable, Callable
from typing import Any

from starlette.websockets import WebSocket, WebSocketDisconnect

from augmap.errors import InputError
from augmap.jsonio import loads_bounded

log = logging.getLogger("augmap.ws")

#: A request frame's handler: (client, frame) -> the answer frame (``ack`` or ``error``).
RequestHandler = Callable[["DeltaClient", dict[str, Any]], Awaitable[dict[str, Any]]]

CLOSE_TOO_SLOW = 1013


class DeltaClient:
    """One ``/ws`` client: a bounded queue of frames and the task that writes them."""

    _ids = itertools.count(1)

    def __init__(
        self,
        send_text: Callable[[str], Awaitable[None]],
        close: Callable[[int, str], Awaitable[None]],
        max_queue: int,
        send_timeout: float,
        peer: str = "?",
    ) -> None:
        self.key = next(self._ids)
        self.queue: asyncio.Queue[tuple[int, str] | None] = asyncio.Queue(maxsize=max_queue)
        self.skip_upto = -1
        self._send_text = send_text
        self._close = close
        self.send_timeout = send_timeout
        self.peer = peer
        self.closed = False
        self.sent = 0
        self.on_slow: Callable[[DeltaClient], None] | None = None
        #: set by the server at connect: may this client's requests write
        self.can_write = True

    def offer(self, frame: str, version: int = 1 << 62) -> bool:
        """Queue a frame (of a session version); False when the queue is full (too slow)."""
        if self.closed:
            return True
        try:
            self.queue.put_nowait((version, frame))
        except asyncio.QueueFull:
            return False
        return True

    async def writer(self) -> None:
        """Send queued frames until the client closes (skipping what the catch-up covered)."""
        try:
            while True:
                item = await self.queue.get()
                if item is None or self.closed:
                    return
                version, frame = item
                if version <= self.skip_upto:
                    continue
                await asyncio.wait_for(self._send_text(frame), timeout=self.send_timeout)
                self.sent += 1
        except TimeoutError:
            log.warning("/ws client %s: a send took over %.1f s", self.peer, self.send_timeout)
            if self.on_slow is not None:
                self.on_slow(self)
            else:
                await self.close(CLOSE_TOO_SLOW, "client too slow")
        except asyncio.CancelledError:
            raise
        except Exception:
            self.closed = True

    async def close(self, code: int, reason: str) -> None:
        """Close the client once (later calls do nothing)."""
        if self.closed:
            return
        self.closed = True
        await self.close_socket(code, reason)

    async def close_socket(self, code: int, reason: str) -> None:
        """Close the websocket, ignoring a connection that is already gone."""
        with contextlib.suppress(Exception):
            await self._close(code, reason)


class DeltaHub:
    """Fan-out of delta frames to every connected ``/ws`` client.

    Args:
        max_queue: frames a client may have waiting before it is dropped as too slow.
        send_timeout: seconds one frame may take to leave before the client is dropped.
    """

    def __init__(
        self, max_queue: int = 512, send_timeout: float = 5.0, max_frame: int = 8 * 1024 * 1024
    ) -> None:
        self.max_queue = max_queue
        self.send_timeout = send_timeout
        self.max_frame = max_frame
        self.clients: dict[int, DeltaClient] = {}
        self.dropped_slow = 0
        self.broadcasts = 0
        self.handlers: dict[str, RequestHandler] = {}

    def broadcast(self, frame: dict[str, Any] | str, version: int = 1 << 62) -> None:
        """Queue one frame (showing session ``version``) for every client (event loop thread)."""
        text = frame if isinstance(frame, str) else json.dumps(frame, separators=(",", ":"))
        self.broadcasts += 1
        for c in list(self.clients.values()):
            if not c.offer(text, version):
                self._drop(c)

    def _drop(self, c: DeltaClient) -> None:
        if self.clients.pop(c.key, None) is None:
            return
        self.dropped_slow += 1
        log.warning("/ws client %s fell behind: dropped", c.peer)
        c.closed = True
        with contextlib.suppress(asyncio.QueueFull):
            c.queue.put_nowait(None)
        asyncio.get_running_loop().create_task(c.close_socket(CLOSE_TOO_SLOW, "client too slow"))

    async def serve(
        self,
        websocket: WebSocket,
        catch_up: Callable[[], Awaitable[tuple[int, list[dict[str, Any]]]]],
        can_write: bool = True,
    ) -> None:
        """Serve one Starlette websocket until it closes.

        Args:
            websocket: an accepted-or-not Starlette WebSocket.
            catch_up: returns (version, frames): the frames a new client needs first (hello,
                then the deltas since the version it asked for) showing the session at
                ``version``. It is awaited after the client is registered, so no change falls
                between the catch-up and the live stream; live frames up to ``version`` are
                skipped.
            can_write: whether the client's request frames may write (it had the token).
        """
        await websocket.accept()
        peer = f"{websocket.client.host}:{websocket.client.port}" if websocket.client else "?"

        async def close(code: int, reason: str) -> None:
            await websocket.close(code=code, reason=reason)

        client = DeltaClient(websocket.send_text, close, self.max_queue, self.send_timeout, peer)
        client.on_slow = self._drop
        client.can_write = can_write
        self.clients[client.key] = client
        writer: asyncio.Task[None] | None = None
        try:
            version, first = await catch_up()
            for f in first:
                await asyncio.wait_for(
                    websocket.send_text(json.dumps(f, separators=(",", ":"))),
                    timeout=self.send_timeout,
                )
            # frames queued meanwhile that the catch-up already covers are skipped by the writer
            client.skip_upto = version
            writer = asyncio.get_running_loop().create_task(client.writer())
            while not client.closed:
                m = await websocket.receive()
                if m["type"] == "websocket.disconnect":
                    break
                text = m.get("text") or (m.get("bytes") or b"").decode("utf-8", "replace")
                await self._on_client_frame(client, text)
        except (WebSocketDisconnect, RuntimeError, TimeoutError):
            pass
        finally:
            self.clients.pop(client.key, None)
            client.closed = True
            if writer is not None:
                writer.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await writer

    async def _on_client_frame(self, client: DeltaClient, text: str) -> None:
        def error(status: int, why: str, rid: Any = None) -> None:
            out: dict[str, Any] = {"type": "error", "status": status, "error": why}
            if rid is not None:
                out["id"] = rid
            client.offer(json.dumps(out))

        if len(text) > self.max_frame:
            error(413, f"frame of {len(text)} bytes exceeds the limit of {self.max_frame}")
            return
        try:
            msg = loads_bounded(text, "frame", max_bytes=self.max_frame + 1)
        except InputError as e:
            error(400, str(e))
            return
        kind = msg.get("type") if isinstance(msg, dict) else None
        if kind == "ping":
            client.offer(
                json.dumps({"type": "pong", "t": msg.get("t"), "server_time": time.time()})
            )
            return
        rid = msg.get("id") if isinstance(msg, dict) else None
        if not (rid is None or (isinstance(rid, str | int) and not isinstance(rid, bool))):
            rid = None
        handler = self.handlers.get(kind) if isinstance(kind, str) else None
        if handler is None or not isinstance(msg, dict):
            known = ", ".join(["ping", *sorted(self.handlers)])
            error(400, f"unknown frame type {str(kind)[:40]!r} (accepted: {known})", rid)
            return
        try:
            reply = await handler(client, msg)
        except asyncio.CancelledError:
            raise
        except Exception as e:  # a fault of the server: answered, the socket stays open
            log.exception("/ws %s request failed", kind)
            error(500, f"internal error: {type(e).__name__}", rid)
            return
        if rid is not None:
            reply = {**reply, "id": rid}
        client.offer(json.dumps(reply))
