"""The headset: its spatial mesh, its alignment to the map, its pose (and virtual LiDAR)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request

from augmap.errors import AugmapError
from augmap.server import actions
from augmap.server.bodies import AlignmentBody, PoseBody, given, parse_pose_body, save_mesh_upload
from augmap.server.errors import ApiError
from augmap.server.state import WriteRoute, server

router = APIRouter(route_class=WriteRoute, tags=["hmd"])

_MESH_BODY = {
    "requestBody": {
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "properties": {"mesh": {"type": "string", "format": "binary"}},
                }
            }
        }
    }
}


@router.post("/api/hmd/pose")
async def post_hmd_pose(request: Request, body: PoseBody) -> dict[str, Any]:
    """The headset's pose in the map frame; with a mesh uploaded, the virtual LiDAR maps
    what the wearer is looking at into the headset layer."""
    st = server(request)
    p = parse_pose_body(given(body), st.runner.spec.frame_id)
    return await actions.set_pose(st, "hmd", p)


@router.post("/api/hmd/mesh", openapi_extra=_MESH_BODY)
async def post_hmd_mesh(request: Request) -> dict[str, Any]:
    """The headset's spatial mesh (OBJ, PLY, GLB or STL; multipart field ``mesh``, or the
    raw file with ``?name=room.obj``), size-limited; kept for the virtual LiDAR."""
    st = server(request)
    path = await save_mesh_upload(request, st.config, st.work)
    s, hmd = st.session, st.hmd

    def load() -> dict[str, Any]:
        from augmap.hmd.mesh import load_mesh

        try:
            mesh = load_mesh(path)
        except (AugmapError, ValueError) as e:
            raise ApiError(422, f"mesh: {e}") from None
        finally:
            path.unlink(missing_ok=True)
        return {"mesh": hmd.set_mesh(mesh, s.spec), **hmd.status()}

    return await st.runner.call(load)


@router.post("/api/alignment")
async def post_alignment(request: Request, body: AlignmentBody) -> dict[str, Any]:
    """A marker observation aligning the headset's frame to the map (see ``augmap.hmd``)."""
    st = server(request)
    s, hmd, obj = st.session, st.hmd, given(body)

    def apply() -> dict[str, Any]:
        return {**hmd.align(obj, s.robot_pose), "version": int(s.version)}

    return await st.runner.call(apply)


@router.get("/api/hmd")
async def get_hmd(request: Request) -> dict[str, Any]:
    """The headset's alignment state, mesh and number of sweeps."""
    st = server(request)
    return await st.runner.call(st.hmd.status)
