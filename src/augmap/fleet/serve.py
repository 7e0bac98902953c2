"""The fleet hub inside ``augmap serve --zenoh``: started on the robot link's Zenoh session.

:func:`attach` wraps the server's ASGI app (already wrapped by :func:`augmap.link.serve.attach`):
once the link has started, the hub joins the same Zenoh session (so ``--zenoh-listen`` /
``--zenoh-connect`` serve agents and the robot alike) and runs its session calls on the server's
session thread; it stops before the link does. With ``--link-stats FILE`` the hub's final status
is written to ``FILE`` with ``.fleet.json`` in place of the suffix.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import sys
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from augmap.fleet.hub import FleetHub
from augmap.link.serve import ServeLinkOptions, session_caller


class _FleetApp:
    def __init__(self, app: Any, session: Any, opts: ServeLinkOptions) -> None:
        self.app = app
        self.session = session
        self.opts = opts
        self.hub: FleetHub | None = None
        self.state = getattr(app, "state", None)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.app, name)

    async def _start(self) -> None:
        link = getattr(self.app, "link", None)
        zs = getattr(getattr(link, "transport", None), "session", None)
        if zs is None:
            return
        loop = asyncio.get_running_loop()
        inner = getattr(self.app, "app", self.app)
        self.hub = FleetHub(self.session, zs, call=session_caller(inner, loop))
        await loop.run_in_executor(None, self.hub.start)
        print("augmap serve: fleet hub on (agents: augmap agent ...)", file=sys.stderr, flush=True)

    async def _stop(self) -> None:
        hub, self.hub = self.hub, None
        if hub is None:
            return
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(None, hub.stop)
        if self.opts.stats_file:
            p = Path(self.opts.stats_file)
            p.with_suffix(".fleet.json").write_text(json.dumps(hub.status()), encoding="utf-8")

    async def __call__(
        self,
        scope: dict[str, Any],
        receive: Callable[[], Awaitable[dict[str, Any]]],
        send: Callable[[dict[str, Any]], Awaitable[None]],
    ) -> None:
        if scope["type"] != "lifespan":
            await self.app(scope, receive, send)
            return

        async def send2(msg: dict[str, Any]) -> None:
            if msg["type"] == "lifespan.startup.complete":
                try:
                    await self._start()
                except Exception as e:
                    await send({"type": "lifespan.startup.failed", "message": str(e)})
                    return
            await send(msg)

        async def receive2() -> dict[str, Any]:
            msg = await receive()
            if msg["type"] == "lifespan.shutdown":
                with contextlib.suppress(Exception):
                    await self._stop()
            return msg

        await self.app(scope, receive2, send2)


def attach(app: Any, session: Any, opts: ServeLinkOptions) -> Any:
    """``app`` with the fleet hub started after the Zenoh link (``app`` unless ``--zenoh``)."""
    if not opts.zenoh:
        return app
    return _FleetApp(app, session, opts)
