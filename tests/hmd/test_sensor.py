"""The virtual 3D LiDAR and the full projection, on small synthetic rooms."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.ndimage import binary_dilation

from augmap.errors import InputError
from augmap.grid.occupancy import OCCUPIED
from augmap.grid.spec import GridSpec
from augmap.hmd.mesh import make_engine
from augmap.hmd.sensor import (
    HmdSensorConfig,
    VirtualLidar,
    face_normals,
    full_projection,
    head_heading,
    optical_to_head,
)

from .conftest import box, open_box, room, shelf

# Origin off the 5 cm lattice of the synthetic boxes, so no face lies on a cell border.
SPEC = GridSpec.covering((-0.5123, -0.5077, 6.5, 4.5), 0.05)
TABLE = (2.0, 1.5, 3.0, 2.5)  # table top xy extent (conftest.room)


def head(x: float, y: float, z: float = 1.6, yaw: float = 0.0, pitch: float = 0.0) -> np.ndarray:
    """Head pose (x forward, z up) at (x, y, z) facing yaw, looking down by -pitch."""
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, -sp], [0, 1, 0], [sp, 0, cp]])  # x axis tilted up by pitch
    m = np.eye(4)
    m[:3, :3] = rz @ ry
    m[:3, 3] = [x, y, z]
    return m


def cells_in(
    spec: GridSpec, bbox: tuple[float, float, float, float], shrink: float = 0.0
) -> tuple[slice, slice]:
    x0, y0, x1, y1 = bbox
    return spec.window((x0 + shrink, y0 + shrink, x1 - shrink, y1 - shrink)).slices


POSES = [head(1.0, 1.0), head(4.5, 3.0), head(1.2, 3.2), head(5.0, 0.8), head(3.3, 0.7)]


def mapped(
    mesh: trimesh.Trimesh, cfg: HmdSensorConfig, poses: list[np.ndarray], sweeps: int = 3
) -> VirtualLidar:
    lidar = VirtualLidar(SPEC, cfg)
    eng = make_engine(mesh)
    for _ in range(sweeps):
        for h in poses:
            lidar.observe(eng, h)
    return lidar


# -- config ---------------------------------------------------------------------------------------
def test_default_sweep_is_360_by_90() -> None:
    cfg = HmdSensorConfig()
    assert len(cfg.yaws()) == 360
    assert len(cfg.pitches()) == 90
    assert cfg.ray_count == 32400
    assert cfg.pitches()[-1] == pytest.approx(math.radians(29.0))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"yaw_step": 0.0}, "yaw_step"),
        ({"pitch_step": -1.0}, "pitch_step"),
        ({"max_distance": math.nan}, "max_distance"),
        ({"z_min": 1.0, "z_max": 0.5}, "z_max"),
        ({"pitch_min": -2.0}, "pitch range"),
        ({"yaw_min": 1.0, "yaw_max": 0.0}, "yaw_max"),
        ({"heading_cone": 0.0}, "heading_cone"),
        ({"floor_z": math.inf}, "floor_z"),
        ({"link_distance": -0.1}, "link_distance"),
        ({"z_min": math.nan}, "z_min"),
    ],
)
def test_bad_config_names_the_field(kwargs: dict[str, float], field: str) -> None:
    with pytest.raises(InputError, match=field):
        HmdSensorConfig(**kwargs)


def test_heading_cone_keeps_only_rays_about_the_gaze() -> None:
    cone = math.radians(60)
    lidar = VirtualLidar(SPEC, HmdSensorConfig(heading_cone=cone))
    h = head(1, 1, yaw=0.7, pitch=-0.4)
    _, d, idx = lidar.rays(h)
    fwd = h[:3, 0]
    assert 0 < len(d) < lidar.config.ray_count
    assert (d @ fwd >= math.cos(cone / 2) - 1e-12).all()
    # and every ray of the full sweep inside the cone was kept
    _, dall, _ = VirtualLidar(SPEC, HmdSensorConfig()).rays(h)
    assert len(d) == int((dall @ fwd >= math.cos(cone / 2)).sum())
    assert (np.diff(idx) > 0).all()


def test_head_heading_of_vertical_gaze_uses_the_head_top() -> None:
    h = head(0, 0, yaw=1.0, pitch=-math.pi / 2)
    _, fwd, yaw = head_heading(h)
    assert fwd[2] == pytest.approx(-1.0)
    assert yaw == pytest.approx(1.0)


def test_optical_to_head() -> None:
    cam = np.eye(4)  # camera looking along world +z, image down along world +y
    h = optical_to_head(cam)
    np.testing.assert_allclose(h[:3, 0], [0, 0, 1], atol=1e-12)  # forward = optical z
    np.testing.assert_allclose(h[:3, 2], [0, -1, 0], atol=1e-12)  # up = -optical y


# -- one sweep ------------------------------------------------------------------------------------
def test_one_sweep_updates_each_cell_once_within_the_window() -> None:
    lidar = VirtualLidar(SPEC, HmdSensorConfig())
    win = lidar.observe(make_engine(room()), head(1.0, 1.0))
    p = lidar.config.params
    lo = lidar.layer.logodds
    allowed = np.isclose(lo, 0.0) | np.isclose(lo, p.l_free) | np.isclose(lo, p.l_occ)
    assert allowed.all()
    changed = np.argwhere(lo != 0)
    assert changed.size > 0
    assert (changed[:, 0] >= win.iy0).all() and (changed[:, 0] < win.iy1).all()
    assert (changed[:, 1] >= win.ix0).all() and (changed[:, 1] < win.ix1).all()
    assert lidar.last is not None and lidar.last.rays == 32400
    assert lidar.last.cells == changed.shape[0]


def test_max_distance_bounds_every_update() -> None:
    cfg = HmdSensorConfig(max_distance=1.5, floor_z=0.0)
    lidar = VirtualLidar(SPEC, cfg)
    lidar.observe(make_engine(room()), head(3.0, 2.0))
    iy, ix = np.nonzero(lidar.layer.logodds)
    centres = SPEC.cell_to_world(np.stack([ix, iy], axis=1))
    r = np.hypot(centres[:, 0] - 3.0, centres[:, 1] - 2.0)
    assert r.max() <= 1.5 + SPEC.resolution * math.sqrt(2)
    assert r.max() > 1.3


def test_heading_cone_updates_only_the_wedge_looked_at() -> None:
    cfg = HmdSensorConfig(heading_cone=math.radians(60), floor_z=0.0)
    lidar = VirtualLidar(SPEC, cfg)
    h = head(1.0, 2.0, yaw=0.0, pitch=-0.5)
    lidar.observe(make_engine(room()), h)
    _, d, _ = lidar.rays(h)
    widest = np.abs(np.arctan2(d[:, 1], d[:, 0])).max()  # the cone's yaw extent
    assert math.radians(30) < widest < math.radians(80)
    iy, ix = np.nonzero(lidar.layer.logodds)
    c = SPEC.cell_to_world(np.stack([ix, iy], axis=1))
    far = np.hypot(c[:, 0] - 1.0, c[:, 1] - 2.0) > 0.3
    bearing = np.arctan2(c[far, 1] - 2.0, c[far, 0] - 1.0)
    assert np.abs(bearing).max() < widest + 0.1
    assert far.sum() > 100
    assert (c[far, 0] > 1.0).all()  # nothing behind the wearer


def test_band_gates_marking_only() -> None:
    # Band below the table top: only the leg marks; the top (0.72-0.75 m) does not. The heads
    # are low (0.6 m, a crouching wearer) so the leg under the top is in view.
    low_heads = [head(1.0, 1.0, z=0.6), head(4.5, 3.0, z=0.6), head(4.0, 1.0, z=0.6)]
    low = mapped(room(), HmdSensorConfig(z_min=0.05, z_max=0.5, floor_z=0.0), low_heads)
    tri = low.layer_trinary()
    top_only = cells_in(SPEC, TABLE, 0.15)
    occ = tri[top_only] == OCCUPIED
    assert occ.sum() <= 9  # at most the leg's cells (0.1 m square)
    assert (tri[cells_in(SPEC, (2.45, 1.95, 2.55, 2.05))] == OCCUPIED).sum() >= 3  # its faces
    high = mapped(room(), HmdSensorConfig(z_min=0.05, z_max=1.0, floor_z=0.0), POSES[:2])
    assert (high.layer_trinary()[top_only] == OCCUPIED).mean() > 0.95


def test_rays_above_the_band_do_not_clear_unless_asked() -> None:
    up_only = {"pitch_min": 0.0, "pitch_max": math.radians(30), "z_max": 1.0, "floor_z": 0.0}
    lidar = VirtualLidar(SPEC, HmdSensorConfig(**up_only))
    lidar.observe(make_engine(room()), head(1.0, 1.0, z=1.6))
    assert not (lidar.layer.logodds < 0).any()
    # the paper's literal rule: every ray clears up to its hit, whatever it passes over
    literal = VirtualLidar(
        SPEC, HmdSensorConfig(**up_only, clear_above_band=True, shadows=False, back_faces=False)
    )
    literal.observe(make_engine(room()), head(1.0, 1.0, z=1.6))
    assert (literal.layer.logodds < 0).sum() > 1000


def test_ghost_obstacle_is_cleared_by_floor_hits() -> None:
    chair = box((4.0, 1.0, 0.0), (4.4, 1.4, 0.9))
    with_chair = trimesh.util.concatenate([room(table=False), chair])
    lidar = VirtualLidar(SPEC, HmdSensorConfig(floor_z=0.0))
    eng = make_engine(with_chair)
    for _ in range(4):
        lidar.observe(eng, head(2.5, 1.2))
    cells = cells_in(SPEC, (4.0, 1.0, 4.4, 1.4), 0.06)
    assert (lidar.layer_trinary()[cells_in(SPEC, (4.0, 1.0, 4.4, 1.4), 0.1)] == OCCUPIED).all()
    assert not (lidar.layer_trinary()[cells] == 0).any()  # its hidden far edge is unknown
    # The chair is taken away: rays now reach the floor where it stood and clear it.
    eng2 = make_engine(room(table=False))
    for _ in range(16):
        lidar.observe(eng2, head(2.5, 1.2))
        lidar.observe(eng2, head(5.5, 1.2))
    assert (lidar.layer_trinary()[cells] == 0).all()


def test_rays_mode_agrees_with_full_projection_on_the_room() -> None:
    # Thin walls: rays only ever see a wall's inner face, the full projection sees both.
    mesh = room(wall=0.01)
    cfg = HmdSensorConfig(floor_z=0.0)
    lidar = mapped(mesh, cfg, POSES)
    tri = lidar.layer_trinary()
    full = full_projection(mesh, SPEC, cfg.z_min, cfg.z_max, floor_z=0.0)
    occ_r, occ_f = tri == OCCUPIED, full == OCCUPIED
    iou = (occ_r & occ_f).sum() / (occ_r | occ_f).sum()
    assert iou > 0.8
    # Nothing is marked farther than a cell from in-band geometry (joined hits may cut a corner).
    near = binary_dilation(occ_f, structure=np.ones((3, 3), bool))
    assert not (occ_r & ~near).any()
    assert ((tri == 0) & occ_f).sum() <= 0.01 * occ_f.sum()
    # the overhanging table top is in the layer
    assert (tri[cells_in(SPEC, TABLE, 0.06)] == OCCUPIED).all()


def test_frame_to_map_equals_premoved_mesh() -> None:
    yaw = 0.4
    t = np.eye(4)
    t[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    t[:3, 3] = [0.3, -0.2, 0.5]
    mesh_hmd = room(size=(4.0, 3.0))
    spec = GridSpec.covering((-1.5, -1.5, 4.5, 4.5), 0.05)
    h_hmd = head(1.0, 1.0, z=1.6, yaw=0.2)
    a = VirtualLidar(spec, HmdSensorConfig(floor_z=0.0))
    a.observe(make_engine(mesh_hmd), h_hmd, frame_to_map=t)
    mesh_map = mesh_hmd.copy()
    mesh_map.apply_transform(t)
    b = VirtualLidar(spec, HmdSensorConfig(floor_z=0.5))
    b.observe(make_engine(mesh_map), t @ h_hmd)
    same = (a.layer_trinary() == b.layer_trinary()).mean()
    assert same > 0.998


def test_non_vertical_frame_to_map_is_refused() -> None:
    t = np.eye(4)
    t[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]
    with pytest.raises(InputError, match="rotation about z"):
        VirtualLidar(SPEC).observe(make_engine(room()), head(1, 1), frame_to_map=t)


def test_numpy_engine_gives_the_same_layer() -> None:
    m = room(size=(3.0, 2.0), height=2.0)
    cfg = HmdSensorConfig(yaw_step=math.radians(6), pitch_step=math.radians(6), floor_z=0.0)
    a = VirtualLidar(SPEC, cfg)
    b = VirtualLidar(SPEC, cfg)
    a.observe(make_engine(m, "embree"), head(1.0, 1.0))
    b.observe(make_engine(m, "numpy"), head(1.0, 1.0))
    assert (a.layer_int8() != b.layer_int8()).sum() <= 2


def test_floor_is_estimated_when_not_given() -> None:
    m = room()
    m.apply_translation([0, 0, -1.3])
    lidar = VirtualLidar(SPEC, HmdSensorConfig())
    assert lidar.floor_for(m) == pytest.approx(-1.3)
    lidar.observe(make_engine(m), head(1.0, 1.0, z=0.3))
    assert (lidar.layer_trinary()[cells_in(SPEC, TABLE, 0.1)] == OCCUPIED).mean() > 0.5


def test_grow_keeps_cells() -> None:
    lidar = mapped(room(), HmdSensorConfig(floor_z=0.0), POSES[:1], sweeps=1)
    before = lidar.layer_int8().copy()
    spec2, (dx, dy) = SPEC.grow((-3.0, -2.0, 7.0, 5.0))
    lidar.grow_to(spec2, (dx, dy))
    after = lidar.layer_int8()
    np.testing.assert_array_equal(after[dy : dy + SPEC.height, dx : dx + SPEC.width], before)
    assert lidar.span_lo.shape == spec2.shape


# -- full projection ------------------------------------------------------------------------------
def test_full_projection_classes() -> None:
    full = full_projection(room(), SPEC, 0.05, 1.8, floor_z=0.0)
    assert (full[cells_in(SPEC, TABLE, 0.0)] == OCCUPIED).all()
    assert (full[cells_in(SPEC, (0.5, 0.5, 1.5, 3.5))] == 0).all()  # open floor
    assert full[0, 0] == -1  # outside the room: no geometry
    low = full_projection(room(), SPEC, 0.05, 0.5, floor_z=0.0)
    assert (low[cells_in(SPEC, TABLE, 0.0)] == OCCUPIED).sum() <= 9  # only the leg


def test_full_projection_is_conservative_for_thin_walls() -> None:
    # A single vertical quad (zero thickness) projects to a line of occupied cells.
    wall = trimesh.Trimesh(
        vertices=[[0.2, 0.3, 0.0], [3.7, 2.9, 0.0], [3.7, 2.9, 1.0], [0.2, 0.3, 1.0]],
        faces=[[0, 1, 2], [0, 2, 3]],
    )
    full = full_projection(wall, SPEC, 0.05, 1.8, floor_z=0.0)
    t = np.linspace(0, 1, 400)
    pts = np.stack([0.2 + 3.5 * t, 0.3 + 2.6 * t], axis=1)
    c = SPEC.world_to_cell(pts)
    assert (full[c[:, 1], c[:, 0]] == OCCUPIED).all()
    assert (full == OCCUPIED).sum() <= 2 * len(np.unique(c, axis=0))


def test_full_projection_on_a_rotated_spec() -> None:
    spec = GridSpec(0.05, 160, 160, (3.0, -2.0, math.pi / 4))
    full = full_projection(room(), spec, 0.05, 1.8, floor_z=0.0)
    c = spec.world_to_cell([[2.5, 2.0], [1.0, 1.0]])
    assert full[c[0, 1], c[0, 0]] == OCCUPIED
    assert full[c[1, 1], c[1, 0]] == 0


def test_full_projection_band_check() -> None:
    with pytest.raises(InputError, match="z_max"):
        full_projection(room(), SPEC, 1.0, 0.5, floor_z=0.0)


# -- solids with unseen faces, shelves ------------------------------------------------------------
SIM_CFG = HmdSensorConfig(  # the simulator's headset: a gaze cone, the robot's height band
    z_min=0.05,
    z_max=1.3,
    floor_z=0.0,
    max_distance=4.0,
    pitch_step=math.radians(1.5),
    heading_cone=math.radians(100.0),
)
CRATE = (3.0, 1.6, 3.8, 2.4)  # xy footprint of the crate (conftest room is 6 x 4 m)


def crate(height: float, missing: int) -> trimesh.Trimesh:
    """A closed crate (outward normals) with one face never seen: 0..3 a side, 4 the top."""
    return open_box((CRATE[0], CRATE[1], 0.0), (CRATE[2], CRATE[3], height), missing)


wearer = st.tuples(
    st.floats(0.3, 5.7),
    st.floats(0.3, 3.7),
    st.floats(1.2, 1.8),
    st.floats(-math.pi, math.pi),
    st.floats(-0.9, 0.2),
)


def outside(bbox: tuple[float, float, float, float], x: float, y: float, gap: float) -> bool:
    return not (bbox[0] - gap < x < bbox[2] + gap and bbox[1] - gap < y < bbox[3] + gap)


# derandomized: the search is the same in every run (a known counterexample is pinned below)
@settings(max_examples=30, derandomize=True, database=None)
@given(
    st.sampled_from([0.6, 0.9, 1.2, 2.2]),
    st.integers(0, 4),
    st.lists(wearer, min_size=3, max_size=8),
)
def test_a_crate_with_an_unseen_face_is_never_cleared_inside(
    height: float, missing: int, heads: list[tuple[float, ...]]
) -> None:
    # The floor runs under the crate (the worst case: rays through the hole find a floor to hit).
    mesh = trimesh.util.concatenate([room(table=False), crate(height, missing)])
    eng = make_engine(mesh)
    lidar = VirtualLidar(SPEC, SIM_CFG)
    for x, y, z, yaw, pitch in heads:
        if outside(CRATE, x, y, 0.3):
            lidar.observe(eng, head(x, y, z, yaw, pitch))
    inside = lidar.layer_trinary()[cells_in(SPEC, CRATE, 0.05)]
    assert not (inside == 0).any()


@pytest.mark.xfail(
    strict=True,
    reason="known limitation: a wearer just above a crate's top, 1 m from its one unseen side, "
    "sees the floor inside through the hole just below the top edge; those floor hits are "
    "front faces, so the few cells the rays cross inside the crate are cleared (6 of 225)",
)
def test_a_ray_under_the_top_edge_of_an_open_side_to_the_floor_inside_clears_nothing() -> None:
    mesh = trimesh.util.concatenate([room(table=False), crate(1.2, 0)])  # -x side unseen
    eng = make_engine(mesh)
    lidar = VirtualLidar(SPEC, SIM_CFG)
    for x, y, z, yaw, pitch in [(1, 1, 1.5, 0, 0), (1, 1, 1.5, 0, 0), (2.0, 2.25, 1.25, 0, 0)]:
        lidar.observe(eng, head(x, y, z, yaw, pitch))
    assert not (lidar.layer_trinary()[cells_in(SPEC, CRATE, 0.05)] == 0).any()


def test_rays_into_a_crate_through_its_open_side_hit_back_faces_and_clear_nothing_inside() -> None:
    mesh = trimesh.util.concatenate([room(table=False), crate(2.2, 0)])  # -x side unseen
    eng = make_engine(mesh)
    h = head(1.8, 2.0, 1.6, 0.0, -0.3)  # facing the open side from 1.2 m
    lidar = VirtualLidar(SPEC, SIM_CFG)
    _, d, idx = lidar.rays(h)
    hits = eng.intersect(h[:3, 3], d)
    sweep = lidar.classify(h, np.eye(4), 0.0, d, idx, hits, face_normals(eng))
    q = hits.points
    in_x = (q[:, 0] > CRATE[0] - 0.01) & (q[:, 0] < CRATE[2] + 0.01)
    in_y = (q[:, 1] > CRATE[1] - 0.01) & (q[:, 1] < CRATE[3] + 0.01)
    in_box = hits.hit & in_x & in_y & (q[:, 2] < 2.21)
    walls = in_box & (q[:, 2] > 0.01)  # not the floor inside
    assert walls.sum() > 100
    # the rays that entered hit the inner faces from behind; nothing else is a back face
    assert sweep.rays.back[walls].all()
    assert not sweep.rays.back[hits.hit & ~in_box].any()
    for _ in range(3):
        lidar.update(lidar.classify(h, np.eye(4), 0.0, d, idx, hits, face_normals(eng)))
    assert not (lidar.layer_trinary()[cells_in(SPEC, CRATE, 0.05)] == 0).any()


SHELF = (1.0, 2.8, 4.2, 3.4)  # xy footprint of a shelf against the north wall


@settings(max_examples=30)
@given(st.lists(wearer, min_size=3, max_size=8))
def test_rays_under_a_shelf_s_first_beam_do_not_clear_its_bays(
    heads: list[tuple[float, ...]],
) -> None:
    # Open bays: uprights and 4 cm boards at 0.25, 0.8, 1.35 m; the floor runs under them. The
    # cells under the boards hold obstacles inside the robot's height band: never free.
    x0, y0, x1, y1 = SHELF
    parts = shelf(x0, y0, x1 - x0, y1 - y0, levels=(0.25, 0.8, 1.35))
    mesh = trimesh.util.concatenate([room(table=False), *parts])
    eng = make_engine(mesh)
    lidar = VirtualLidar(SPEC, SIM_CFG)
    # one wearer faces the shelf from 2 m, looking down at it; the others anywhere
    for x, y, z, yaw, pitch in [(2.6, 0.8, 1.6, math.pi / 2, -0.5), *heads]:
        if outside(SHELF, x, y, 0.3):
            lidar.observe(eng, head(x, y, z, yaw, pitch))
    tri = lidar.layer_trinary()
    assert not (tri[cells_in(SPEC, SHELF, 0.05)] == 0).any()
    # ... while the open floor in front of it is cleared
    assert (tri[cells_in(SPEC, (1.6, 1.6, 3.6, 2.6))] == 0).mean() > 0.5
