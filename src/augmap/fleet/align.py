"""Map-to-map alignment: where one robot's map lies in the session's map, accepted only when
verified.

A robot that joins without a known start pose has a map in a frame of its own. Its pose in the
session frame is searched globally and then checked:

1. **Global correlative search** over every heading and every translation, on grids coarsened
   to ``coarse`` metres (so the search costs seconds, not minutes): the session map's walls
   become a likelihood field (a Gaussian of the distance to the nearest wall, one coarse cell
   wide) minus a penalty on confidently free space far from any wall; the query's wall cells,
   rotated by each candidate heading, are correlated with it for all translations at once by
   FFT (``scipy.fft``; the field's transform is computed once). Heading steps move the
   query's far walls by 1.5 coarse cells at most. Every heading keeps its best few distinct
   peaks.
2. **Refinement** at the map resolution around the best peak: the SLAM's own correlative
   matcher (:func:`augmap.slam.matching.correlative_match`) and then its least-squares
   refinement on the bicubic field (:func:`augmap.slam.matching.refine_pose`), both without a
   motion prior, on a likelihood field two cells wide.
3. **Verification** at the map resolution, with the query map carried into the session grid:
   enough walls seen by both maps (``min_overlap`` cells), most of the query's walls on or next
   to the session's walls (``min_agreement``), few of them in space the session map saw free and
   far from any wall (``max_conflict``; both ways: the session's walls in the query's free
   space count as well), and no other distinct pose nearly as good (``max_ambiguity``, the
   ratio of the second-best distinct peak's score to the best). A corridor seen from two ends,
   or a map too small to say, is left unaligned (the agent's map keeps growing; the hub tries
   again).

The checks have a physical reading rather than values fitted to one log: the tolerance is the
distance a wall may move between two maps of the same building (``tolerance`` = 2 cells), the
conflict is the share of walls standing where a laser passed through, which a true alignment
only sees for what moved (doors, people) and for the maps' own distortions, and the ambiguity
says whether the building itself tells the two poses apart. Measured: true alignments of two
halves of the Intel log (cut at two places) give conflicts of 0.03 and 0.11 and agreements of
0.94 and 0.77; poses 0.5-3 m or 15-90 degrees off give conflicts 0.55-0.86, and the Willow
Garage and H-BRS maps placed in the Intel map 0.60-0.89, so ``max_conflict`` 0.25 leaves about
a factor of two on either side. ``tests/fleet/test_align.py`` exercises the checks on the Intel
log cut into two robots, on deliberately wrong poses, and on a map of another building.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from augmap.fleet.compose import sample_into
from augmap.geometry import Pose2, wrap_angle
from augmap.grid.spec import GridSpec
from augmap.typing import F32Array, FloatArray, I8Array

OCC, FREE = 65, 25  # ROS occupancy thresholds (map_server's defaults)


@dataclass(frozen=True)
class AlignParams:
    """Search and verification settings (see the module doc)."""

    coarse: float = 0.2
    free_penalty: float = 0.5
    peaks_per_angle: int = 3
    distinct_m: float = 1.0
    distinct_rad: float = math.radians(10.0)
    max_points: int = 4000
    tolerance_cells: int = 2
    min_overlap: int = 200
    min_agreement: float = 0.5
    max_conflict: float = 0.25
    max_ambiguity: float = 0.9


@dataclass
class Verification:
    """How well a pose makes the two maps agree (cells of the session grid)."""

    overlap: int  # query wall cells where the session map observed something
    agreement: float  # of those, the share within tolerance of a session wall
    conflict: float  # walls in the other map's far free space, both ways, per wall cell
    passed: bool
    reasons: list[str] = field(default_factory=list)


@dataclass
class AlignResult:
    """The searched pose (session <- query map frame), its checks, and the decision."""

    pose: Pose2
    score: float
    second: float
    verification: Verification
    accepted: bool
    reasons: list[str]
    candidates: int = 0

    @property
    def ambiguity(self) -> float:
        """Second-best distinct score over the best (1 = two poses explain the maps alike)."""
        return self.second / self.score if self.score > 0 else 1.0

    def report(self) -> dict[str, Any]:
        """The result as JSON-ready values (the fleet status shows it)."""
        v = self.verification
        return {
            "accepted": self.accepted,
            "pose": [round(self.pose.x, 4), round(self.pose.y, 4), round(self.pose.yaw, 5)],
            "score": round(self.score, 4),
            "ambiguity": round(self.ambiguity, 4),
            "overlap": v.overlap,
            "agreement": round(v.agreement, 4),
            "conflict": round(v.conflict, 4),
            "reasons": self.reasons,
        }


def _cells_world(spec: GridSpec, mask: npt.NDArray[np.bool_]) -> FloatArray:
    idx = np.argwhere(mask)
    if len(idx) == 0:
        return np.zeros((0, 2))
    return spec.grid_to_world(idx[:, ::-1].astype(np.float64) + 0.5)


def _thin(points: FloatArray, cell: float, limit: int) -> FloatArray:
    """One point per ``cell`` square (the first), at most ``limit`` (evenly strided)."""
    if len(points) == 0:
        return points
    keys = np.floor(points / cell).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    out = points[np.sort(first)]
    if len(out) > limit:
        out = out[np.linspace(0, len(out) - 1, limit).astype(np.int64)]
    return out


def _pool(mask: npt.NDArray[np.bool_], k: int) -> npt.NDArray[np.bool_]:
    h, w = mask.shape
    H, W = -(-h // k), -(-w // k)
    pad = np.zeros((H * k, W * k), dtype=bool)
    pad[:h, :w] = mask
    return np.asarray(pad.reshape(H, k, W, k).any(axis=(1, 3)), dtype=bool)


def _field(occ: npt.NDArray[np.bool_], free: npt.NDArray[np.bool_], res: float, sigma: float,
           penalty: float) -> F32Array:  # fmt: skip
    from scipy.ndimage import distance_transform_edt

    if not occ.any():
        return np.zeros(occ.shape, dtype=np.float32)
    d = distance_transform_edt(~occ) * res
    f = np.exp(-(d**2) / (2 * sigma * sigma))
    f[free & (d > 2 * sigma)] -= penalty
    return f.astype(np.float32)


def verify(
    ref_spec: GridSpec,
    ref: I8Array,
    q_spec: GridSpec,
    query: I8Array,
    pose: Pose2,
    params: AlignParams | None = None,
) -> Verification:
    """Check a pose of the query map (session <- query frame) against the session map."""
    from scipy.ndimage import binary_dilation

    p = params or AlignParams()
    placed = sample_into(ref_spec, ref_spec.full_window(), q_spec, query, pose)
    r_occ, r_free = ref >= OCC, (ref >= 0) & (ref <= FREE)
    q_occ, q_free = placed >= OCC, (placed >= 0) & (placed <= FREE)
    st = np.ones((3, 3), dtype=bool)
    near_r = binary_dilation(r_occ, st, iterations=p.tolerance_cells)
    near_q = binary_dilation(q_occ, st, iterations=p.tolerance_cells)
    both = q_occ & (ref >= 0)
    overlap = int(both.sum())
    agree = int((both & near_r).sum())
    c1 = int((q_occ & r_free & ~near_r).sum())
    c2 = int((r_occ & q_free & ~near_q).sum())
    walls = overlap + int((r_occ & (placed >= 0)).sum())
    agreement = agree / overlap if overlap else 0.0
    conflict = (c1 + c2) / walls if walls else 1.0
    reasons = []
    if overlap < p.min_overlap:
        reasons.append(f"overlap {overlap} wall cells < {p.min_overlap}")
    if agreement < p.min_agreement:
        reasons.append(f"agreement {agreement:.2f} < {p.min_agreement}")
    if conflict > p.max_conflict:
        reasons.append(f"conflict {conflict:.2f} > {p.max_conflict}")
    return Verification(overlap, agreement, conflict, not reasons, reasons)


def _search(
    field_: F32Array,
    origin: tuple[float, float],
    res: float,
    pts: FloatArray,
    params: AlignParams,
) -> tuple[list[tuple[float, float, float, float]], int]:
    """Candidates (score, x, y, yaw) of the global search; pts are centred query walls."""
    from scipy import fft
    from scipy.ndimage import maximum_filter

    r = float(np.percentile(np.hypot(pts[:, 0], pts[:, 1]), 95)) if len(pts) else 1.0
    step = min(math.radians(5.0), 1.5 * res / max(r, res))
    n_ang = max(1, math.ceil(2 * math.pi / step))
    half = math.ceil(float(np.hypot(pts[:, 0], pts[:, 1]).max()) / res) + 1 if len(pts) else 1
    size = 2 * half + 1
    sep = max(1, round(params.distinct_m / res))
    hf, wf = field_.shape
    full = (hf + size - 1, wf + size - 1)
    shape = (fft.next_fast_len(full[0], real=True), fft.next_fast_len(full[1], real=True))
    f_hat = fft.rfft2(field_, shape)
    cands: list[tuple[float, float, float, float]] = []
    n = len(pts)
    for i in range(n_ang):
        th = -math.pi + i * (2 * math.pi / n_ang)
        c, s = math.cos(th), math.sin(th)
        rp = pts @ np.array([[c, s], [-s, c]])
        u = np.floor(rp / res).astype(np.int64) + half
        q = np.zeros((size, size), dtype=np.float32)
        np.add.at(q, (u[:, 1], u[:, 0]), 1.0)
        # correlation = convolution with the flipped raster, all lags at once
        sc = fft.irfft2(f_hat * fft.rfft2(q[::-1, ::-1], shape), shape)[: full[0], : full[1]]
        sc /= n
        peaks = (sc == maximum_filter(sc, size=2 * sep + 1)) & (sc > 0.05)
        idx = np.argwhere(peaks)
        if len(idx) == 0:
            continue
        vals = sc[idx[:, 0], idx[:, 1]]
        for j in np.argsort(vals)[::-1][: params.peaks_per_angle]:
            ky, kx = idx[j]
            # query cell n (points at (n - half) * res) lands on field cell n + lag, whose
            # corner is origin + (n + lag) * res: the translation is origin + (lag + half) * res
            tx = origin[0] + (kx - (size - 1) + half) * res
            ty = origin[1] + (ky - (size - 1) + half) * res
            cands.append((float(vals[j]), tx, ty, th))
    return cands, n_ang


def align_maps(
    ref_spec: GridSpec,
    ref: I8Array,
    q_spec: GridSpec,
    query: I8Array,
    params: AlignParams | None = None,
) -> AlignResult:
    """The pose of the query map in the session map's frame, searched, refined and verified.

    ``ref_spec`` must be axis-aligned (the session grid is).
    """
    from augmap.slam.matching import correlative_match, refine_pose

    p = params or AlignParams()
    res = ref_spec.resolution
    coarse = max(p.coarse, res)
    k = max(1, round(coarse / res))
    coarse = k * res
    walls_q = _cells_world(q_spec, query >= OCC)
    none = Verification(0, 0.0, 1.0, False, ["no walls to align"])
    if len(walls_q) < 10 or not (ref >= OCC).any():
        return AlignResult(Pose2(), 0.0, 0.0, none, False, ["not enough walls in the maps"])
    centre = walls_q.mean(axis=0)
    pts = _thin(walls_q - centre, coarse, p.max_points)
    r_occ = _pool(ref >= OCC, k)
    r_free = _pool((ref >= 0) & (ref <= FREE), k) & ~r_occ
    fld = _field(r_occ, r_free, coarse, coarse, p.free_penalty)
    org = (ref_spec.origin[0], ref_spec.origin[1])
    cands, n_ang = _search(fld, org, coarse, pts, p)
    if not cands:
        return AlignResult(Pose2(), 0.0, 0.0, none, False, ["no candidate pose"])
    cands.sort(reverse=True)
    best = cands[0]
    second = 0.0
    for c in cands[1:]:
        far = math.hypot(c[1] - best[1], c[2] - best[2]) > p.distinct_m
        turned = abs(wrap_angle(c[3] - best[3])) > p.distinct_rad
        if far or turned:
            second = c[0]
            break
    # the centred points at (tx, ty, th): world = R(th) (q - centre) + t
    th = best[3]
    rc = Pose2(0.0, 0.0, th).apply(centre[None, :])[0]
    coarse_pose = Pose2(best[1] - rc[0], best[2] - rc[1], th)
    # refinement at the map resolution: the likelihood field as a probability grid
    occ_f, free_f = ref >= OCC, (ref >= 0) & (ref <= FREE)
    fine = np.clip(_field(occ_f, free_f & ~occ_f, res, 2 * res, 0.0), 0.0, 1.0)
    fine_pts = _thin(walls_q, res, p.max_points)
    step_f = math.radians(360.0) / n_ang / 4
    m = correlative_match(
        fine,
        org,
        res,
        fine_pts,
        (coarse_pose.x, coarse_pose.y, coarse_pose.yaw),
        linear_window=2 * coarse,
        angular_window=2 * 2 * math.pi / n_ang,
        angle_step=step_f,
        translation_cost=0.0,
        rotation_cost=0.0,
        p_min=0.0,
    )
    rf = refine_pose(
        fine,
        org,
        res,
        fine_pts,
        (m.x, m.y, m.yaw),
        translation_weight=0.0,
        rotation_weight=0.0,
        max_iterations=50,
        p_min=0.0,
    )
    pose = Pose2(rf.x, rf.y, rf.yaw)
    v = verify(ref_spec, ref, q_spec, query, pose, p)
    reasons = list(v.reasons)
    amb = second / best[0] if best[0] > 0 else 1.0
    if amb > p.max_ambiguity:
        reasons.append(f"ambiguous: another pose scores {amb:.2f} of the best")
    return AlignResult(pose, best[0], second, v, not reasons, reasons, len(cands))
