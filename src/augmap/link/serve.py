"""The robot link inside ``augmap serve``: options, checks, and the start/stop around the app.

``augmap serve`` builds :class:`ServeLinkOptions` from its ``--zenoh ...`` options and wraps its
ASGI app with :func:`attach`: the link starts once the app has started (its session thread is
running) and stops before the app shuts down. Every session call the link makes runs on the
server's session thread (``app.state.runner.call``), so its changes reach the web and rosbridge
clients exactly as any other update.
"""

from __future__ import annotations

import asyncio
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from augmap.errors import InputError
from augmap.lifespan import LifespanHooks
from augmap.link.ingest import Frames
from augmap.link.service import LinkConfig, RobotLink, Transport


@dataclass(frozen=True)
class ServeLinkOptions:
    """What ``augmap serve`` was asked for (see ``augmap serve --help``)."""

    zenoh: bool = False
    zenoh_mode: str = "peer"
    zenoh_connect: tuple[str, ...] = ()
    zenoh_listen: tuple[str, ...] = ()
    ros_keys: str = "bridge"
    domain_id: int = 0
    rosbridge_client: str | None = None
    scan_topic: str = "/scan"
    odom_topic: str = "/odom"
    robot_map_topic: str | None = None
    slam: bool = False
    frames: Frames = field(default_factory=Frames)
    map_period: float = 1.0
    stats_file: str | None = None

    @property
    def enabled(self) -> bool:
        return self.zenoh or self.rosbridge_client is not None

    def check(self) -> None:
        from augmap.link.zenoh_link import check_topic

        if (self.zenoh_connect or self.zenoh_listen) and not self.zenoh:
            raise InputError("--zenoh-connect/--zenoh-listen need --zenoh")
        if self.zenoh and self.rosbridge_client:
            raise InputError("choose one robot link: --zenoh or --rosbridge-client")
        if self.slam and self.robot_map_topic:
            raise InputError("--slam and --robot-map-topic exclude each other")
        if (self.slam or self.robot_map_topic) and not self.enabled:
            raise InputError(
                "--slam/--robot-map-topic need a robot link: --zenoh or --rosbridge-client"
            )
        if self.rosbridge_client is not None and not self.rosbridge_client.startswith(
            ("ws://", "wss://")
        ):
            raise InputError(
                f"--rosbridge-client: expected ws://HOST:PORT, got {self.rosbridge_client!r}"
            )
        if not 0.05 <= self.map_period <= 60:
            raise InputError(f"--map-period must be in [0.05, 60] s, got {self.map_period}")
        for opt, t in (("--scan-topic", self.scan_topic), ("--odom-topic", self.odom_topic)):
            try:
                check_topic(t)
            except InputError as e:
                raise InputError(f"{opt}: {e}") from None
        if self.robot_map_topic is not None:
            try:
                check_topic(self.robot_map_topic)
            except InputError as e:
                raise InputError(f"--robot-map-topic: {e}") from None
        if self.zenoh:
            self.zenoh_options().check()

    def zenoh_options(self) -> Any:
        from augmap.link.zenoh_link import ZenohOptions

        return ZenohOptions(
            mode=self.zenoh_mode,
            connect=tuple(self.zenoh_connect),
            listen=tuple(self.zenoh_listen),
            keys=self.ros_keys,
            domain_id=self.domain_id,
        )

    def link_config(self, resolution: float | None = None) -> LinkConfig:
        return LinkConfig(
            scan_topic=self.scan_topic,
            odom_topic=self.odom_topic,
            robot_map_topic=self.robot_map_topic,
            slam=self.slam,
            frames=self.frames,
            map_period=self.map_period,
            resolution=resolution,
        )


def make_transport(opts: ServeLinkOptions) -> Transport:
    if opts.zenoh:
        from augmap.link.zenoh_link import ZenohLink

        return ZenohLink(opts.zenoh_options())
    from augmap.link.rosbridge_client import RosbridgeClient

    assert opts.rosbridge_client is not None
    client = RosbridgeClient(opts.rosbridge_client)
    client.start()
    return client


def session_caller(app: Any, loop: asyncio.AbstractEventLoop) -> Callable[..., Any]:
    """``call(fn, *args)`` from any thread, run on the server's session thread."""
    runner = getattr(app.state, "runner", None)
    if runner is None or not hasattr(runner, "call"):
        return lambda fn, *a, **k: fn(*a, **k)

    def call(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        fut = asyncio.run_coroutine_threadsafe(runner.call(fn, *args, **kwargs), loop)
        return fut.result(timeout=60.0)

    return call


class _LinkApp(LifespanHooks):
    """ASGI wrapper: start the link after the app's start-up, stop it before its shutdown."""

    def __init__(self, app: Any, session: Any, opts: ServeLinkOptions) -> None:
        super().__init__(app)
        self.session = session
        self.opts = opts
        self.link: RobotLink | None = None
        #: called with each scan the robot link receives (shared with the link once started)
        self.scan_listeners: list[Callable[[Any], None]] = []

    async def _start(self) -> None:
        loop = asyncio.get_running_loop()
        transport = await loop.run_in_executor(None, make_transport, self.opts)
        res = getattr(self.session.spec, "resolution", None)
        self.link = RobotLink(
            self.session,
            transport,
            self.opts.link_config(res),
            call=session_caller(self.app, loop),
        )
        self.link.scan_listeners = self.scan_listeners
        server = getattr(self.state, "server", None)  # the HTTP server's state: its headset
        self.link.hmd = getattr(server, "hmd", None)
        await loop.run_in_executor(None, self.link.start)
        where = "zenoh" if self.opts.zenoh else f"rosbridge client {self.opts.rosbridge_client}"
        print(
            f"augmap serve: robot link {where} ({self.opts.ros_keys} keys), "
            f"slam {'on' if self.opts.slam else 'off'}",
            file=sys.stderr,
            flush=True,
        )

    async def _stop(self) -> None:
        if self.link is None:
            return
        loop = asyncio.get_running_loop()
        link, self.link = self.link, None
        await loop.run_in_executor(None, link.stop)
        await loop.run_in_executor(None, self._write_stats, link)

    def _write_stats(self, link: RobotLink) -> None:
        if not self.opts.stats_file:
            return
        import json
        from pathlib import Path

        out = link.stats()
        if link.slam is not None:
            out["trajectory"] = [[t, p.x, p.y, p.yaw] for t, p in link.slam.trajectory()]
        Path(self.opts.stats_file).write_text(json.dumps(out), encoding="utf-8")


def attach(app: Any, session: Any, opts: ServeLinkOptions) -> Any:
    """The app with the robot link started and stopped around it (``app`` if not enabled)."""
    if not opts.enabled:
        return app
    opts.check()
    return _LinkApp(app, session, opts)
