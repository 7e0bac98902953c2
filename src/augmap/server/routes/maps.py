"""Reads: health, the map's geometry, layers as JSON or pictures, the costmap, objects, edits."""

from __future__ import annotations

import base64
import io
import json
import math
from typing import Any

import numpy as np
import numpy.typing as npt
from fastapi import APIRouter, Request
from starlette.responses import Response

from augmap.grid.spec import GridSpec
from augmap.merge.costmap import costmap_to_occupancy_grid
from augmap.server import explain, frames, legend, rosmsg
from augmap.server.bodies import BoundedRoute
from augmap.server.errors import ApiError
from augmap.server.frames import LAYERS
from augmap.server.state import server

router = APIRouter(route_class=BoundedRoute)


@router.get("/healthz", tags=["meta"])
async def healthz(request: Request) -> dict[str, Any]:
    """Liveness: the session answers, with its version, whether updates can be stored
    (``storage.state``: ok, full, read-only, io, busy; memory without a database) and the
    connected clients."""
    st = server(request)
    s = st.session
    v, storage = await st.runner.call(lambda: (int(s.version), s.storage_status()))
    return {
        "status": "ok",
        "version": v,
        "storage": storage,
        "ws_clients": len(st.deltas.clients),
        "rosbridge_clients": len(st.bridge.connections),
        "dropped_slow_clients": st.deltas.dropped_slow + st.bridge.dropped_slow,
        "loop_lag_max_ms": round(st.runner.lag_max * 1000, 1),
        "loop_stalls_over_50ms": st.runner.lag_stalls,
    }


@router.get("/api/map", tags=["map"])
async def get_map(request: Request) -> dict[str, Any]:
    """Grid geometry, session version, layer names and the latest poses."""
    st = server(request)
    s = st.session

    def info() -> dict[str, Any]:
        return {
            "version": int(s.version),
            "spec": s.spec.to_dict(),
            "layers": list(LAYERS),
            "settings": s.settings(),
            "instance": s.instance,
        }

    out = await st.runner.call(info)
    out["robot_pose"] = st.runner.robot_pose
    out["hmd_pose"] = st.runner.hmd_pose
    return out


def layer_name(name: str) -> str:
    """``name`` if the session has that layer, else a 404 listing the layers."""
    if name not in LAYERS:
        raise ApiError(404, f"no layer {name!r} (layers: {', '.join(LAYERS)})")
    return name


async def read_layer(request: Request, name: str) -> tuple[int, GridSpec, npt.NDArray[Any]]:
    """(version, spec, array) of a layer, read on the session thread."""
    st = server(request)
    s = st.session
    return await st.runner.call(lambda: (int(s.version), s.spec, s.layer(name)))


@router.get("/api/layers/{name}.json", tags=["map"])
async def get_layer_json(request: Request, name: str, encoding: str = "list") -> Response:
    """A layer as JSON: int8 (-1/0..100) or, for ``costmap``, uint8 nav2 costs, row-major from
    the origin; ``encoding=base64`` sends the raw bytes."""
    name = layer_name(name)
    if encoding not in ("list", "base64"):
        raise ApiError(422, f"query 'encoding': expected list or base64, got {encoding!r}")
    v, spec, data = await read_layer(request, name)
    head = {
        "name": name,
        "version": v,
        "spec": spec.to_dict(),
        "dtype": "uint8" if data.dtype == np.uint8 else "int8",
        "encoding": encoding,
    }
    if encoding == "base64":
        body = json.dumps(
            {**head, "data": base64.b64encode(np.ascontiguousarray(data).tobytes()).decode()}
        )
    else:
        body = json.dumps(head)[:-1] + ',"data":' + rosmsg.int_list_json(data) + "}"
    return Response(body, media_type="application/json")


@router.get("/api/layers/{name}.png", tags=["map"], responses={200: {"content": {"image/png": {}}}})
async def get_layer_png(request: Request, name: str, scale: int = 1) -> Response:
    """A layer as a picture (north up): occupancy grey, costmap in colour."""
    name = layer_name(name)
    if not 1 <= scale <= 8:
        raise ApiError(422, f"query 'scale': expected 1..8, got {scale}")
    st = server(request)
    s = st.session

    def render() -> bytes:
        from augmap.grid.render import MapPicture, costmap_rgb, layer_rgb

        data = s.layer(name)
        rgb = costmap_rgb(data) if name == "costmap" else layer_rgb(data)
        pic = MapPicture(s.spec, rgb, scale)
        out = io.BytesIO()
        pic.image.save(out, format="PNG")
        return out.getvalue()

    return Response(await st.runner.call(render), media_type="image/png")


@router.get("/api/costmap", tags=["map"])
async def get_costmap(request: Request, format: str = "nav2") -> Response:
    """The costmap: ``format=nav2`` uint8 costs (0 free .. 253 inscribed, 254 lethal, 255
    unknown) or ``format=occupancy`` int8 as nav2 publishes it on ``/costmap``."""
    if format not in ("nav2", "occupancy"):
        raise ApiError(422, f"query 'format': expected nav2 or occupancy, got {format!r}")
    v, spec, cost = await read_layer(request, "costmap")
    data = cost if format == "nav2" else costmap_to_occupancy_grid(cost)
    head = {
        "version": v,
        "spec": spec.to_dict(),
        "format": format,
        "dtype": "uint8" if format == "nav2" else "int8",
    }
    return Response(
        json.dumps(head)[:-1] + ',"data":' + rosmsg.int_list_json(data) + "}",
        media_type="application/json",
    )


@router.get("/api/objects", tags=["map"])
async def get_objects(request: Request) -> dict[str, Any]:
    """The semantic objects as a GeoJSON FeatureCollection (map-frame metres)."""
    st = server(request)
    s = st.session
    return await st.runner.call(lambda: frames.objects_geojson(s.objects(), s.spec))


@router.get("/api/edits", tags=["edits"])
async def get_edits(request: Request) -> dict[str, Any]:
    """The edit log, oldest first (undone edits have ``active: false``)."""
    st = server(request)
    s = st.session
    return await st.runner.call(
        lambda: {"version": int(s.version), "edits": list(s.edits(include_undone=True))}
    )


@router.get("/api/cell", tags=["map"])
async def get_cell(request: Request, x: float, y: float) -> dict[str, Any]:
    """Why the cell under map-frame point (x, y) m is what it is: every layer's value, the
    source that decided the augmented map (provenance), the human edit in force (id, author,
    time), keep-out zones and objects covering it, and the costmap's reason, as a chain."""
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ApiError(422, f"query 'x', 'y': coordinates must be finite, got {x}, {y}")
    st = server(request)
    return await st.runner.call(explain.explain_cell, st.session, x, y)


@router.get("/api/legend", tags=["map"])
async def get_legend(request: Request) -> dict[str, Any]:
    """The colours the editor draws with, the same as the pictures' (occupancy and costmap
    lookup tables, a colour per source, the keep-out tint, the classes of the current objects)
    and the legend rows it shows."""
    st = server(request)
    s = st.session
    names = await st.runner.call(lambda: sorted({o.class_name for o in s.objects()}))
    return legend.legend(names)
