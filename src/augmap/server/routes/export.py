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

from augmap.server import frames
from augmap.server.bodies import BoundedRoute
from augmap.server.state import server
from augmap.session import Session
from augmap.session.bundle import write_nav2_bundle

router = APIRouter(route_class=BoundedRoute, tags=["map"])


def export_zip(session: Session) -> bytes:
    """The session's nav2 bundle (:func:`augmap.session.bundle.write_nav2_bundle`, with the
    robot and headset layers), its objects, edits and version, zipped (session thread)."""
    spec = session.spec
    with tempfile.TemporaryDirectory(prefix="augmap-export-") as tmp:
        d = Path(tmp)
        write_nav2_bundle(session, d, layers=("robot", "hmd"))
        geo = frames.objects_geojson(session.objects(), spec)
        (d / "objects.geojson").write_text(json.dumps(geo, indent=1))
        edits = [dict(e) for e in session.edits(include_undone=False)]
        (d / "edits.json").write_text(json.dumps({"edits": edits}, indent=1))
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
    """A zip: the nav2 bundle (augmented.yaml, costmap.yaml, keepout.yaml + filter info,
    pictures, stats.json), robot.yaml and hmd.yaml, objects.geojson, edits.json."""
    st = server(request)
    data = await st.runner.call(export_zip, st.session)
    return Response(
        data,
        media_type="application/zip",
        headers={"Content-Disposition": 'attachment; filename="augmap-export.zip"'},
    )
