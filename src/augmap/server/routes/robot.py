"""The robot: its SLAM map (a map_server upload or an OccupancyGrid) and its pose."""

from __future__ import annotations

import asyncio
from typing import Any

from fastapi import APIRouter, Request

from augmap.errors import InputError
from augmap.server import actions, rosmsg
from augmap.server.bodies import (
    PoseBody,
    check_grid_cells,
    given,
    json_body,
    map_from_upload,
    parse_pose_body,
)
from augmap.server.errors import ApiError
from augmap.server.state import WriteRoute, server

router = APIRouter(route_class=WriteRoute, tags=["robot"])

_MAP_BODY = {
    "requestBody": {
        "content": {
            "application/json": {
                "schema": {"type": "object", "description": "nav_msgs/OccupancyGrid"}
            },
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "properties": {
                        "yaml": {"type": "string", "format": "binary"},
                        "image": {"type": "string", "format": "binary"},
                    },
                }
            },
        }
    }
}


@router.post("/api/robot/map", openapi_extra=_MAP_BODY)
async def post_robot_map(request: Request) -> dict[str, Any]:
    """A new robot (SLAM) map: a map_server YAML + image (multipart fields ``yaml`` and
    ``image``) or a nav_msgs/OccupancyGrid as JSON (either ROS dialect)."""
    st = server(request)
    if request.headers.get("content-type", "").startswith("multipart/form-data"):
        data, spec = await map_from_upload(request, st.config, st.work)
    else:
        obj = await json_body(request, st.config)
        check_grid_cells(obj, st.config.max_map_pixels)
        try:
            g = await asyncio.to_thread(rosmsg.parse_occupancy_grid, obj, "map")
        except InputError as e:
            raise ApiError(422, str(e)) from None
        data, spec = g.data, g.spec
    return await actions.set_robot_map(st, data, spec)


@router.post("/api/robot/pose")
async def post_robot_pose(request: Request, body: PoseBody) -> dict[str, Any]:
    """The robot's pose in the map frame ``{x, y, yaw}`` or a PoseStamped."""
    st = server(request)
    p = parse_pose_body(given(body), st.runner.spec.frame_id)
    return await actions.set_pose(st, "robot", p)
