"""Request bodies: bounded reading, JSON content type, the pydantic models, uploads.

Every JSON body route uses :class:`BoundedRoute`: before FastAPI sees the request, the body is
read up to the server's limit (413 past it), must be declared ``application/json`` (415
otherwise: browsers send ``text/plain`` across origins without asking) and is decoded as bounded
JSON (:func:`augmap.jsonio.loads_bounded`: 400 for bytes that are not JSON, 422 for NaN,
nesting or lone surrogates). FastAPI then validates it against the route's model, so the OpenAPI
schema comes from the same models; validation errors read as the library's
(:func:`augmap.server.errors.validation_message`).
"""

from __future__ import annotations

import asyncio
import io
import math
import tempfile
import time
from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from fastapi.routing import APIRoute
from pydantic import BaseModel, ConfigDict, Field, model_validator
from starlette.datastructures import UploadFile
from starlette.requests import Request
from starlette.responses import Response

from augmap.edits.ops import EditModel
from augmap.errors import InputError
from augmap.geometry import Pose2, pose3_to_pose2
from augmap.grid.spec import GridSpec
from augmap.jsonio import JsonSyntaxError, loads_bounded
from augmap.server import rosmsg
from augmap.server.config import ServerConfig
from augmap.server.errors import ApiError
from augmap.server.hmd import parse_matrix
from augmap.server.security import is_json_content_type

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".stl")
IMAGE_SUFFIXES = (".pgm", ".png", ".bmp", ".jpg", ".jpeg", ".tif", ".tiff")
#: bodies larger than this decode off the event loop
OFF_LOOP_BYTES = 256 * 1024


# -- reading ------------------------------------------------------------------------------------
def parse_json(raw: bytes | str, where: str = "request body", max_depth: int = 64) -> Any:
    """Bounded JSON (:func:`augmap.jsonio.loads_bounded`): UTF-8, no NaN/Infinity, limited
    nesting, no lone surrogates; 400 for bytes that are not JSON, 422 for values refused.
    Numbers beyond a float decode as inf: every consumer refuses it naming its field."""
    try:
        return loads_bounded(
            raw, where, max_bytes=len(raw) + 1, max_depth=max_depth, allow_overflow=True
        )
    except JsonSyntaxError as e:
        raise ApiError(400, str(e)) from None
    except InputError as e:
        raise ApiError(422, str(e)) from None


def require_json_content(request: Request) -> None:
    """415 unless the body is declared JSON."""
    ctype = request.headers.get("content-type")
    if not is_json_content_type(ctype):
        raise ApiError(
            415,
            f"expected a JSON body with Content-Type: application/json, got "
            f"{(ctype or 'no Content-Type')[:80]!r}",
        )


async def read_body(request: Request, limit: int) -> bytes:
    """The request body, refused with 413 as soon as it passes ``limit`` bytes."""
    cl = request.headers.get("content-length")
    if cl is not None:
        try:
            n = int(cl)
        except ValueError:
            raise ApiError(400, f"bad Content-Length header {cl[:40]!r}") from None
        if n > limit:
            raise ApiError(413, f"request body of {n} bytes exceeds the limit of {limit} bytes")
    chunks = []
    total = 0
    async for chunk in request.stream():
        total += len(chunk)
        if total > limit:
            raise ApiError(413, f"request body exceeds the limit of {limit} bytes")
        chunks.append(chunk)
    return b"".join(chunks)


async def decode_body(request: Request, raw: bytes, config: ServerConfig) -> Any:
    """A read body as bounded JSON (None when empty); large ones decode off the event loop."""
    if not raw.strip():
        return None
    require_json_content(request)
    if len(raw) > OFF_LOOP_BYTES:
        return await asyncio.to_thread(parse_json, raw, "request body", config.max_json_depth)
    return parse_json(raw, "request body", config.max_json_depth)


async def json_body(request: Request, config: ServerConfig) -> Any:
    """Read and decode a JSON body within the server's limits (an empty body is None)."""
    return await decode_body(request, await read_body(request, config.max_json_bytes), config)


class _DecodedRequest(Request):
    """A request whose body was read and decoded already (FastAPI asks for it again)."""

    def __init__(self, request: Request, raw: bytes, value: Any) -> None:
        super().__init__(request.scope, request.receive)
        self._raw = raw
        self._value = value

    async def body(self) -> bytes:
        return self._raw

    async def json(self) -> Any:
        return self._value


class BoundedRoute(APIRoute):
    """A route whose JSON body is read bounded and decoded strictly before FastAPI parses it."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        """The handler, reading and decoding the JSON body within the server's limits first."""
        handler = super().get_route_handler()
        if self.body_field is None or (self.methods or set()) <= {"GET", "HEAD"}:
            return handler

        async def bounded(request: Request) -> Response:
            config: ServerConfig = request.app.state.server.config
            raw = await read_body(request, config.max_json_bytes)
            value = await decode_body(request, raw, config)
            return await handler(_DecodedRequest(request, raw if raw.strip() else b"", value))

        return bounded


# -- models -------------------------------------------------------------------------------------
class EditsBody(BaseModel):
    """``{"edits": [...]}`` in the EDITS.json form (see ``augmap.edits``), or a bare list."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True)
    edits: list[EditModel] = Field(description="edits, oldest first (op, action, shape)")
    author: str | None = Field(
        default=None, max_length=200, description="author of edits that name none"
    )
    schema_: str | None = Field(default=None, alias="$schema", description="ignored")

    @model_validator(mode="before")
    @classmethod
    def _bare_list(cls, data: Any) -> Any:
        return {"edits": data} if isinstance(data, list) else data


class UndoBody(BaseModel):
    """``{author?}``: undo or redo the last edit (of ``author`` when given)."""

    model_config = ConfigDict(extra="forbid")
    author: str | None = Field(
        default=None,
        max_length=200,
        description="undo/redo only this author's edits (default: anyone's)",
    )


class PoseBody(BaseModel):
    """A planar pose ``{x, y, yaw[, z, frame_id, stamp]}`` (m, rad, map frame), a
    geometry_msgs/PoseStamped (``header``, ``pose``) or ``{head_pose: 4x4[, frame_id]}``."""

    model_config = ConfigDict(extra="allow")
    x: float | None = Field(default=None, description="m")
    y: float | None = Field(default=None, description="m")
    yaw: float | None = Field(default=None, description="rad, counter-clockwise from +x")
    z: float | None = Field(default=None, description="head height (m)")
    frame_id: str | None = Field(default=None, description="default: the map's frame")
    stamp: float | None = Field(default=None, description="UNIX time (s)")
    head_pose: list[list[float]] | None = Field(default=None, description="4x4 map <- head")


class PlanBody(BaseModel):
    """``{goal, start?}``: plan on the session's costmap (map-frame metres)."""

    goal: tuple[float, float] = Field(description="[x, y] map-frame metres")
    start: tuple[float, float] | None = Field(
        default=None, description="[x, y]; default: the robot's pose"
    )


class AlignmentBody(BaseModel):
    """A marker sighting ``{marker_in_hmd: 4x4[, robot_pose]}``, ``{manual: {x, y, yaw[, z]}}``
    or ``{lost: "reason"}``."""

    model_config = ConfigDict(extra="allow")
    marker_in_hmd: Any = Field(default=None, description="4x4 pose of the marker seen (m)")
    robot_pose: Any = Field(default=None, description="{x, y, yaw} of the robot then")
    manual: Any = Field(default=None, description="{x, y, yaw, z}: the headset frame in the map")
    lost: Any = Field(default=None, description="the headset lost tracking: why")


def given(model: BaseModel) -> dict[str, Any]:
    """The fields a client sent (extra ones included), for the hand-written checks."""
    return model.model_dump(exclude_unset=True, by_alias=True)


# -- poses --------------------------------------------------------------------------------------
def _finite(v: Any, field: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
        raise ApiError(422, f"field '{field}': expected a finite number, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class PoseIn:
    """A pose from a request: planar part, height, full orientation if given, frame, stamp."""

    pose: Pose2
    z: float
    quat: tuple[float, float, float, float] | None
    frame_id: str
    stamp: float
    matrix: npt.NDArray[np.float64] | None = None


def _frame(obj: dict[str, Any], default_frame: str) -> str:
    frame = obj.get("frame_id", default_frame)
    if not isinstance(frame, str):
        raise ApiError(422, f"pose: field 'frame_id': expected a string, got {frame!r}")
    return frame


def parse_pose_body(obj: Any, default_frame: str) -> PoseIn:
    """``{x, y, yaw[, z, frame_id]}``, a PoseStamped, or ``{head_pose: 4x4[, frame_id]}``."""
    if not isinstance(obj, dict):
        raise ApiError(422, "pose: expected a JSON object {x, y, yaw} or a PoseStamped")
    if "head_pose" in obj:
        extra = set(obj) - {"head_pose", "frame_id", "stamp"}
        if extra:
            raise ApiError(422, f"pose: unknown fields {sorted(extra)}")
        m = parse_matrix(obj["head_pose"], "head_pose")
        stamp = _finite(obj.get("stamp", time.time()), "stamp")
        return PoseIn(pose3_to_pose2(m), float(m[2, 3]), None, _frame(obj, default_frame), stamp, m)
    if "pose" in obj or "header" in obj:
        try:
            ps = rosmsg.parse_pose_stamped(obj, "pose", default_frame)
        except InputError as e:
            raise ApiError(422, str(e)) from None
        return PoseIn(
            Pose2(ps.position[0], ps.position[1], ps.yaw),
            ps.position[2],
            ps.orientation,
            ps.frame_id,
            ps.stamp,
        )
    unknown = set(obj) - {"x", "y", "yaw", "z", "stamp", "frame_id"}
    if unknown:
        raise ApiError(422, f"pose: unknown fields {sorted(unknown)}")
    for k in ("x", "y", "yaw"):
        if k not in obj:
            raise ApiError(422, f"pose: missing field '{k}'")
    x, y, yaw = (_finite(obj[k], k) for k in ("x", "y", "yaw"))
    z = _finite(obj.get("z", 0.0), "z")
    stamp = _finite(obj.get("stamp", time.time()), "stamp")
    return PoseIn(Pose2(x, y, yaw), z, None, _frame(obj, default_frame), stamp)


# -- uploads ------------------------------------------------------------------------------------
def safe_name(name: str | None, suffixes: tuple[str, ...], field: str) -> str:
    """An upload's file name reduced to a safe base name with an allowed suffix."""
    base = Path((name or "").replace("\\", "/")).name
    suffix = Path(base).suffix.lower()
    if suffix not in suffixes:
        raise ApiError(
            415,
            f"{field}: file type {suffix or '(none)'!r} not accepted "
            f"(expected {', '.join(suffixes)})",
        )
    return "upload" + suffix


def check_upload_length(request: Request, limit: int) -> None:
    """Multipart uploads must announce their size (the parser spools files before we see
    them): 411 without Content-Length, 413 above ``limit``."""
    cl = request.headers.get("content-length")
    if cl is None:
        raise ApiError(411, "multipart uploads need a Content-Length header")
    try:
        n = int(cl)
    except ValueError:
        raise ApiError(400, f"bad Content-Length header {cl[:40]!r}") from None
    if n > limit:
        raise ApiError(413, f"upload of {n} bytes exceeds the limit of {limit} bytes")


def check_image_pixels(data: bytes, budget: int, what: str) -> None:
    """413 when an image's header announces more than ``budget`` pixels (nothing is decoded).

    Headers PIL cannot read are left to the map reader, which names the problem.
    """
    from PIL import Image

    try:
        with Image.open(io.BytesIO(data)) as im:
            w, h = im.size
    except Image.DecompressionBombError:
        raise ApiError(413, f"{what} is far larger than {budget} pixels") from None
    except Exception:
        return
    if w * h > budget:
        raise ApiError(
            413,
            f"{what} has {w} x {h} = {w * h} pixels, more than the budget of {budget} "
            "(augmap serve --max-map-pixels N raises it)",
        )


def check_grid_cells(obj: Any, budget: int) -> None:
    """413 when an OccupancyGrid's ``info`` announces more cells than ``budget``."""
    info = obj.get("info") if isinstance(obj, dict) else None
    if isinstance(info, dict):
        w, h = info.get("width"), info.get("height")
        if isinstance(w, int) and isinstance(h, int) and w * h > budget:
            raise ApiError(
                413,
                f"map: a grid of {w} x {h} cells is more than the budget of {budget} "
                "(augmap serve --max-map-pixels N raises it)",
            )


async def map_from_upload(
    request: Request, config: ServerConfig, work: Path
) -> tuple[npt.NDArray[np.int8], GridSpec]:
    """A map_server YAML + image upload -> (data, spec); the YAML's image key is ignored (the
    uploaded image is used), so no path in the upload ever reaches the file system."""
    import yaml

    from augmap.grid.mapio import read_map

    check_upload_length(request, config.max_upload_bytes)
    async with request.form(max_files=2, max_fields=4) as form:  # closes the spooled files
        y, img = form.get("yaml"), form.get("image")
        if not isinstance(y, UploadFile) or not isinstance(img, UploadFile):
            raise ApiError(
                422, "map upload: multipart fields 'yaml' and 'image' (files) are required"
            )
        img_name = safe_name(img.filename, IMAGE_SUFFIXES, "image")
        ybytes = await y.read(config.max_json_bytes + 1)
        if len(ybytes) > config.max_json_bytes:
            raise ApiError(413, "map upload: the YAML file is too large")
        ibytes = await img.read(config.max_upload_bytes + 1)
    if len(ibytes) > config.max_upload_bytes:
        raise ApiError(413, f"map upload: the image exceeds {config.max_upload_bytes} bytes")
    try:
        doc = yaml.safe_load(ybytes.decode("utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise ApiError(422, f"map.yaml: not valid YAML: {e}") from None
    if not isinstance(doc, dict):
        raise ApiError(422, "map.yaml: expected a mapping of keys (image, resolution, origin, ...)")
    check_image_pixels(ibytes, config.max_map_pixels, "map upload: the image")
    d = Path(tempfile.mkdtemp(dir=work))
    doc["image"] = img_name
    (d / img_name).write_bytes(ibytes)
    (d / "map.yaml").write_text(yaml.safe_dump(doc))
    try:
        # decoding takes a while for large images: off the event loop
        m = await asyncio.to_thread(read_map, d / "map.yaml")
    except InputError as e:
        raise ApiError(422, str(e).replace(str(d) + "/", "")) from None
    return m.data, m.spec


async def save_mesh_upload(request: Request, config: ServerConfig, work: Path) -> Path:
    """A mesh upload (multipart field ``mesh``, or the raw file with ``?name=room.obj``)."""
    ctype = request.headers.get("content-type", "")
    d = Path(tempfile.mkdtemp(dir=work))
    if ctype.startswith("multipart/form-data"):
        check_upload_length(request, config.max_upload_bytes)
        async with request.form(max_files=1, max_fields=2) as form:  # closes the spooled file
            f = form.get("mesh")
            if not isinstance(f, UploadFile):
                raise ApiError(422, "mesh upload: multipart field 'mesh' (a file) is required")
            name = safe_name(f.filename, MESH_SUFFIXES, "mesh")
            data = await f.read(config.max_upload_bytes + 1)
    else:
        name = safe_name(request.query_params.get("name"), MESH_SUFFIXES, "query 'name'")
        data = await read_body(request, config.max_upload_bytes)
    if len(data) > config.max_upload_bytes:
        raise ApiError(413, f"mesh upload exceeds the limit of {config.max_upload_bytes} bytes")
    if not data:
        raise ApiError(422, "mesh upload: empty file")
    p = d / name
    p.write_bytes(data)
    return p
