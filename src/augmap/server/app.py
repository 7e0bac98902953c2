"""``augmap serve``: the live collaborative session over HTTP, websockets and rosbridge.

:func:`create_app` assembles the layers: the route table (:mod:`augmap.server.routes`: maps,
edits, robot, hmd, nav, export, sockets), the exception-handler table
(:mod:`augmap.server.errors`), the request bodies (:mod:`augmap.server.bodies`), the session's
worker thread (:mod:`augmap.server.runner`), the ``/ws`` frames (:mod:`augmap.server.frames`)
and the rosbridge topics (:mod:`augmap.server.topics`); :mod:`augmap.server.rosbridge`,
:mod:`augmap.server.rosmsg` and :mod:`augmap.server.ws` are the protocols. The routes are listed
at ``/docs`` (Swagger UI), ``/redoc`` and ``/openapi.json``; the documentation pages load only
files the server itself serves (:mod:`augmap.server.docs`), so they work without internet.

Security: a token (``ServerConfig.token``) makes every write require ``Authorization: Bearer
<token>`` (or ``?token=`` for websockets and links); reads stay open. The CLI refuses a
non-loopback host without a token. Token or not, web pages of other origins can neither write
nor open websockets, and a foreign ``Host`` (DNS rebinding) is refused
(:mod:`augmap.server.security`); JSON bodies need ``Content-Type: application/json``. Every
client input is checked before it reaches the session; no client input gets a 5xx answer.
"""

from __future__ import annotations

import contextlib
import gc
import tempfile
from collections.abc import AsyncIterator
from pathlib import Path

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles
from starlette.middleware.cors import CORSMiddleware

from augmap.server import docs
from augmap.server.config import STATIC_DIR, ServerConfig
from augmap.server.errors import EXCEPTION_HANDLERS
from augmap.server.hmd import HmdBridge
from augmap.server.rosbridge import RosbridgeHub
from augmap.server.routes import ROUTERS
from augmap.server.routes.sockets import ws_request
from augmap.server.runner import SessionRunner
from augmap.server.security import OriginGuard, OriginPolicy
from augmap.server.state import ServerState
from augmap.server.topics import setup_topics
from augmap.server.ws import DeltaHub
from augmap.session import Session

__all__ = ["ServerConfig", "create_app"]


def create_app(session: Session, config: ServerConfig | None = None) -> FastAPI:
    """The app serving one session (it closes the session on shutdown)."""
    from augmap import __version__

    cfg = config or ServerConfig()
    deltas = DeltaHub(cfg.ws_queue, cfg.send_timeout, max_frame=cfg.max_json_bytes)
    bridge = RosbridgeHub(
        default_dialect=cfg.rosbridge_dialect,
        fragment_size=cfg.fragment_size,
        max_backlog=cfg.rosbridge_backlog,
        send_timeout=cfg.send_timeout,
        max_inbound=max(cfg.max_upload_bytes, cfg.max_json_bytes),
        max_topics_per_connection=cfg.rosbridge_topics_per_connection,
        max_fragment_bytes=cfg.rosbridge_fragment_bytes,
        max_queued_bytes=cfg.rosbridge_queued_bytes,
    )
    work = tempfile.TemporaryDirectory(prefix="augmap-serve-")
    runner = SessionRunner(session, deltas)
    st = ServerState(session, cfg, runner, deltas, bridge, HmdBridge(), Path(work.name))
    runner.publisher = setup_topics(st)
    for kind in ("edits", "undo", "redo"):
        deltas.handlers[kind] = ws_request(st, kind)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await runner.start()
        # the objects alive after start-up (modules, the session's arrays) never become garbage:
        # keep them out of the collector's full passes, which would stall every client at once
        gc.collect()
        gc.freeze()
        try:
            yield
        finally:
            for c in list(bridge.connections.values()):
                await c.close(1001, "server shutting down")
            await runner.stop()
            work.cleanup()

    app = FastAPI(
        title="augmap",
        version=__version__,
        lifespan=lifespan,
        description="Live collaborative map session: REST, /ws deltas, rosbridge v2.",
        exception_handlers=dict(EXCEPTION_HANDLERS),
        docs_url=None,  # served from the package's own files below (no CDN): works offline
        redoc_url=None,
    )
    app.state.server = st
    app.state.runner = runner  # the robot link and the viewers reach the session thread here
    for router in ROUTERS:
        app.include_router(router)
    app.include_router(docs.router)
    app.mount("/static/docs", StaticFiles(directory=docs.ASSETS), name="docs-assets")
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    if cfg.allow_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=list(cfg.allow_origins),
            allow_methods=["GET", "POST"],
            allow_headers=["Authorization", "Content-Type", "X-Augmap-Author"],
        )
    policy = OriginPolicy.build(cfg.allow_origins, cfg.allowed_hosts, cfg.check_host)
    app.add_middleware(OriginGuard, policy=policy)  # outermost: before CORS and every route
    return app
