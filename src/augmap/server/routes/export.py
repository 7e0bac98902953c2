"""Export: everything a nav2 user needs from the session, as one zip."""

from __future__ import annotations

import io
import json
import tempfile
import time
import zipfile
from pathlib import Path

from fastapi import APIRouter, Request
from starlette.responses import Response

from augmap.merge.costmap import costmap_to_occupancy_grid
from augmap.server import frames
from augmap.server.bodies import BoundedRoute
from augmap.server.state import server
from augmap.session import Session

router = APIRouter(route_class=BoundedRoute, tags=["map"])


def export_zip(session: Session) -> bytes:
    """The session's maps, keep-out mask, objects, edits and pictures, zipped (session
    thread)."""
    from augmap.grid.mapio import write_map
    from augmap.grid.render import MapPicture, costmap_rgb
    from augmap.merge.costmap import write_keepout_mask

    spec = session.spec
    with tempfile.TemporaryDirectory(prefix="augmap-export-") as tmp:
        d = Path(tmp)
        write_map(d / "robot_map.yaml", session.layer("robot"), spec)
        write_map(d / "augmented_map.yaml", session.layer("augmented"), spec)
        write_map(d / "hmd_map.yaml", session.layer("hmd"), spec)
        cost = session.costmap()
        write_map(d / "costmap.yaml", costmap_to_occupancy_grid(cost), spec, mode="raw")
        write_keepout_mask(d / "keepout_mask.yaml", session.layer("keepout"), spec)
        geo = frames.objects_geojson(session.objects(), spec)
        (d / "objects.geojson").write_text(json.dumps(geo, indent=1))
        edits = [dict(e) for e in session.edits(include_undone=False)]
        (d / "edits.json").write_text(json.dumps({"edits": edits}, indent=1))
        MapPicture.of_layer(spec, session.layer("augmented")).save(d / "augmented_map.png")
        MapPicture(spec, costmap_rgb(cost)).save(d / "costmap.png")
        (d / "session.json").write_text(
            json.dumps(
                {"version": int(session.version), "spec": spec.to_dict(), "exported": time.time()},
                indent=1,
            )
        )
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
            for f in sorted(d.iterdir()):
                z.write(f, f.name)
        return buf.getvalue()


@router.get("/api/export", responses={200: {"content": {"application/zip": {}}}})
async def get_export(request: Request) -> Response:
    """A zip: nav2 maps (robot, augmented, costmap as YAML+PGM), keep-out mask + filter info,
    objects GeoJSON, EDITS.json, PNG pictures."""
    st = server(request)
    data = await st.runner.call(export_zip, st.session)
    return Response(
        data,
        media_type="application/zip",
        headers={"Content-Disposition": 'attachment; filename="augmap-export.zip"'},
    )
