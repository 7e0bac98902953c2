"""Load on `augmap serve`: many /ws clients while edits stream in; latency, losses, memory.

A real ``augmap serve`` process on 127.0.0.1 (the Willow Garage map when the datasets are
present, else a generated 20 m x 20 m room) receives ``--rate`` edits/s (open loop: each edit is
sent on schedule whatever the previous answer) for ``--duration`` s while ``--clients`` websocket
clients follow ``/ws``. For every edit and client it measures edit-to-broadcast latency: from the
moment the POST is sent to the moment that client has the edit's ``augmented`` delta.

The peer is the same load against a minimal Starlette websocket broadcaster (no session: each
POST is parsed and one frame of the same size is fanned out through per-client queues), i.e. the
cost of the transport alone; ``ratio`` = augmap / peer.

Prints JSON lines: latency p50 and p99 (ms), messages lost (versions a client never received),
server memory growth (MB, RSS after warm-up -> end), achieved edit rate, server CPU per edit,
the answer (durable commit) latency, event-loop stalls of the server and of this client process,
and what a 4 KiB write+fsync costs on the database's disk meanwhile (a probe every 0.2 s): on a
shared disk the commit's fsync, not the fan-out, makes the tail. ``--db-dir /dev/shm`` measures
without the disk. A warm-up of ``--warmup`` s of edits (not measured) comes first.

    .venv/bin/python bench/serve_load.py                  # 50 clients, 20 edits/s, 60 s
    .venv/bin/python bench/serve_load.py --duration 10    # while developing
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import psutil
import websockets
from rich.progress import Progress

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_ready(url: str, proc: subprocess.Popen[bytes], timeout: float = 90.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode}")
        try:
            if httpx.get(url + "/healthz", timeout=1.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise RuntimeError("server did not start")


def map_and_bbox(tmp: Path) -> tuple[list[str], tuple[float, float, float, float]]:
    """CLI args for the map and the free-space bbox edits are drawn in."""
    sys.path.insert(0, str(ROOT / "src"))
    from augmap.datasets import dataset_path
    from augmap.grid.mapio import read_map, write_map
    from augmap.grid.spec import GridSpec

    p = dataset_path("maps", "willow_garage", "willow-2010-02-18-0.10.yaml")
    if p is not None:
        m = read_map(p)
        x0, y0, x1, y1 = m.spec.bbox()
        return ["--map", str(p)], (x0 + 5, y0 + 5, x1 - 5, y1 - 5)
    spec = GridSpec(0.05, 400, 400, (0.0, 0.0, 0.0))
    d = np.zeros(spec.shape, dtype=np.int8)
    d[[0, -1], :] = 100
    d[:, [0, -1]] = 100
    write_map(tmp / "room.yaml", d, spec)
    return ["--map", str(tmp / "room.yaml")], (1.0, 1.0, 19.0, 19.0)


def random_edit(rng: random.Random, bbox: tuple[float, float, float, float]) -> dict[str, Any]:
    x0, y0, x1, y1 = bbox
    x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
    kind = rng.choice(["polygon", "rectangle", "line", "stroke", "cells"])
    act = rng.choice(["occupy", "occupy", "free", "keepout"])
    s = rng.uniform(0.2, 1.0)
    if kind == "polygon":
        return {
            "op": "polygon",
            "action": act,
            "points": [[x, y], [x + s, y + 0.1], [x + 0.5 * s, y + s]],
        }
    if kind == "rectangle":
        return {"op": "rectangle", "action": act, "points": [[x, y], [x + s, y + s]]}
    if kind == "line":
        return {"op": "line", "action": act, "points": [[x, y], [x + s, y - s]], "thickness": 0.1}
    if kind == "stroke":
        return {
            "op": "stroke",
            "action": act,
            "width": 0.15,
            "points": [[x + 0.1 * i, y + 0.05 * i * i] for i in range(8)],
        }
    return {"op": "cells", "action": act, "points": [[x + 0.05 * i, y] for i in range(5)]}


@dataclass
class Run:
    sent: dict[int, float] = field(default_factory=dict)  # version -> send time
    pending: dict[int, float] = field(default_factory=dict)  # request index -> send time
    recv: list[dict[int, float]] = field(default_factory=list)  # per client: version -> time
    versions: list[int] = field(default_factory=list)
    errors: int = 0
    acks: list[float] = field(default_factory=list)  # POST -> durable answer (ms)
    fsyncs: list[float] = field(default_factory=list)  # write+fsync on the same disk (ms)
    rss: list[float] = field(default_factory=list)
    dropped_clients: int = 0


def change_version(raw: str | bytes, layer: str) -> int | None:
    """The version of a ``change`` frame that holds ``layer``, read without parsing the cells
    (the client process must not be what the benchmark measures)."""
    text = raw if isinstance(raw, str) else raw.decode()
    if not text.startswith('{"type":"change","version":'):
        return None
    if f'"layer":"{layer}"' not in text:
        return None
    head = text[len('{"type":"change","version":') : text.index(",", 27)]
    return int(head)


async def client(
    url: str, got: dict[int, float], stop: asyncio.Event, ready: asyncio.Event, run: Run, layer: str
) -> None:
    async with websockets.connect(url, max_size=None, ping_interval=None) as ws:
        hello = json.loads(await ws.recv())
        assert hello["type"] == "hello", hello
        ready.set()
        while not stop.is_set():
            try:
                raw = await asyncio.wait_for(ws.recv(), 0.5)
            except TimeoutError:
                continue
            except websockets.ConnectionClosed:
                run.dropped_clients += 1
                return
            t = time.perf_counter()
            v = change_version(raw, layer)
            if v is not None:
                got.setdefault(v, t)


async def load(
    base: str,
    args: argparse.Namespace,
    bbox: tuple[float, float, float, float],
    pid: int,
    label: str,
    layer: str,
) -> Run:
    run = Run()
    stop = asyncio.Event()
    readies = [asyncio.Event() for _ in range(args.clients)]
    run.recv = [{} for _ in range(args.clients)]
    ws_url = base.replace("http", "ws") + "/ws"
    tasks = [
        asyncio.create_task(client(ws_url, run.recv[i], stop, readies[i], run, layer))
        for i in range(args.clients)
    ]
    await asyncio.wait_for(asyncio.gather(*(r.wait() for r in readies)), 60)
    lag = {"max": 0.0}

    async def lag_monitor() -> None:  # stalls of this (client) process, for comparison
        while True:
            t = time.perf_counter()
            await asyncio.sleep(0.05)
            lag["max"] = max(lag["max"], time.perf_counter() - t - 0.05)

    lag_task = asyncio.create_task(lag_monitor())
    stop_disk = threading.Event()

    def disk_probe() -> None:  # what one durable commit costs on this disk meanwhile
        with tempfile.NamedTemporaryFile(dir=args.db_dir) as f:
            while not stop_disk.wait(0.2):
                t = time.perf_counter()
                f.write(b"x" * 4096)
                f.flush()
                os.fsync(f.fileno())
                run.fsyncs.append((time.perf_counter() - t) * 1000.0)

    probe = threading.Thread(target=disk_probe, daemon=True)
    probe.start()
    proc = psutil.Process(pid)
    rng = random.Random(7)
    cpu0 = 0.0
    async with httpx.AsyncClient(base_url=base, timeout=30) as http:
        # warm-up (not measured): the first edit of each kind loads its compiled kernels
        for _ in range(int(args.rate * args.warmup)):
            await http.post(
                "/api/edits", json={"edits": [random_edit(rng, bbox)], "author": "warmup"}
            )
            await asyncio.sleep(1.0 / args.rate)
    n = int(args.rate * args.duration)
    limits = httpx.Limits(max_connections=64, max_keepalive_connections=64)
    async with httpx.AsyncClient(base_url=base, timeout=30, limits=limits) as http:

        async def one(i: int, body: dict[str, Any]) -> None:
            t0 = time.perf_counter()
            try:
                r = await http.post("/api/edits", json=body)
                if r.status_code != 200:
                    run.errors += 1
                    return
                v = int(r.json()["version"])
                run.sent[v] = t0
                run.acks.append((time.perf_counter() - t0) * 1000.0)
                run.versions.append(v)
            except httpx.HTTPError:
                run.errors += 1

        posts = []
        ct = proc.cpu_times()
        cpu0 = ct.user + ct.system
        t_start = time.perf_counter()
        with Progress(transient=True) as prog:
            task = prog.add_task(f"{label}: {args.clients} clients, {args.rate} edits/s", total=n)
            next_rss = t_start
            for i in range(n):
                due = t_start + i / args.rate
                now = time.perf_counter()
                if due > now:
                    await asyncio.sleep(due - now)
                posts.append(
                    asyncio.create_task(
                        one(i, {"edits": [random_edit(rng, bbox)], "author": f"bench{i % 5}"})
                    )
                )
                if time.perf_counter() >= next_rss:
                    run.rss.append(proc.memory_info().rss / 1e6)
                    next_rss += 1.0
                prog.update(task, advance=1)
            await asyncio.gather(*posts)
        run.rss.append(proc.memory_info().rss / 1e6)
        achieved = len(run.versions) / (time.perf_counter() - t_start)
        ct = proc.cpu_times()
        run.cpu_ms_per_edit = (ct.user + ct.system - cpu0) * 1000 / max(1, len(run.versions))  # type: ignore[attr-defined]
    await asyncio.sleep(2.0)  # let the last broadcasts arrive
    h = httpx.get(base + "/healthz", timeout=10).json()
    run.server_lag = float(h.get("loop_lag_max_ms", float("nan")))  # type: ignore[attr-defined]
    run.client_lag = lag["max"] * 1000  # type: ignore[attr-defined]
    lag_task.cancel()
    stop_disk.set()
    probe.join(5)
    stop.set()
    await asyncio.gather(*tasks, return_exceptions=True)
    run.achieved = achieved  # type: ignore[attr-defined]
    return run


def summarise(run: Run) -> dict[str, float]:
    lat = []
    lost = 0
    for got in run.recv:
        for v, t0 in run.sent.items():
            t = got.get(v)
            if t is None:
                lost += 1
            else:
                lat.append((t - t0) * 1000.0)
    a = np.asarray(lat) if lat else np.asarray([np.nan])
    warm = run.rss[0] if run.rss else float("nan")
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "lost": float(lost),
        "mem": (run.rss[-1] - warm) if run.rss else float("nan"),
        "rate": float(getattr(run, "achieved", 0.0)),
        "errors": float(run.errors),
        "dropped": float(run.dropped_clients),
        "samples": float(len(lat)),
        "cpu": float(getattr(run, "cpu_ms_per_edit", float("nan"))),
        "server_lag": float(getattr(run, "server_lag", float("nan"))),
        "client_lag": float(getattr(run, "client_lag", float("nan"))),
        "ack_p99": float(np.percentile(run.acks, 99)) if run.acks else float("nan"),
        "fsync_p99": float(np.percentile(run.fsyncs, 99)) if run.fsyncs else float("nan"),
        "fsync_max": float(max(run.fsyncs)) if run.fsyncs else float("nan"),
    }


# -- the peer: a minimal broadcaster without a session --------------------------------------------
def peer_app() -> Any:
    import base64

    from starlette.applications import Starlette
    from starlette.requests import Request
    from starlette.responses import JSONResponse
    from starlette.routing import Route, WebSocketRoute
    from starlette.websockets import WebSocket

    clients: set[asyncio.Queue[str]] = set()
    state = {"version": 0}
    payload = base64.b64encode(bytes(400)).decode()  # about an edit's window

    async def edits(request: Request) -> JSONResponse:
        body = json.loads(await request.body())
        state["version"] += 1
        v = state["version"]
        frame = json.dumps(
            {
                "type": "change",
                "version": v,
                "n": len(body["edits"]),
                "deltas": [
                    {
                        "layer": "augmented",
                        "window": [0, 0, 20, 20],
                        "dtype": "int8",
                        "data": payload,
                    }
                ],
            },
            separators=(",", ":"),
        )
        for q in list(clients):
            try:
                q.put_nowait(frame)
            except asyncio.QueueFull:
                clients.discard(q)
        return JSONResponse({"ids": [v], "version": v})

    async def health(request: Request) -> JSONResponse:
        return JSONResponse({"status": "ok"})

    async def ws(websocket: WebSocket) -> None:
        await websocket.accept()
        q: asyncio.Queue[str] = asyncio.Queue(maxsize=512)
        clients.add(q)
        await websocket.send_text(json.dumps({"type": "hello", "version": state["version"]}))

        async def writer() -> None:
            while True:
                await websocket.send_text(await q.get())

        w = asyncio.create_task(writer())
        try:
            while True:
                m = await websocket.receive()
                if m["type"] == "websocket.disconnect":
                    break
        finally:
            clients.discard(q)
            w.cancel()

    return Starlette(
        routes=[
            Route("/api/edits", edits, methods=["POST"]),
            Route("/healthz", health),
            WebSocketRoute("/ws", ws),
        ]
    )


def foxglove_follower(port: int, stop: threading.Event, counts: dict[str, int]) -> None:
    """A Foxglove client that subscribes to the map, its updates and the scene until ``stop``."""
    sys.path.insert(0, str(ROOT))
    from tests.viewer.fgclient import FoxgloveClient

    c = FoxgloveClient(f"ws://127.0.0.1:{port}", timeout=60)
    try:
        for topic in ("/augmap/map", "/augmap/map_update", "/augmap/scene"):
            c.subscribe(topic)
        while not stop.is_set():
            c.pump(lambda: False, timeout=0.5)
            counts["messages"] = counts.get("messages", 0) + len(c.messages)
            counts["bytes"] = counts.get("bytes", 0) + sum(len(p) for _, _, p in c.messages)
            c.messages.clear()
    finally:
        c.close()


def run_server(
    cmd: list[str],
    port: int,
    args: argparse.Namespace,
    bbox: tuple[float, float, float, float],
    label: str,
    foxglove_port: int | None = None,
) -> dict[str, float]:
    base = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryFile() as logf:
        proc = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT, cwd=ROOT)
        stop = threading.Event()
        counts: dict[str, int] = {}
        follower = None
        try:
            wait_ready(base, proc)
            if foxglove_port is not None:
                follower = threading.Thread(
                    target=foxglove_follower, args=(foxglove_port, stop, counts), daemon=True
                )
                follower.start()
            run = asyncio.run(load(base, args, bbox, proc.pid, label, "augmented"))
        finally:
            stop.set()
            if follower is not None:
                follower.join(10)
            proc.terminate()
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
    out = summarise(run)
    out.update({f"foxglove_{k}": float(v) for k, v in counts.items()})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--rate", type=float, default=20.0, help="edits per second")
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of load")
    ap.add_argument(
        "--warmup",
        type=float,
        default=3.0,
        help="s of unmeasured edits first (compiled kernels load, caches fill)",
    )
    ap.add_argument("--no-peer", action="store_true", help="skip the transport-only peer")
    ap.add_argument(
        "--sync",
        choices=["full", "normal"],
        default="full",
        help="the server's SQLite durability (augmap serve --sync)",
    )
    ap.add_argument(
        "--db-dir",
        type=Path,
        default=None,
        help="where the session database lives (default: a temporary folder; "
        "/dev/shm takes the disk out of the measurement)",
    )
    ap.add_argument(
        "--foxglove",
        action="store_true",
        help="also run the load with `serve --foxglove` and a Foxglove client following the "
        "map, and print the CPU the Foxglove server adds (target <= 10%%)",
    )
    ap.add_argument("--peer-server", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.peer_server:
        import uvicorn

        uvicorn.run(peer_app(), host="127.0.0.1", port=args.peer_server, log_level="warning")
        return
    with tempfile.TemporaryDirectory(prefix="augmap-bench-", dir=args.db_dir) as tmp:
        map_args, bbox = map_and_bbox(Path(tmp))
        args.db_dir = tmp
        port = free_port()
        cmd = [
            sys.executable,
            "-m",
            "augmap.cli",
            "serve",
            "--port",
            str(port),
            "--db",
            str(Path(tmp) / "bench.sqlite"),
            "--log-level",
            "warning",
            *map_args,
        ]
        env_py = os.environ.get("PYTHONPATH", "")
        os.environ["PYTHONPATH"] = str(ROOT / "src") + (os.pathsep + env_py if env_py else "")
        ours = run_server(cmd, port, args, bbox, "augmap serve")
        fox = None
        if args.foxglove:
            fport = free_port()
            mcap = Path(tmp) / "session.mcap"
            fcmd = [*cmd, "--foxglove", "--foxglove-port", str(fport), "--record", str(mcap)]
            fcmd[fcmd.index("--db") + 1] = str(Path(tmp) / "bench-foxglove.sqlite")
            fox = run_server(fcmd, port, args, bbox, "augmap serve --foxglove", fport)
            fox["mcap_mb_per_min"] = (
                mcap.stat().st_size / 1e6 / (args.duration + args.warmup) * 60.0
                if mcap.is_file()
                else float("nan")
            )
        peer = None
        if not args.no_peer:
            pport = free_port()
            peer = run_server(
                [sys.executable, __file__, "--peer-server", str(pport)], pport, args, bbox, "peer"
            )
    name = "starlette-broadcast" if peer else None

    def line(bench: str, value: float, unit: str, key: str | None) -> None:
        pv = peer[key] if (peer and key) else None
        ok = pv is not None and pv != 0 and np.isfinite(pv) and np.isfinite(value)
        ratio = value / pv if ok and pv is not None else None
        fin = bool(np.isfinite(value))
        print(
            json.dumps(
                {
                    "bench": bench,
                    "value": round(value, 3) if fin else None,
                    "unit": unit,
                    "peer": name if key else None,
                    "peer_value": None if pv is None or not np.isfinite(pv) else round(pv, 3),
                    "ratio": None if ratio is None else round(ratio, 3),
                }
            )
        )

    where = "tmpfs" if str(args.db_dir).startswith("/dev/shm") else "disk"
    cfg = f"{args.clients}c_{args.rate:g}eps_{args.duration:g}s_sync-{args.sync}_{where}"
    line(f"serve_load.latency_p50.{cfg}", ours["p50"], "ms", "p50")
    line(f"serve_load.latency_p99.{cfg}", ours["p99"], "ms", "p99")
    line(f"serve_load.lost_messages.{cfg}", ours["lost"], "messages", "lost")
    line(f"serve_load.memory_growth.{cfg}", ours["mem"], "MB", "mem")
    line(f"serve_load.edit_rate.{cfg}", ours["rate"], "edits/s", "rate")
    line(f"serve_load.server_cpu_per_edit.{cfg}", ours["cpu"], "ms", "cpu")
    line(f"serve_load.server_loop_lag_max.{cfg}", ours["server_lag"], "ms", None)
    line(f"serve_load.client_loop_lag_max.{cfg}", ours["client_lag"], "ms", "client_lag")
    line(f"serve_load.ack_latency_p99.{cfg}", ours["ack_p99"], "ms", "ack_p99")
    line(f"serve_load.disk_fsync_p99.{cfg}", ours["fsync_p99"], "ms", None)
    line(f"serve_load.disk_fsync_max.{cfg}", ours["fsync_max"], "ms", None)
    line(f"serve_load.http_errors.{cfg}", ours["errors"], "requests", None)
    line(f"serve_load.dropped_clients.{cfg}", ours["dropped"], "clients", None)
    if fox is not None:
        overhead = (fox["cpu"] - ours["cpu"]) / ours["cpu"] if ours["cpu"] > 0 else float("nan")
        print(
            json.dumps(
                {
                    "bench": f"serve_load.foxglove_cpu_overhead.{cfg}",
                    "value": round(100.0 * overhead, 1),
                    "unit": "%",
                    "peer": "the same load without --foxglove",
                    "peer_value": round(ours["cpu"], 3),
                    "with_foxglove_cpu_ms_per_edit": round(fox["cpu"], 3),
                    "foxglove_messages": int(fox.get("foxglove_messages", 0)),
                    "foxglove_mb": round(fox.get("foxglove_bytes", 0) / 1e6, 2),
                    "latency_p99_ms_with_foxglove": round(fox["p99"], 2),
                    "record_mcap_mb_per_min": round(fox["mcap_mb_per_min"], 1),
                    "target_pct": 10,
                }
            )
        )


if __name__ == "__main__":
    main()
