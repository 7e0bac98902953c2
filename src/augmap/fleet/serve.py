"""The fleet hub inside ``augmap serve --zenoh``: started on the robot link's Zenoh session.

:func:`attach` wraps the server's ASGI app (already wrapped by :func:`augmap.link.serve.attach`):
once the link has started, the hub joins the same Zenoh session (so ``--zenoh-listen`` /
``--zenoh-connect`` serve agents and the robot alike) and runs its session calls on the server's
session thread; it stops before the link does. With ``--link-stats FILE`` the hub's final status
is written to ``FILE`` with ``.fleet.json`` in place of the suffix.
"""

from __future__ import annotations

import asyncio
import json
import sys
from pathlib import Path
from typing import Any

from augmap.fleet.hub import FleetHub
from augmap.lifespan import LifespanHooks
from augmap.link.serve import ServeLinkOptions, session_caller


class _FleetApp(LifespanHooks):
    def __init__(self, app: Any, session: Any, opts: ServeLinkOptions) -> None:
        super().__init__(app)
        self.session = session
        self.opts = opts
        self.hub: FleetHub | None = None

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


def attach(app: Any, session: Any, opts: ServeLinkOptions) -> Any:
    """``app`` with the fleet hub started after the Zenoh link (``app`` unless ``--zenoh``)."""
    if not opts.zenoh:
        return app
    return _FleetApp(app, session, opts)
