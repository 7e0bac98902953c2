"""What every route reaches through ``request.app.state.server``: the session and its hubs.

Handlers never touch the session directly: they hand work to :attr:`ServerState.runner`
(the session's one worker thread) and read the config for limits. :func:`require_write` and
:func:`can_write` are the token checks (reads stay open).
"""

from __future__ import annotations

import hmac
from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

from starlette.requests import HTTPConnection, Request
from starlette.responses import Response

from augmap.server.bodies import BoundedRoute
from augmap.server.config import ServerConfig
from augmap.server.errors import ApiError
from augmap.server.hmd import HmdBridge
from augmap.server.rosbridge import RosbridgeHub
from augmap.server.runner import SessionRunner
from augmap.server.ws import DeltaHub
from augmap.session import Session


@dataclass
class ServerState:
    """One served session: the session, its worker, the websocket hubs, the headset, limits.

    Attributes:
        work: a private folder for uploads (removed at shutdown).
    """

    session: Session
    config: ServerConfig
    runner: SessionRunner
    deltas: DeltaHub
    bridge: RosbridgeHub
    hmd: HmdBridge
    work: Path


def server(conn: HTTPConnection) -> ServerState:
    """The state of the app serving ``conn`` (a request or a websocket)."""
    return cast(ServerState, conn.app.state.server)


def _tokens(conn: HTTPConnection) -> list[str]:
    out = []
    h = conn.headers.get("authorization", "")
    if h.lower().startswith("bearer "):
        out.append(h[7:].strip())
    q = conn.query_params.get("token")
    if q is not None:
        out.append(q)
    return out


def authorised(config: ServerConfig, token: str | None) -> bool:
    """Whether ``token`` is the server's (always, when it has none); constant-time comparison."""
    if config.token is None:
        return True
    return token is not None and hmac.compare_digest(token.encode(), config.token.encode())


def can_write(conn: HTTPConnection) -> bool:
    """Whether a request or websocket carries the token (Bearer header or ``?token=``)."""
    cfg = server(conn).config
    return cfg.token is None or any(authorised(cfg, t) for t in _tokens(conn))


def require_write(conn: HTTPConnection) -> None:
    """401 unless the request or websocket may write."""
    if not can_write(conn):
        raise ApiError(
            401, "this server requires a token for writes (Authorization: Bearer <token>)"
        )


class WriteRoute(BoundedRoute):
    """A route that writes: the token is checked before the body is even read (GETs pass)."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        """The route's handler, checking the write token before anything else."""
        handler = super().get_route_handler()
        if (self.methods or set()) <= {"GET", "HEAD"}:
            return handler

        async def checked(request: Request) -> Response:
            require_write(request)
            return await handler(request)

        return checked
