"""The sweep's steps against a slow numpy reference written from their definitions.

The reference takes the same rays and the same hits (the numpy engine), classifies every ray
from its definition, and decides every cell of the grid by brute force: which rays' pieces
cross it, whether a shadow of its ray set covers part of it, and the height-span rule. The
kernels must agree cell for cell and value for value, over random head poses, alignments and
grids (hypothesis).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from augmap.grid.spec import GridSpec
from augmap.hmd.mesh import RayHits, make_engine
from augmap.hmd.sensor import HmdSensorConfig, VirtualLidar, check_vertical_transform, head_heading

from .conftest import box, open_box, room, shelf
from .test_sensor import head


def scene() -> trimesh.Trimesh:
    """A 5 x 4 m room: a table, a shelf, a crate whose -x side is missing, a hanging duct."""
    return trimesh.util.concatenate(
        [
            room(size=(5.0, 4.0)),
            *shelf(0.3, 3.2, 1.6, 0.5),
            open_box((3.6, 0.4, 0.0), (4.4, 1.2, 0.9), 0),
            box((0.4, 1.0, 1.4), (1.6, 1.3, 1.6)),
        ]
    )


MESH = scene()
ENGINE = make_engine(MESH, "numpy")
# the range is off any distance the room's round numbers make (no ties at the range's end)
CFG = HmdSensorConfig(
    yaw_step=math.radians(9.0), pitch_step=math.radians(7.0), floor_z=0.0, max_distance=3.4567
)


# ------------------------------------------------------------------------------------------------
# the reference


def cell_spans(
    ox: float, oy: float, ux: float, uy: float, w: int, h: int
) -> tuple[np.ndarray, np.ndarray]:
    """[s_in, s_out] (m) of the line o + s u inside every cell (slab method), shape (h, w)."""
    ix, iy = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    lo = np.full((h, w), -np.inf)
    hi = np.full((h, w), np.inf)
    for o, u, c in ((ox, ux, ix), (oy, uy, iy)):
        if u == 0.0:
            outside = ~((c <= o) & (o <= c + 1))
            lo[outside] = np.inf
            hi[outside] = -np.inf
        else:
            t0, t1 = (c - o) / u, (c + 1 - o) / u
            lo = np.maximum(lo, np.minimum(t0, t1))
            hi = np.minimum(hi, np.maximum(t0, t1))
    return lo, hi


def segment_cells(p0: np.ndarray, p1: np.ndarray, w: int, h: int) -> np.ndarray:
    """Bool (h, w): cells whose open interior the segment p0-p1 (cell coordinates) meets."""
    d = p1 - p0
    ix, iy = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    t0 = np.zeros((h, w))
    t1 = np.ones((h, w))
    ok = np.ones((h, w), bool)
    for p, q in (
        (-d[0], p0[0] - ix),
        (d[0], ix + 1 - p0[0]),
        (-d[1], p0[1] - iy),
        (d[1], iy + 1 - p0[1]),
    ):
        if p == 0:
            ok &= q > 0
        else:
            r = q / p
            if p < 0:
                t0 = np.maximum(t0, r)
            else:
                t1 = np.minimum(t1, r)
    return ok & (t1 - t0 > 1e-12)


def interval_where(c0: float, c1: float, lo: float, hi: float) -> tuple[float, float]:
    """{s in [lo, hi] : c0 + c1 s <= 0} as an interval (empty: a > b)."""
    if c1 == 0.0:
        return (lo, hi) if c0 <= 0 else (math.inf, -math.inf)
    r = -c0 / c1
    return (lo, min(hi, r)) if c1 > 0 else (max(lo, r), hi)


def _reference_rays(
    cfg: HmdSensorConfig,
    p: np.ndarray,
    d: np.ndarray,
    hits: RayHits,
    pitch: np.ndarray,
    sets: np.ndarray,
    head_h: float,
    normals: np.ndarray,
) -> list[dict]:
    """Per ray: stretch, mark, shadow, back face, and where its surface may begin."""
    rays = []
    for i in range(len(d)):
        tan = math.tan(pitch[i])
        hit = hits.triangle[i] >= 0
        s_hit = math.hypot(*(hits.points[i, :2] - p[:2])) if hit else math.inf
        hz = hits.points[i, 2] - cfg.floor_z if hit else math.nan
        back = bool(hit and d[i] @ normals[hits.triangle[i]] > math.sin(cfg.back_face_tolerance))
        end = min(s_hit, cfg.max_distance)
        a, b = (0.0, end) if (hit or cfg.clear_on_miss) else (math.inf, -math.inf)
        if not cfg.clear_above_band:  # where head_h + s tan <= z_max
            a, b = interval_where(head_h - cfg.z_max, tan, a, b)
        if back:
            a, b = math.inf, -math.inf
        mark = hit and s_hit <= cfg.max_distance and cfg.z_min <= hz <= cfg.z_max
        sh = (math.inf, -math.inf)
        if hit:  # beyond the hit where hz + (s - s_hit) tan lies in [z_min, z_max]
            lo, hi = interval_where(hz - s_hit * tan - cfg.z_max, tan, s_hit, cfg.max_distance)
            sh = interval_where(cfg.z_min - hz + s_hit * tan, -tan, lo, hi)
        rays.append(
            dict(set=sets[i], tan=tan, a=a, b=b, s=s_hit, hz=hz, mark=mark, back=back, sh=sh)
        )
    # where a marked surface may begin: a neighbouring pitch of the set crossed its plane nearer
    for i, r in enumerate(rays):
        r["edge"] = math.inf
        if not cfg.z_min <= r["hz"] <= cfg.z_max:  # in band, in range or not
            continue
        nf = normals[hits.triangle[i]]
        if abs(nf[2]) < math.sin(cfg.back_face_tolerance):  # walls have no edge within a set
            continue
        for nb in (i - 1, i + 1):
            if not (0 <= nb < len(rays)) or rays[nb]["set"] != r["set"]:
                continue
            with np.errstate(divide="ignore", invalid="ignore"):
                lam = ((hits.points[i] - p) @ nf) / (d[nb] @ nf)
            e = lam * math.cos(pitch[nb])
            if lam > 0 and e < r["s"] - 1e-3 and rays[nb]["s"] >= e - 1e-3:
                r["edge"] = min(r["edge"], e)
    return rays


def _reference_marks(
    lidar: VirtualLidar, rays: list[dict], hits: RayHits, idx: np.ndarray, to_cells: Callable
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(marked, span_lo, span_hi): hit cells and links between neighbouring in-band hits."""
    cfg = lidar.config
    hgt, wid = lidar.spec.shape
    n_pitch = len(cfg.pitches())
    marked = np.zeros((hgt, wid), bool)
    span_lo = lidar.span_lo.copy()
    span_hi = lidar.span_hi.copy()
    cell_of = {}
    for i, r in enumerate(rays):
        if r["mark"]:
            g = to_cells(hits.points[i, :2])[0]
            cell_of[idx[i]] = (i, g)
            cx, cy = int(math.floor(g[0])), int(math.floor(g[1]))
            if 0 <= cx < wid and 0 <= cy < hgt:
                marked[cy, cx] = True
                span_lo[cy, cx] = np.fmin(span_lo[cy, cx], r["hz"])
                span_hi[cy, cx] = np.fmax(span_hi[cy, cx], r["hz"])
    n_sets = len(cfg.yaws())
    wrap = cfg.yaws()[-1] + cfg.yaw_step - cfg.yaws()[0] >= 2 * math.pi - 1e-9
    if cfg.link_distance <= 0:
        return marked, span_lo, span_hi
    for ray_id, (i, g) in cell_of.items():
        k, j = divmod(int(ray_id), n_pitch)
        nbs = [k * n_pitch + j + 1] if j + 1 < n_pitch else []
        if k + 1 < n_sets or wrap:
            nbs.append(((k + 1) % n_sets) * n_pitch + j)
        for nb in nbs:
            if nb not in cell_of:
                continue
            i2, g2 = cell_of[nb]
            same = (np.floor(g) == np.floor(g2)).all()
            near = np.linalg.norm(hits.points[i] - hits.points[i2]) <= cfg.link_distance
            if near and not same:
                marked |= segment_cells(g, g2, wid, hgt)
    return marked, span_lo, span_hi


def _reference_shadows(cfg: HmdSensorConfig, rs: list[dict], head_h: float) -> list[tuple]:
    """The stretches of one set that none of its rays clears."""
    shadows = [r["sh"] for r in rs if r["sh"][0] < r["sh"][1]]
    shadows += [
        (r["edge"], min(r["s"], cfg.max_distance))
        for r in rs
        if r["edge"] < min(r["s"], cfg.max_distance)
    ]
    # under the lowest ray and over the highest one the band is not looked at
    low, top = rs[0], rs[-1]
    shadows.append(
        interval_where(cfg.z_min - head_h, -low["tan"], 0.0, min(low["s"], cfg.max_distance))
    )
    shadows.append(
        interval_where(head_h - cfg.z_max, top["tan"], 0.0, min(top["s"], cfg.max_distance))
    )
    for n, r in enumerate(rs):  # a back face: from the farthest front face below, before it
        if r["back"]:
            before = [
                q["s"]
                for q in rs[:n]
                if not q["back"] and q["hz"] >= cfg.z_min and q["s"] < r["s"] - 1e-3
            ]
            entry = max([0.0, *before])
            if entry < min(r["s"], cfg.max_distance):
                shadows.append((entry, min(r["s"], cfg.max_distance)))
    return shadows


def _reference_pieces(cfg: HmdSensorConfig, r: dict, zones: list[list[float]]) -> list[tuple]:
    """A ray's clearing pieces: its stretch less the zones of the hits it flies past."""
    pieces = [(r["a"], r["b"])]
    for z in zones:
        past = [s for s in z if s < r["b"] - 1e-3]  # hits this ray flies past
        if past:
            lo, hi = past[0] - cfg.hit_margin, past[-1] + cfg.hit_margin
            pieces = [
                q for a, b in pieces for q in ((a, min(b, lo)), (max(a, hi), b)) if q[0] < q[1]
            ]
    return pieces


def _reference_clear_set(
    lidar: VirtualLidar, rs: list[dict], head_h: float, s_in: np.ndarray, s_out: np.ndarray
) -> np.ndarray:
    """The cells one set of rays clears."""
    cfg = lidar.config
    shape = lidar.spec.shape
    hit_s = sorted(r["s"] for r in rs if r["mark"]) if cfg.hit_margin > 0 else []
    zones: list[list[float]] = []
    for s in hit_s:  # hits closer than 2 margins (+1 mm) share a zone
        if zones and s - cfg.hit_margin <= zones[-1][-1] + cfg.hit_margin + 1e-3:
            zones[-1].append(s)
        else:
            zones.append([s])
    shaded = np.zeros(shape, bool)
    for q0, q1 in _reference_shadows(cfg, rs, head_h):
        shaded |= (q0 < s_out) & (q1 > s_in)
    crossed = np.zeros(shape, bool)
    in_span = np.zeros(shape, bool)
    for r in rs:
        if r["a"] > r["b"]:
            continue
        for a, b in _reference_pieces(cfg, r, zones):
            crossed |= np.maximum(a, s_in) < np.minimum(b, s_out)
            u0, u1 = np.maximum(a, s_in), np.minimum(b, s_out)
            h0, h1 = head_h + u0 * r["tan"], head_h + u1 * r["tan"]
            with np.errstate(invalid="ignore"):
                meets = (np.maximum(h0, h1) >= lidar.span_lo) & (
                    np.minimum(h0, h1) <= lidar.span_hi
                )
            in_span |= (u0 <= u1) & meets
    no_span = np.isnan(lidar.span_lo)
    return np.asarray(crossed & ~shaded & (no_span | in_span))


def reference_sweep(
    lidar: VirtualLidar, head_pose: np.ndarray, frame_to_map: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(log-odds, span_lo, span_hi) after one sweep into copies of the lidar's state."""
    cfg = lidar.config
    spec = lidar.spec
    hgt, wid = spec.shape
    t = check_vertical_transform(frame_to_map)
    p, d, idx = lidar.rays(head_pose)
    hits = ENGINE.intersect(p, d)
    n_pitch = len(cfg.pitches())
    pitch = cfg.pitches()[idx % n_pitch]
    sets = idx // n_pitch
    head_h = p[2] - cfg.floor_z
    tri = np.asarray(MESH.vertices)[np.asarray(MESH.faces)]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)

    def to_cells(xy: np.ndarray) -> np.ndarray:
        m = (t[:2, :2] @ np.asarray(xy, float).reshape(-1, 2).T).T + t[:2, 3]
        return spec.world_to_grid(m)

    o = to_cells(p[:2])[0]
    rays = _reference_rays(cfg, p, d, hits, pitch, sets, head_h, normals)
    marked, span_lo, span_hi = _reference_marks(lidar, rays, hits, idx, to_cells)
    # -- clearing, set by set
    cleared = np.zeros((hgt, wid), bool)
    heading = head_heading(head_pose)[2] + math.atan2(t[1, 0], t[0, 0]) - spec.origin[2]
    for k in sorted(set(sets.tolist())):
        yaw = heading + cfg.yaws()[k]
        ux, uy = math.cos(yaw) / spec.resolution, math.sin(yaw) / spec.resolution
        s_in, s_out = cell_spans(o[0], o[1], ux, uy, wid, hgt)
        cleared |= _reference_clear_set(
            lidar, [r for r in rays if r["set"] == k], head_h, s_in, s_out
        )
    # -- one log-odds step per cell
    par = cfg.params
    lo = lidar.layer.logodds.astype(np.float64)
    out = lo.copy()
    out[marked] = np.minimum(lo[marked] + par.l_occ, par.l_max)
    free = cleared & ~marked
    out[free] = np.maximum(lo[free] + par.l_free, par.l_min)
    forget = free & (out < math.log(par.free_thresh / (1 - par.free_thresh)))
    span_lo[forget] = np.nan
    span_hi[forget] = np.nan
    return out.astype(np.float32), span_lo, span_hi


# ------------------------------------------------------------------------------------------------
# the properties


def ray_directions(cfg: HmdSensorConfig, head_pose: np.ndarray) -> np.ndarray:
    """The sweep's directions from the definition: set k at heading + yaw_k, ray j at pitch_j."""
    _, fwd, heading = head_heading(head_pose)
    out = []
    for yaw in cfg.yaws():
        for pitch in cfg.pitches():
            a = heading + yaw
            dvec = np.array(
                [math.cos(pitch) * math.cos(a), math.cos(pitch) * math.sin(a), math.sin(pitch)]
            )
            if cfg.heading_cone is None or dvec @ fwd >= math.cos(cfg.heading_cone / 2):
                out.append(dvec)
    return np.asarray(out)


poses = st.tuples(
    st.floats(0.2, 4.8),
    st.floats(0.2, 3.0),
    st.floats(0.4, 2.0),
    st.floats(-math.pi, math.pi),
    st.floats(-0.9, 0.4),
)
frames = st.tuples(st.floats(-math.pi, math.pi), st.floats(-2.0, 2.0), st.floats(-2.0, 2.0))


@settings(max_examples=40)
@given(poses, st.sampled_from([None, math.radians(100.0)]))
def test_rays_are_the_yaw_sets_times_the_pitches(
    pose: tuple[float, ...], cone: float | None
) -> None:
    cfg = HmdSensorConfig(
        yaw_step=math.radians(9.0), pitch_step=math.radians(7.0), heading_cone=cone
    )
    h = head(*pose)
    p, d, idx = VirtualLidar(GridSpec(0.1, 4, 4), cfg).rays(h)
    np.testing.assert_allclose(p, h[:3, 3])
    np.testing.assert_allclose(d, ray_directions(cfg, h), atol=1e-12)
    assert (np.diff(idx) > 0).all()


def _spec(yaw: float) -> GridSpec:
    # off the 5 cm lattice of the boxes; optionally rotated against the map
    return GridSpec(0.1, 62, 52, (-0.6123, -0.5077, yaw))


@settings(max_examples=40)
@given(
    st.lists(poses, min_size=1, max_size=3),
    frames,
    st.sampled_from([0.0, 0.3]),
    st.sampled_from(
        [
            {},
            {"heading_cone": math.radians(110.0)},
            {"clear_on_miss": True, "link_distance": 0.0},
            {"z_max": 1.3, "pitch_step": math.radians(4.0)},
        ]
    ),
)
def test_sweeps_equal_the_reference_cell_for_cell(
    pose_list: list[tuple[float, ...]],
    frame: tuple[float, float, float],
    spec_yaw: float,
    extra: dict[str, float],
) -> None:
    cfg = replace(CFG, **extra)
    # the scene is in the headset's frame; frame_to_map places it on the (possibly rotated) map
    yaw, tx, ty = frame
    t = np.eye(4)
    t[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    t[:2, 3] = (tx, ty)
    spec = _spec(spec_yaw)
    lidar = VirtualLidar(spec, cfg)
    for pose in pose_list:
        h = head(*pose)
        ref_lo, ref_span_lo, ref_span_hi = reference_sweep(lidar, h, t)
        lidar.observe(ENGINE, h, frame_to_map=t)
        np.testing.assert_array_equal(lidar.layer.logodds, ref_lo)
        np.testing.assert_array_equal(lidar.span_lo, ref_span_lo)
        np.testing.assert_array_equal(lidar.span_hi, ref_span_hi)
