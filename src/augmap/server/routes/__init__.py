"""The server's routes, one module per area; :data:`ROUTERS` is the app's route table."""

from __future__ import annotations

from fastapi import APIRouter

from augmap.server.routes import edits, export, hmd, maps, nav, robot, sockets

ROUTERS: tuple[APIRouter, ...] = (
    maps.router,
    edits.router,
    robot.router,
    hmd.router,
    nav.router,
    export.router,
    sockets.router,
)
