"""A live `augmap serve` attacked on 127.0.0.1: out-of-range values through every write path,
the recorded repro requests, foreign Host headers and origins, uploads and limits."""

from __future__ import annotations

import json
import math
import struct
import subprocess
import sys
import time
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect as ws_connect

from .conftest import ServerProcess

REPRO = Path("/work/shared/repro/server")
MAP_YAML = (
    b"image: m.png\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n"
    b"occupied_thresh: 0.65\nfree_thresh: 0.196\n"
)

#: text spliced into the JSON where a number goes: refused values, and -0.0 (a valid zero)
BAD_VALUES = {
    "2^64": "18446744073709551616",
    "1e308": "1e308",
    "NaN": "NaN",
    "inf": "1e999",
    "Infinity": "Infinity",
    "-1e308": "-1e308",
}
OPS = {
    "cells": '{"op": "cells", "action": "occupy", "points": [[{v}, 1.0]]}',
    "stroke": '{"op": "stroke", "action": "unknown", "points": [[1, 1], [{v}, 2], [2, 1]], '
    '"width": 0.2}',
    "stroke-width": '{"op": "stroke", "action": "occupy", "points": [[1, 1], [2, 1]], '
    '"width": {v}}',
    "line": '{"op": "line", "action": "occupy", "points": [[1, 1], [{v}, 1]]}',
    "line-thickness": '{"op": "line", "action": "occupy", "points": [[1, 1], [2, 1]], '
    '"thickness": {v}}',
    "polygon": '{"op": "polygon", "action": "occupy", "points": [[1, 1], [{v}, 1], [1, 2]]}',
    "rectangle": '{"op": "rectangle", "action": "keepout", "points": [[1, 1], [{v}, 2]]}',
    "circle": '{"op": "circle", "action": "occupy", "center": [{v}, 1], "radius": 0.5}',
    "circle-radius": '{"op": "circle", "action": "occupy", "center": [1, 1], "radius": {v}}',
}


def bad_edits() -> Iterator[tuple[str, str]]:
    for op, tmpl in OPS.items():
        for name, v in BAD_VALUES.items():
            yield f"{op}/{name}", tmpl.replace("{v}", v)
    many = ", ".join("[1.0, 1.0]" for _ in range(25_000))
    yield "stroke/25000-points", '{"op": "stroke", "action": "occupy", "points": [' + many + "]}"
    zig = ", ".join(f"[{-0.9 if i % 2 else 2.9}, {-0.4 + 0.0001 * i}]" for i in range(20_000))
    yield (
        "stroke/20000-zigzag",
        '{"op": "stroke", "action": "occupy", "points": [' + zig + '], "width": 3.0}',
    )


def handshake_status(port: int, path: str, host: str) -> int:
    """The HTTP status of a websocket handshake sent with the given Host header."""
    import socket

    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        sock.sendall(
            (
                f"GET {path} HTTP/1.1\r\nHost: {host}\r\nUpgrade: websocket\r\n"
                "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                "Sec-WebSocket-Version: 13\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n" not in head:
            chunk = sock.recv(1024)
            if not chunk:
                break
            head += chunk
    return int(head.split(b" ", 2)[1])


def alive(server: ServerProcess) -> None:
    assert server.proc.poll() is None, server.log.read_text()[-2000:]
    r = httpx.get(server.url + "/healthz", timeout=10)
    assert r.status_code == 200 and r.json()["status"] == "ok"


def rest_post(
    server: ServerProcess, path: str, body: str | bytes, **headers: str
) -> httpx.Response:
    h = {"content-type": "application/json", **headers}
    data = body.encode() if isinstance(body, str) else body
    return httpx.post(server.url + path, content=data, headers=h, timeout=30)


@pytest.mark.slow
def test_out_of_range_values_through_rest_ws_and_rosbridge(server: ServerProcess) -> None:
    before = httpx.get(server.url + "/api/edits").json()["edits"]
    cases = list(bad_edits())
    # REST
    for name, e in cases:
        r = rest_post(server, "/api/edits", '{"edits": [' + e + "]}")
        assert 400 <= r.status_code < 500, (name, r.status_code, r.text[:300])
        assert r.headers["content-type"].startswith("application/json")
        assert r.json()["error"], name
        assert len(r.json()["error"]) < 600, name  # quotes the value shortly
    alive(server)
    # /ws request frames
    with ws_connect(server.ws_url + "/ws", max_size=None) as ws:
        assert json.loads(ws.recv(10))["type"] == "hello"
        for i, (name, e) in enumerate(cases):
            ws.send('{"type": "edits", "id": ' + str(i) + ', "edits": [' + e + "]}")
            while True:
                f = json.loads(ws.recv(30))
                # a frame that is not JSON cannot have its id echoed
                if f["type"] in ("ack", "error") and f.get("id") in (i, None):
                    break
            assert f["type"] == "error" and 400 <= f["status"] < 500, (name, f)
    alive(server)
    # rosbridge: the edit as std_msgs/String data on /augmap/edits
    with ws_connect(server.ws_url + "/rosbridge", max_size=None) as rb:
        rb.send(json.dumps({"op": "set_level", "level": "error"}))
        for i, (name, e) in enumerate(cases):
            rb.send(
                json.dumps(
                    {"op": "publish", "id": f"p{i}", "topic": "/augmap/edits", "msg": {"data": e}}
                )
            )
            st = json.loads(rb.recv(30))
            assert st["op"] == "status" and st["level"] == "error", (name, st)
            assert st.get("id") == f"p{i}" and st["msg"], (name, st)
        # the connection is still served
        rb.send(json.dumps({"op": "call_service", "id": "u1", "service": "/augmap/redo"}))
        resp = json.loads(rb.recv(10))
        assert resp["op"] == "service_response" and resp["id"] == "u1"
    alive(server)
    assert httpx.get(server.url + "/api/edits").json()["edits"] == before  # nothing applied


@pytest.mark.slow
def test_negative_zero_is_a_zero(server: ServerProcess) -> None:
    e = '{"op": "circle", "action": "occupy", "center": [-0.0, 1.0], "radius": 0.25}'
    r = rest_post(server, "/api/edits", '{"edits": [' + e + "]}")
    assert r.status_code == 200, r.text
    got = httpx.get(server.url + "/api/edits").json()["edits"][-1]
    assert got["center"] == [0.0, 1.0] and math.copysign(1.0, got["center"][0]) == 1.0
    r = rest_post(server, "/api/edits", '{"edits": [' + e.replace("0.25", "-0.0") + "]}")
    assert r.status_code == 422 and "radius" in r.json()["error"]


def _repro(name: str) -> bytes:
    p = REPRO / name
    if not p.is_file():
        pytest.skip(f"{p} is not on this machine")
    return p.read_bytes()


@pytest.mark.slow
@pytest.mark.parametrize(
    "name",
    [
        "stroke-2pow64-segv.json",
        "stroke-2pow64-hang.json",
        "edit-circle-radius-1e308.json",
        "author-lone-surrogate.json",
        "deep-nesting.json",
    ],
)
def test_repro_requests_get_4xx(server: ServerProcess, name: str) -> None:
    body = _repro(name)
    paths = ["/api/edits"]
    if name == "deep-nesting.json":
        paths += ["/api/undo", "/api/redo"]
    for path in paths:
        r = rest_post(server, path, body)
        assert 400 <= r.status_code < 500, (path, r.status_code, r.text[:300])
        assert r.json()["error"]
    with ws_connect(server.ws_url + "/rosbridge", max_size=None) as rb:
        rb.send(json.dumps({"op": "set_level", "level": "error"}))
        text = body.decode("utf-8")
        rb.send(
            json.dumps(
                {"op": "publish", "id": "x", "topic": "/augmap/edits", "msg": {"data": text}}
            )
        )
        st = json.loads(rb.recv(30))
        assert st["op"] == "status" and st["level"] == "error", st
        rb.send(json.dumps({"op": "call_service", "id": "u", "service": "/augmap/undo"}))
        assert json.loads(rb.recv(10))["op"] == "service_response"
    alive(server)


@pytest.mark.slow
def test_rejected_robot_map_is_not_committed(tmp_path: Path, map_yaml: Path) -> None:
    body = _repro("robot-map-res-1e-300.json")
    db = tmp_path / "s.sqlite"
    sp = ServerProcess(["--map", str(map_yaml), "--db", str(db)], tmp_path)
    try:
        spec0 = httpx.get(sp.url + "/api/map").json()["spec"]
        v0 = httpx.get(sp.url + "/api/map").json()["version"]
        r = rest_post(sp, "/api/robot/map", body)
        assert r.status_code == 422 and "resolution" in r.json()["error"], r.text
        assert httpx.get(sp.url + "/api/map").json()["version"] == v0
        e = {"op": "cells", "action": "occupy", "points": [[1.0, 1.0]]}
        assert httpx.post(sp.url + "/api/edits", json={"edits": [e]}).status_code == 200
        assert httpx.get(sp.url + "/api/export", timeout=120).status_code == 200
    finally:
        sp.stop()
    sp2 = ServerProcess(["--db", str(db)], tmp_path)  # the database still opens
    try:
        info = httpx.get(sp2.url + "/api/map").json()
        assert info["spec"] == spec0
        assert len(httpx.get(sp2.url + "/api/edits").json()["edits"]) == 1
    finally:
        sp2.stop()


# -- uploads -----------------------------------------------------------------------------------
def png_header_only(w: int, h: int) -> bytes:
    """A PNG whose header says w x h (8-bit grey) with a tiny, truncated image stream."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(b"\0" * 1000))
        + chunk(b"IEND", b"")
    )


@pytest.mark.slow
def test_decompression_bomb_map_refused_by_its_header(server: ServerProcess) -> None:
    files = {
        "yaml": ("m.yaml", MAP_YAML),
        "image": ("m.png", png_header_only(9000, 9000)),
    }
    t0 = time.monotonic()
    r = httpx.post(server.url + "/api/robot/map", files=files, timeout=30)
    assert r.status_code == 413, r.text
    assert "9000 x 9000" in r.json()["error"] and "--max-map-pixels" in r.json()["error"]
    assert time.monotonic() - t0 < 5
    h = httpx.get(server.url + "/healthz").json()
    assert h["loop_stalls_over_50ms"] < 5, h
    alive(server)


def test_pixel_budget_can_be_raised(session: Any, tmp_path: Path) -> None:
    from PIL import Image

    from .conftest import make_client

    img = tmp_path / "m.png"
    Image.new("L", (100, 80), 254).save(img)
    files = {
        "yaml": ("m.yaml", MAP_YAML),
        "image": ("m.png", img.read_bytes()),
    }
    with make_client(session, max_map_pixels=5000) as c:
        r = c.post("/api/robot/map", files=files)
        assert r.status_code == 413 and "100 x 80" in r.json()["error"]
    with make_client(session, max_map_pixels=8000) as c:
        r = c.post("/api/robot/map", files=files)
        assert r.status_code == 200, r.text
        assert session.spec.width == 100 and session.spec.height == 80


# -- origins and hosts -------------------------------------------------------------------------
@pytest.mark.slow
def test_foreign_host_and_origin_are_refused(server: ServerProcess) -> None:
    e = {"edits": [{"op": "cells", "action": "occupy", "points": [[1.0, 1.0]]}]}
    n0 = len(httpx.get(server.url + "/api/edits").json()["edits"])
    # DNS rebinding: the page's host name resolves to 127.0.0.1
    r = httpx.post(server.url + "/api/edits", json=e, headers={"host": "evil.example:80"})
    assert r.status_code == 421 and "DNS rebinding" in r.json()["error"]
    assert httpx.get(server.url + "/api/map", headers={"host": "evil.example"}).status_code == 421
    # a cross-origin write, even with a JSON content type (a browser would preflight first)
    for origin in ("http://evil.example", "http://127.0.0.1:1", "null", "http://localhost"):
        r = httpx.post(server.url + "/api/edits", json=e, headers={"origin": origin})
        assert r.status_code == 403 and "origin" in r.json()["error"], origin
    r = httpx.post(server.url + "/api/edits", json=e, headers={"sec-fetch-site": "cross-site"})
    assert r.status_code == 403
    # text/plain is not a JSON body
    r = httpx.post(
        server.url + "/api/edits", content=json.dumps(e), headers={"content-type": "text/plain"}
    )
    assert r.status_code == 415 and "application/json" in r.json()["error"]
    # websockets from a foreign origin are refused at the handshake
    for path in ("/ws", "/rosbridge", "/"):
        with pytest.raises(InvalidStatus) as ei:
            ws_connect(server.ws_url + path, origin="http://evil.example")  # type: ignore[arg-type]
        assert ei.value.response.status_code == 403
        assert handshake_status(server.port, path, "evil.example") == 403
    assert len(httpx.get(server.url + "/api/edits").json()["edits"]) == n0
    # the server's own origin, and clients without Origin, still write
    own = {"origin": server.url}
    assert httpx.post(server.url + "/api/edits", json=e, headers=own).status_code == 200
    localhost = server.url.replace("127.0.0.1", "localhost")
    r = httpx.post(
        server.url + "/api/edits", json=e, headers={"origin": localhost, "host": localhost[7:]}
    )
    assert r.status_code == 200, r.text
    with ws_connect(server.ws_url + "/ws", origin=server.url) as ws:  # type: ignore[arg-type]
        assert json.loads(ws.recv(10))["type"] == "hello"
    assert len(httpx.get(server.url + "/api/edits").json()["edits"]) == n0 + 2


# -- startup options ---------------------------------------------------------------------------
def run_cli(args: list[str], env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    import os

    return subprocess.run(
        [sys.executable, "-m", "augmap.cli", *args],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
        env={**os.environ, **(env or {})},
    )


def test_whitespace_token_is_refused_at_startup() -> None:
    for args, env in ((["serve", "--token", " "], None), (["serve"], {"AUGMAP_TOKEN": " \t"})):
        r = run_cli(args, env)
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error:") and "token" in lines[0]


def test_bad_allow_origin_is_refused() -> None:
    r = run_cli(["serve", "--allow-origin", "evil.example"])
    assert r.returncode == 2 and r.stderr.startswith("error: --allow-origin")


def _ipv6_loopback() -> bool:
    import socket

    try:
        with socket.socket(socket.AF_INET6) as s:
            s.bind(("::1", 0))
        return True
    except OSError:
        return False


@pytest.mark.slow
@pytest.mark.parametrize("spelling", ["::1", "[::1]"])
def test_ipv6_loopback_binds(tmp_path: Path, spelling: str) -> None:
    import socket

    if not _ipv6_loopback():
        pytest.skip("no IPv6 loopback on this machine")
    with socket.socket(socket.AF_INET6) as s:
        s.bind(("::1", 0))
        port = s.getsockname()[1]
    log = tmp_path / "v6.log"
    with log.open("w") as f:
        p = subprocess.Popen(
            [sys.executable, "-m", "augmap.cli", "serve", "--host", spelling, "--port", str(port)],
            stdout=f,
            stderr=subprocess.STDOUT,
        )
    try:
        url = f"http://[::1]:{port}"
        t0 = time.monotonic()
        while True:
            try:
                r = httpx.get(url + "/healthz", timeout=1)
                break
            except httpx.HTTPError:
                assert p.poll() is None, log.read_text()
                assert time.monotonic() - t0 < 60, log.read_text()
                time.sleep(0.2)
        assert r.status_code == 200
        e = {"edits": [{"op": "cells", "action": "occupy", "points": [[1.0, 1.0]]}]}
        assert httpx.post(url + "/api/edits", json=e, headers={"origin": url}).status_code == 200
        assert f"http://[::1]:{port}/" in log.read_text()
    finally:
        p.terminate()
        p.wait(10)
