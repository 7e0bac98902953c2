"""A robot's rosbridge server stand-in: the project's rosbridge hub as a pure relay (run as a
script): ``python rosbridge_robot.py PORT``. Topics advertised by one client reach the others,
latched ones reach late subscribers, exactly as rosbridge_server in front of a ROS graph."""

from __future__ import annotations

import sys

import uvicorn
from starlette.applications import Starlette
from starlette.routing import WebSocketRoute

from augmap.server.rosbridge import RosbridgeHub, serve_websocket

# a rosbridge_server keeps a busy subscriber rather than dropping it within seconds
hub = RosbridgeHub(default_dialect="ros2", max_backlog=100_000, send_timeout=300.0)


async def endpoint(websocket):
    await serve_websocket(hub, websocket, None, True)


app = Starlette(routes=[WebSocketRoute("/", endpoint)])

if __name__ == "__main__":
    # as rosbridge_server (websocket_ping_interval 0): no pings that could drop a busy client
    uvicorn.run(
        app,
        host="127.0.0.1",
        port=int(sys.argv[1]),
        log_level="warning",
        ws_max_size=256 << 20,
        ws_ping_interval=None,
    )
