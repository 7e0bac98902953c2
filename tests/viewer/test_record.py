"""MCAP recordings read back with the mcap reader and decoded with their embedded schemas."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from augmap.geometry import Pose2
from augmap.viewer import messages as m
from augmap.viewer.record import Recording


class JsonDecoderFactory(McapDecoderFactory):
    """JSON channels (the metrics and class table) as dictionaries."""

    def decoder_for(self, message_encoding: str, schema: object) -> object:
        return json.loads if message_encoding == "json" else None


def read_mcap(path: Path) -> dict[str, list[tuple[int, object]]]:
    """topic -> [(log time, decoded message)] using only the schemas stored in the file."""
    out: dict[str, list[tuple[int, object]]] = {}
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append((message.log_time, decoded))
    return out


def test_session_recording_holds_grid_scene_mesh_and_log(session, tmp_path: Path) -> None:
    clock = {"t": 10_000_000_000}
    path = tmp_path / "run.mcap"
    with Recording(path, session, clock=lambda: clock["t"], full_interval=0.5) as rec:
        assert rec.publisher is not None
        for k in range(5):
            clock["t"] += 200_000_000
            session.apply_edits(
                [
                    {
                        "op": "circle",
                        "action": "occupy",
                        "center": [0.5 + 0.4 * k, 3.2],
                        "radius": 0.1,
                    }
                ],
                author="cy",
            )
            session.set_robot_pose(Pose2(0.5 + 0.1 * k, 1.5, 0.0))
            rec.publisher.flush()
        rng = np.random.default_rng(1)
        rec.publisher.log_mesh(rng.random((30, 3)), rng.integers(0, 30, (25, 3)), np.eye(4))
        rec.publisher.log_event("chair moved", "warning")
    topics = read_mcap(path)
    spec = session.spec
    grids = topics["/augmap/map"]
    assert len(grids) >= 2
    _, last = grids[-1]
    assert last.column_count == spec.width and abs(last.cell_size.x - spec.resolution) < 1e-12
    offs = {f.name: f.offset for f in last.fields}
    occ = m.decode_grid(last.data, last.column_count, last.cell_stride, offs["occupancy"], True)
    assert np.array_equal(occ, session.layer("augmented"))
    # log times are the caller's clock, in order
    times = [t for t, _ in grids]
    assert times == sorted(times) and times[0] == 10_000_000_000
    # windows in between, bounded rate for the whole map (5 flushes 0.2 s apart, 0.5 s interval)
    assert len(topics["/augmap/map_update"]) >= 2 and len(grids) <= 4
    _, scene = topics["/augmap/scene"][-1]
    edits = {e.id: {kv.key: kv.value for kv in e.metadata} for e in scene.entities}
    assert edits["edit/1"]["action"] == "keepout" and edits["edit/1"]["author"] == "ann"
    assert edits["edit/7"]["author"] == "cy"
    _, mesh = topics["/hmd/mesh"][-1]
    assert len(mesh.entities[0].triangles[0].indices) == 3 * 25
    _, tf = topics["/tf"][-1]
    assert {(t.parent_frame_id, t.child_frame_id) for t in tf.transforms} >= {
        ("map", "odom"),
        ("odom", "base_link"),
        ("base_link", "laser"),
    }
    _, classes = topics["/augmap/classes"][-1]
    assert sorted(classes["classes"].values()) == ["chair", "table"]
    _, log = topics["/augmap/log"][-1]
    assert log.message == "chair moved"


def test_map_without_session_and_trajectory(tmp_path: Path) -> None:
    from augmap.grid.spec import GridSpec

    path = tmp_path / "slam.mcap"
    spec = GridSpec(0.1, 20, 10, (0.0, 0.0, 0.0))
    occ = np.full(spec.shape, -1, dtype=np.int8)
    occ[2:4, 5:9] = 100
    t = [0]
    with Recording(path, clock=lambda: t[0]) as rec:
        rec.log_occupancy(spec, occ)
        rec.log_scan([1.0, 2.0, 30.0], -0.1, 0.1, max_range=30.0)
        rec.log_trajectory([[0, 0], [1, 0], [1, 1]], loops=[((0, 0), (1, 1))])
    topics = read_mcap(path)
    _, grid = topics["/augmap/map"][0]
    got = m.decode_grid(grid.data, grid.column_count, grid.cell_stride, 0, True)
    assert np.array_equal(got, occ)
    _, scan = topics["/scan"][0]
    assert list(scan.ranges)[:2] == [1.0, 2.0] and np.isinf(scan.ranges[2])
    _, scene = topics["/augmap/scene"][0]
    assert {e.id for e in scene.entities} == {"plan/trajectory", "loop/0"}


def test_scene_messages_carry_only_what_changed(session, tmp_path: Path) -> None:
    clock = {"t": 0}
    path = tmp_path / "scene.mcap"
    with Recording(path, session, clock=lambda: clock["t"], full_interval=100.0) as rec:
        assert rec.publisher is not None
        clock["t"] = 1_000_000
        session.apply_edits([{"op": "circle", "action": "free", "center": [2, 3], "radius": 0.2}])
        rec.publisher.flush()
        clock["t"] = 2_000_000
        session.undo()
        rec.publisher.flush()
    scenes = [s for _, s in read_mcap(path)["/augmap/scene"]]
    first, add, undo, final = scenes[0], scenes[1], scenes[2], scenes[-1]
    assert first.deletions[0].type == first.deletions[0].ALL  # the opening snapshot
    assert [e.id for e in add.entities] == ["edit/3"] and not add.deletions
    assert not undo.entities and [(d.type, d.id) for d in undo.deletions] == [
        (undo.deletions[0].MATCHING_ID, "edit/3")
    ]
    # the closing snapshot holds everything that is left
    assert final.deletions[0].type == final.deletions[0].ALL
    assert {e.id for e in final.entities} == {"edit/1", "edit/2", "object/t1", "object/c1"}
