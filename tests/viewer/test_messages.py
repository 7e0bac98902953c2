"""The Foxglove message builders, decoded back with the published protobuf schemas."""

from __future__ import annotations

import math

import numpy as np
from foxglove_schemas_protobuf.Grid_pb2 import Grid as GridPb
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate as ScenePb
from hypothesis import given, settings
from hypothesis import strategies as st

from augmap.grid.spec import GridSpec, Window
from augmap.viewer import messages as m


def _decode_grid(grid: object) -> GridPb:
    pb = GridPb()
    pb.ParseFromString(grid.encode())  # type: ignore[attr-defined]
    return pb


def test_grid_fields_round_trip_cell_for_cell(session) -> None:
    spec = session.spec
    table = m.class_table(session.objects())
    classes = m.class_layer(spec, session.objects(), table)
    grid = m.map_grid(
        spec,
        session.layer("augmented"),
        session.costmap(),
        session.provenance(),
        classes,
        session.keepout_mask(),
        1_500_000_000,
    )
    pb = _decode_grid(grid)
    assert pb.column_count == spec.width
    assert math.isclose(pb.cell_size.x, spec.resolution)
    assert [f.name for f in pb.fields] == list(m.GRID_FIELD_NAMES)
    assert (pb.pose.position.x, pb.pose.position.y) == (spec.origin[0], spec.origin[1])
    assert pb.timestamp.seconds == 1 and pb.timestamp.nanos == 500_000_000
    offs = {f.name: f.offset for f in pb.fields}
    occ = m.decode_grid(pb.data, pb.column_count, pb.cell_stride, offs["occupancy"], signed=True)
    assert np.array_equal(occ, session.layer("augmented"))
    cost = m.decode_grid(pb.data, pb.column_count, pb.cell_stride, offs["cost"])
    assert np.array_equal(cost, session.costmap())
    keep = m.decode_grid(pb.data, pb.column_count, pb.cell_stride, offs["keepout"])
    assert keep.max() == 100 and np.array_equal(keep > 0, session.keepout_mask() > 0)
    cid = m.decode_grid(pb.data, pb.column_count, pb.cell_stride, offs["class_id"])
    names = {v: k for k, v in table.items()}
    # the table's centre cell carries the table's class id
    ix, iy = spec.world_to_cell(np.array([[3.5, 2.4]]))[0]
    assert names[int(cid[iy, ix])] == "table"
    assert int(cid[0, 0]) == 0


@settings(max_examples=40, deadline=None)
@given(
    yaw=st.floats(-math.pi, math.pi),
    ix0=st.integers(0, 20),
    iy0=st.integers(0, 20),
)
def test_window_grid_sits_where_its_cells_are(yaw: float, ix0: int, iy0: int) -> None:
    spec = GridSpec(0.1, 30, 25, (2.0, -1.0, yaw))
    win = Window(ix0, iy0, min(ix0 + 7, 30), min(iy0 + 3, 25))
    sub = m.window_spec(spec, win)
    # the window's cell (0, 0) centre is the full grid's cell (ix0, iy0) centre
    a = spec.cell_to_world(np.array([[ix0, iy0]]))[0]
    b = sub.cell_to_world(np.array([[0, 0]]))[0]
    assert np.allclose(a, b, atol=1e-9)
    data = np.arange(spec.width * spec.height, dtype=np.int64).reshape(spec.shape) % 251
    grid = m.grid_message(sub, {"v": data[win.slices].astype(np.uint8)}, 0)
    pb = _decode_grid(grid)
    got = m.decode_grid(pb.data, pb.column_count, pb.cell_stride, 0)
    assert np.array_equal(got, data[win.slices])


def test_edit_entity_carries_id_author_and_outline() -> None:
    rec = {
        "op": "rectangle",
        "action": "keepout",
        "points": [[1.0, 1.0], [2.0, 3.0]],
        "id": 7,
        "author": "bob",
        "time": 12.5,
    }
    pb = ScenePb()
    pb.ParseFromString(m.scene_update([m.edit_entity(rec, "map", 5, 0.05)], 5).encode())
    (ent,) = pb.entities
    meta = {kv.key: kv.value for kv in ent.metadata}
    assert ent.id == "edit/7" and meta["edit_id"] == "7" and meta["author"] == "bob"
    assert meta["action"] == "keepout"
    (loop,) = ent.lines
    corners = {(p.x, p.y) for p in loop.points}
    assert corners == {(1.0, 1.0), (2.0, 1.0), (2.0, 3.0), (1.0, 3.0)}
    assert pb.deletions[0].type == pb.deletions[0].ALL


def test_covariance_ellipse_is_the_two_sigma_contour() -> None:
    cov = np.array([[0.09, 0.03], [0.03, 0.04]])
    pts = np.asarray(m.ellipse_points(1.0, 2.0, cov, sigma=2.0, n=16)) - [1.0, 2.0]
    d2 = np.einsum("ij,jk,ik->i", pts, np.linalg.inv(cov), pts)
    assert np.allclose(d2, 4.0)


def test_mesh_entity_keeps_every_triangle_when_small_and_thins_large() -> None:
    rng = np.random.default_rng(0)
    v = rng.random((50, 3))
    f = rng.integers(0, 50, (40, 3))
    pb = ScenePb()
    pb.ParseFromString(m.scene_update([m.mesh_entity(v, f, np.eye(4), "map", 0)], 0).encode())
    tri = pb.entities[0].triangles[0]
    assert len(tri.indices) == 3 * len(f)
    # the indexed triangles are the input's, vertex for vertex
    pts = np.array([[p.x, p.y, p.z] for p in tri.points])
    assert np.allclose(pts[np.array(tri.indices)].reshape(-1, 3, 3), v[f])
    ent = m.mesh_entity(v, rng.integers(0, 50, (1000, 3)), None, "map", 0, max_faces=100)
    pb.ParseFromString(m.scene_update([ent], 0).encode())
    assert len(pb.entities[0].triangles[0].indices) // 3 <= 100
