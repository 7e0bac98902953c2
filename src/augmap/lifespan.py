"""ASGI lifespan hooks: a component started after the app's start-up, stopped before its shutdown.

``augmap serve`` wraps its starlette app in a chain of these (the robot link, the fleet hub, the
Foxglove viewers): each starts once everything inside it has started and stops before anything
inside it stops, so the outermost component sees the app running for its whole life. uvicorn
re-raises SIGTERM once it has shut down, so anything stopped after ``uvicorn.run`` returns would
never be stopped (an MCAP file left without its summary, a Zenoh session left open).
"""

from __future__ import annotations

import logging
from collections.abc import Awaitable, Callable
from typing import Any

log = logging.getLogger("augmap.lifespan")

Message = dict[str, Any]


class LifespanHooks:
    """An ASGI app around ``app`` that runs :meth:`_start` after its start-up and :meth:`_stop`
    before its shutdown; every other request passes through. Attributes not found here are the
    inner app's (``state`` included), so wrappers stack."""

    def __init__(self, app: Any) -> None:
        self.app = app
        self.state = getattr(app, "state", None)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.app, name)

    async def _start(self) -> None:
        """Start the component (the app has started); an exception fails the start-up."""

    async def _stop(self) -> None:
        """Stop the component (the app is about to shut down)."""

    async def __call__(
        self,
        scope: dict[str, Any],
        receive: Callable[[], Awaitable[Message]],
        send: Callable[[Message], Awaitable[None]],
    ) -> None:
        """Pass requests through; hook the lifespan protocol's start-up and shutdown."""
        if scope["type"] != "lifespan":
            await self.app(scope, receive, send)
            return

        async def send2(msg: Message) -> None:
            if msg["type"] == "lifespan.startup.complete":
                try:
                    await self._start()
                except Exception as e:  # the server reports it and exits
                    await send({"type": "lifespan.startup.failed", "message": str(e)})
                    return
            await send(msg)

        async def receive2() -> Message:
            msg = await receive()
            if msg["type"] == "lifespan.shutdown":
                try:
                    await self._stop()
                except Exception:  # keep shutting down the rest; say what failed
                    log.exception("stopping %s", type(self).__name__)
            return msg

        await self.app(scope, receive2, send2)
