"""The limits and options of one server (``augmap serve`` builds them from its flags)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from augmap.server.rosmsg import Dialect

#: the web editor's files
STATIC_DIR = Path(__file__).resolve().parent / "static"


@dataclass(frozen=True)
class ServerConfig:
    """Limits and options of one server.

    Attributes:
        token: writes require it when set (Bearer header, or ``?token=``).
        max_json_bytes: largest JSON request body.
        max_upload_bytes: largest upload (map images, meshes).
        max_edits_per_request: edits in one POST or one rosbridge message.
        max_points_per_edit: vertices of one edit.
        ws_queue: frames a ``/ws`` client may have waiting before it is dropped.
        rosbridge_backlog: messages per (rosbridge connection, topic) before it is dropped.
        send_timeout: seconds one frame may take to leave before the client is dropped.
        rosbridge_dialect: what ``/rosbridge`` speaks when a type string does not say.
        fragment_size: split rosbridge frames longer than this (None: never).
        author: the default author of edits without one.
        allow_origins: web page origins (``http://host:port``) allowed to write besides the
            server's own pages.
        allowed_hosts: host names accepted in ``Host`` besides loopback names.
        check_host: refuse foreign ``Host`` headers (off for a server on a public interface).
        max_map_pixels: largest robot map image or grid accepted (pixels), checked from the
            image header before decoding.
        max_json_depth: deepest nesting of a JSON body.
        rosbridge_topics_per_connection: topics one rosbridge connection may create.
        rosbridge_fragment_bytes: bytes of unfinished fragments one connection may hold.
        rosbridge_queued_bytes: bytes queued for one rosbridge connection before it is dropped.
    """

    token: str | None = None
    max_json_bytes: int = 8 * 1024 * 1024
    max_upload_bytes: int = 64 * 1024 * 1024
    max_edits_per_request: int = 500
    max_points_per_edit: int = 20_000
    ws_queue: int = 512
    rosbridge_backlog: int = 256
    send_timeout: float = 5.0
    rosbridge_dialect: Dialect = "ros2"
    fragment_size: int | None = None
    author: str = "anonymous"
    allow_origins: tuple[str, ...] = ()
    allowed_hosts: tuple[str, ...] = ()
    check_host: bool = True
    max_map_pixels: int = 16_000_000
    max_json_depth: int = 64
    rosbridge_topics_per_connection: int = 256
    rosbridge_fragment_bytes: int = 64 * 1024 * 1024
    rosbridge_queued_bytes: int = 256 * 1024 * 1024

    def __post_init__(self) -> None:
        if self.token is not None and not self.token.strip():
            raise ValueError("the token must not be empty or whitespace")
