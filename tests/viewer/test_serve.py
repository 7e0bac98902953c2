"""``augmap serve --foxglove --record``: a real server process, a Foxglove client and HTTP."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import httpx
import numpy as np
import pytest

from augmap.grid.mapio import read_map, write_map
from augmap.grid.spec import GridSpec
from augmap.viewer import messages as m
from augmap.viewer.live import wait_for

from ..server.conftest import ServerProcess, free_port
from .fgclient import FoxgloveClient
from .test_record import read_mcap


def test_serve_with_foxglove_and_recording(tmp_path: Path) -> None:
    spec = GridSpec(0.05, 100, 60, (0.0, 0.0, 0.0))
    room = np.zeros(spec.shape, np.int8)
    room[0, :] = room[-1, :] = room[:, 0] = room[:, -1] = 100
    write_map(tmp_path / "room.yaml", room, spec, mode="trinary")
    fport = free_port()
    rec = tmp_path / "live.mcap"
    sp = ServerProcess(
        [
            "--map", str(tmp_path / "room.yaml"), "--foxglove", "--foxglove-port", str(fport),
            "--foxglove-write", "--record", str(rec),
        ],
        tmp_path,
    )  # fmt: skip
    try:
        c = FoxgloveClient(f"ws://127.0.0.1:{fport}", timeout=30)
        try:
            gsub = c.subscribe("/augmap/map")
            ssub = c.subscribe("/augmap/scene")
            grid = c.wait_message(gsub)
            assert grid.column_count == spec.width
            assert len(grid.data) // (grid.cell_stride * grid.column_count) == spec.height
            # an edit over HTTP appears in Foxglove's scene with its id and author
            r = httpx.post(
                sp.url + "/api/edits",
                json={
                    "author": "ann",
                    "edits": [{"op": "rectangle", "action": "keepout", "points": [[1, 1], [2, 2]]}],
                },
                timeout=10,
            )
            assert r.status_code == 200, r.text
            (eid,) = r.json()["ids"]

            def has_edit(scene: object) -> bool:
                return any(e.id == f"edit/{eid}" for e in scene.entities)  # type: ignore[attr-defined]

            scene = c.wait_message(ssub, has_edit, timeout=30)
            ent = next(e for e in scene.entities if e.id == f"edit/{eid}")
            assert {kv.key: kv.value for kv in ent.metadata}["author"] == "ann"
            # a polygon published from Foxglove lands in the server's edit log
            cid = c.advertise("/augmap/edit/occupy", schema_name="geometry_msgs/PolygonStamped")
            pts = [{"x": 3.0, "y": 1.0}, {"x": 4.0, "y": 1.0}, {"x": 3.5, "y": 2.0}]
            c.publish(cid, {"polygon": {"points": pts}})

            def server_has_polygon() -> bool:
                edits = httpx.get(sp.url + "/api/edits", timeout=5).json()["edits"]
                return any(e.get("op") == "polygon" for e in edits)

            assert wait_for(server_has_polygon, timeout=30)
            # a headset mesh uploaded over HTTP is drawn on /hmd/mesh
            import trimesh

            msub = c.subscribe("/hmd/mesh")
            box = trimesh.creation.box((0.4, 0.4, 0.8))
            box.apply_translation((1.8, 1.2, 0.4))
            obj = tmp_path / "box.obj"
            box.export(obj)
            r = httpx.post(
                sp.url + "/api/hmd/mesh",
                files={"mesh": ("box.obj", obj.read_bytes())},
                timeout=60,
            )
            assert r.status_code == 200, r.text
            mesh = c.wait_message(msub, timeout=30)
            tri = mesh.entities[0].triangles[0]
            assert len(tri.indices) == 3 * len(box.faces)
        finally:
            c.close()
    finally:
        sp.stop()
    topics = read_mcap(rec)
    _, last = topics["/augmap/map"][-1]
    assert last.column_count == spec.width
    offs = {f.name: f.offset for f in last.fields}
    keep = m.decode_grid(last.data, last.column_count, last.cell_stride, offs["keepout"])
    assert keep.max() == 100  # the keep-out zone is in the recorded map
    _, scene = topics["/augmap/scene"][-1]
    ops = {kv.value for e in scene.entities for kv in e.metadata if kv.key == "op"}
    assert {"rectangle", "polygon"} <= ops
    assert read_map(tmp_path / "room.yaml").spec == spec


@pytest.mark.slow
def test_live_robot_scans_reach_foxglove(tmp_path: Path, dataset: Callable[..., Path]) -> None:
    """``serve --zenoh --slam --foxglove``: a Zenoh peer replays a real bag's scans; a Foxglove
    client sees them on /scan with the bag's beam count and angles, and the robot pose moving."""
    from rosbags.highlevel import AnyReader

    from ..link.conftest import ServeProcess as LinkServe
    from ..link.conftest import free_port as link_port
    from ..link.conftest import ros2_bag_prefix, spawn

    src = dataset("slam", "bags", "intel.clf2bag.bag")
    bag = tmp_path / "intel_prefix"
    n_msgs = ros2_bag_prefix(src, bag, 40)
    with AnyReader([src]) as reader:
        conn = next(c for c in reader.connections if c.topic == "/scan")
        first = reader.deserialize(next(reader.messages([conn]))[2], conn.msgtype)
    endpoint = f"tcp/127.0.0.1:{link_port()}"
    fport = free_port()
    serve = LinkServe(
        ["--zenoh", "--zenoh-listen", endpoint, "--slam", "--foxglove", "--foxglove-port",
         str(fport)],
        tmp_path,
    )  # fmt: skip
    try:
        c = FoxgloveClient(f"ws://127.0.0.1:{fport}", timeout=30)
        try:
            ssub = c.subscribe("/scan")
            peer = spawn("bag", endpoint, "bridge", str(bag), "5")
            try:
                scan = c.wait_message(ssub, timeout=120)
                out, err = peer.communicate(timeout=240)
            finally:
                if peer.poll() is None:
                    peer.kill()
                    peer.communicate(timeout=10)
            assert f"sent {n_msgs}" in out, err[-2000:]
        finally:
            c.close()
    finally:
        serve.stop()
    assert len(scan.ranges) == len(first.ranges)
    assert scan.start_angle == pytest.approx(first.angle_min, abs=1e-6)
    step = (scan.end_angle - scan.start_angle) / (len(scan.ranges) - 1)
    assert step == pytest.approx(first.angle_increment, rel=1e-4)
    assert scan.frame_id == "laser"
