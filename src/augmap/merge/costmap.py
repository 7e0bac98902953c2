"""nav2 costmaps from an augmented occupancy map: cost values, inflation, keep-out filter masks.

Cost values are nav2's, defined once in :mod:`augmap.merge.costvalues` (0 free, 1..252 graded,
253 inscribed, 254 lethal, 255 no information).

The static-layer interpretation of an ``int8`` OccupancyGrid follows nav2's ``StaticLayer``
(``interpretValue``): -1 is unknown (``unknown="unknown"`` keeps it 255 like
``track_unknown_space: true``; ``"free"`` makes it 0; ``"lethal"`` makes it 254), values at or
above ``lethal_threshold`` (100) are lethal, and the rest are free (``trinary_costmap: true``) or
scaled ``value / lethal_threshold * 254`` (``trinary=False``).

Inflation follows nav2's ``InflationLayer``: only lethal cells are sources; a cell at Euclidean
distance ``d`` (metres, between cell centres) from the nearest lethal cell gets 254 at d = 0, 253
when ``d <= robot_radius`` (the inscribed radius of a circular robot) and
``int(252 * exp(-cost_scaling_factor * (d - robot_radius)))`` beyond, for cells up to
``ceil(inflation_radius / resolution)`` cells away (nav2's ``cellDistance``). The radius reached is
``max(inflation_radius, robot_radius)`` so that the inscribed ring always exists. The result
combines with the static cost by max, except that an unknown cell is only overwritten by 253/254
(``inflate_unknown: false``) or by any positive cost (``inflate_unknown=True``).

The distance to the nearest lethal cell is an exact Euclidean distance transform. Two backends
give identical results: ``"scipy"`` (``scipy.ndimage.distance_transform_edt``, the reference, used
for small windows) and ``"numba"`` (a separable Felzenszwalb-Huttenlocher transform bounded to the
inflation radius, whose cost grows with the area near obstacles, not with the map); ``"auto"``
picks numba for large grids.

Keep-out cells (a costmap filter in nav2) are applied after inflation and are not inflated unless
``inflate_keepout=True`` (nav2 documents that filters are not inflated; add inflation when a
footprint planner must keep the robot's whole body out). A keep-out mask is exported as an
ordinary map_server map (keep-out cells occupied = 100, the rest free = 0) with the
CostmapFilterInfo parameters (type 0, base 0.0, multiplier 1.0) in nav2's params form.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import numpy.typing as npt
from numba import njit

from augmap.errors import InputError
from augmap.grid.spec import GridSpec, Window
from augmap.merge.costvalues import (
    FREE_SPACE,
    INSCRIBED_INFLATED_OBSTACLE,
    LETHAL_OBSTACLE,
    MAX_NON_OBSTACLE,
    NO_INFORMATION,
)
from augmap.typing import I8Array, U8Array

if TYPE_CHECKING:
    from augmap.merge.policy import Layers, MergeThresholds, Policy


UnknownAs = Literal["unknown", "free", "lethal"]
UNKNOWN_OPTIONS: tuple[str, ...] = ("unknown", "free", "lethal")
Backend = Literal["auto", "scipy", "numba"]
_AUTO_NUMBA_CELLS = 250_000

#: The robot's inscribed radius (m) every command and the session use unless told otherwise:
#: nav2_bringup's ``nav2_params.yaml`` (a TurtleBot3-sized robot).
DEFAULT_ROBOT_RADIUS = 0.22
#: How far costs decay around obstacles (m): nav2's inflation layer default.
DEFAULT_INFLATION_RADIUS = 0.55
#: Exponential decay of the graded costs (1/m): nav2_bringup's ``nav2_params.yaml``.
DEFAULT_COST_SCALING_FACTOR = 3.0
#: Largest robot or inflation radius (m).
MAX_RADIUS_M = 100.0


@dataclass(frozen=True, slots=True)
class CostmapParams:
    """How an occupancy map becomes a nav2 costmap (validated when made; immutable).

    The names and meanings are nav2's (``StaticLayer`` and ``InflationLayer`` parameters), so a
    ``nav2_params.yaml`` translates one to one; the defaults are nav2's (module constants
    ``DEFAULT_*``), the same for ``augmap merge``, ``augmap plan``, ``augmap serve``, the session
    and the simulator.

    Attributes:
        robot_radius: inscribed radius of the robot (m): cells this close to a lethal cell get
            253 (a circular robot centred there touches the obstacle).
        inflation_radius: how far graded costs reach from lethal cells (m).
        cost_scaling_factor: exponential decay rate of the graded costs (1/m).
        unknown: what -1 cells become: "unknown" (255, nav2's ``track_unknown_space: true``),
            "free" (0) or "lethal" (254).
        lethal_threshold: occupancy (1..100) at or above which a cell is lethal.
        trinary: nav2's ``trinary_costmap``: below the threshold is free; False scales
            ``value / lethal_threshold * 254``.
        inflate_unknown: let graded inflation overwrite unknown cells.
        inflate_keepout: treat keep-out cells as obstacles for inflation too (nav2 does not
            inflate filters; a footprint planner keeping the robot's whole body out wants it).
    """

    robot_radius: float = DEFAULT_ROBOT_RADIUS
    inflation_radius: float = DEFAULT_INFLATION_RADIUS
    cost_scaling_factor: float = DEFAULT_COST_SCALING_FACTOR
    unknown: UnknownAs = "unknown"
    lethal_threshold: int = 100
    trinary: bool = True
    inflate_unknown: bool = False
    inflate_keepout: bool = False

    def __post_init__(self) -> None:
        for name in ("robot_radius", "inflation_radius", "cost_scaling_factor"):
            raw = getattr(self, name)
            if isinstance(raw, bool) or not isinstance(raw, numbers.Real):
                raise InputError(f"{name} must be a number, got {raw!r}")
            v = float(raw)
            if not (math.isfinite(v) and v >= 0):
                raise InputError(f"{name} must be a finite number >= 0, got {v!r}")
            if name != "cost_scaling_factor" and v > MAX_RADIUS_M:
                raise InputError(f"{name} must be at most {MAX_RADIUS_M:g} m, got {v!r}")
            object.__setattr__(self, name, v)
        if self.unknown not in UNKNOWN_OPTIONS:
            raise InputError(
                f"unknown must be one of {', '.join(UNKNOWN_OPTIONS)}, got {self.unknown!r}"
            )
        lt = self.lethal_threshold
        if isinstance(lt, bool) or not isinstance(lt, numbers.Integral) or not 1 <= int(lt) <= 100:
            raise InputError(f"lethal_threshold must be an integer in 1..100, got {lt!r}")
        object.__setattr__(self, "lethal_threshold", int(lt))
        for name in ("trinary", "inflate_unknown", "inflate_keepout"):
            v = getattr(self, name)
            if not isinstance(v, (bool, np.bool_)):
                raise InputError(f"{name} must be true or false, got {v!r}")
            object.__setattr__(self, name, bool(v))

    def inflation_cells(self, resolution: float) -> int:
        """Radius in cells that inflation reaches on a grid of ``resolution`` (see module)."""
        return inflation_cells(resolution, self.robot_radius, self.inflation_radius)

    def replace(self, **changes: Any) -> CostmapParams:
        """A copy with ``changes`` (validated); an unknown name is an InputError naming it."""
        bad = set(changes) - set(COSTMAP_PARAM_NAMES)
        if bad:
            raise InputError(
                f"unknown costmap parameter(s) {', '.join(sorted(bad))} "
                f"(expected {', '.join(COSTMAP_PARAM_NAMES)})"
            )
        return dataclasses.replace(self, **changes)

    def to_json(self) -> dict[str, Any]:
        """The parameters as a flat JSON object (the field names)."""
        return {name: getattr(self, name) for name in COSTMAP_PARAM_NAMES}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> CostmapParams:
        """Parameters from the fields of ``d`` that name one (others are ignored; missing
        ones take the defaults)."""
        return cls(**{k: d[k] for k in COSTMAP_PARAM_NAMES if k in d})


COSTMAP_PARAM_NAMES: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(CostmapParams))


# ---------------------------------------------------------------------------------------------
# static interpretation
# ---------------------------------------------------------------------------------------------
def static_costs(
    occ: npt.ArrayLike,
    unknown: str = "unknown",
    lethal_threshold: int = 100,
    trinary: bool = True,
) -> U8Array:
    """nav2 StaticLayer costs (uint8, same shape) of ROS int8 occupancy values ``occ``.

    Args:
        occ: [iy, ix] int8, -1 unknown, 0..100 occupancy.
        unknown: "unknown" (255), "free" (0) or "lethal" (254) for -1 cells.
        lethal_threshold: occupancy at or above which a cell is lethal (1..100).
        trinary: True: below the threshold is free; False: scaled value / threshold * 254.
    """
    lut = static_lut(unknown, lethal_threshold, trinary)
    src = np.ascontiguousarray(np.asarray(occ), dtype=np.int8).view(np.uint8)
    out = np.empty(src.shape, dtype=np.uint8)
    _apply_lut(lut, src.reshape(-1), out.reshape(-1))
    return out


def static_lut(
    unknown: str = "unknown", lethal_threshold: int = 100, trinary: bool = True
) -> U8Array:
    """StaticLayer cost of every int8 value, indexed by the value viewed as uint8."""
    if unknown not in UNKNOWN_OPTIONS:
        raise InputError(f"unknown must be one of {', '.join(UNKNOWN_OPTIONS)}, got {unknown!r}")
    if not 1 <= int(lethal_threshold) <= 100:
        raise InputError(f"lethal_threshold must be in 1..100, got {lethal_threshold!r}")
    lut = np.zeros(256, dtype=np.uint8)  # indexed by the int8 value viewed as uint8
    values = np.arange(256, dtype=np.int16)
    signed = np.where(values > 127, values - 256, values)
    known = (signed >= 0) & (signed <= 100)
    if trinary:
        lut[known] = FREE_SPACE
    else:
        lut[known] = (signed[known] / float(lethal_threshold) * LETHAL_OBSTACLE).astype(np.uint8)
    lut[known & (signed >= lethal_threshold)] = LETHAL_OBSTACLE
    unknown_costs = {"unknown": NO_INFORMATION, "free": FREE_SPACE, "lethal": LETHAL_OBSTACLE}
    lut[~known] = unknown_costs[unknown]
    return lut


@njit(cache=True)
def _apply_lut(lut: U8Array, src: U8Array, out: U8Array) -> None:
    for i in range(src.size):
        out[i] = lut[src[i]]


def _keepout_view(keepout: npt.ArrayLike) -> tuple[U8Array, U8Array]:
    """(mask as uint8, cost LUT): bool True -> 254; int8 100 -> 254, 1..99 graded, else 0."""
    k = np.ascontiguousarray(np.asarray(keepout))
    lut = np.zeros(256, dtype=np.uint8)
    if k.dtype == np.bool_:
        lut[1] = LETHAL_OBSTACLE
        return k.view(np.uint8), lut
    v = np.arange(1, 100)
    lut[1:100] = (v * LETHAL_OBSTACLE // 100).astype(np.uint8)
    lut[100] = LETHAL_OBSTACLE
    if k.dtype == np.uint8:
        lut[101:] = LETHAL_OBSTACLE
        return k, lut
    return k.astype(np.int16).clip(-1, 100).astype(np.int8).view(np.uint8), lut


@njit(cache=True)
def _apply_keepout(cost: U8Array, k: U8Array, lut: U8Array) -> None:
    for i in range(cost.size):
        kc = lut[k[i]]
        if kc > 0:
            c = cost[i]
            if c == 255 or kc > c:
                cost[i] = kc


@njit(cache=True)
def _static_pass(
    occ: U8Array,
    lut: U8Array,
    obstacles: npt.NDArray[np.bool_],
    has_obs: bool,
    keep: U8Array,
    keep_lut: U8Array,
    has_keep: bool,
    base: U8Array,
) -> None:
    """base = lut[occ] (+ obstacles, + keep-out when it is inflated), all [iy, ix]."""
    h, w = base.shape
    for y in range(h):
        for x in range(w):
            c = lut[occ[y, x]]
            if has_obs and obstacles[y, x]:
                c = 254
            if has_keep:
                kc = keep_lut[keep[y, x]]
                if kc > 0 and (c == 255 or kc > c):
                    c = kc
            base[y, x] = c


@njit(cache=True)
def _static_trinary(occ: U8Array, unknown_cost: int, base: U8Array) -> None:
    """The default StaticLayer (trinary, lethal at 100) without look-ups, so it vectorises:
    (uint8 views) 0..99 -> 0, 100 -> 254, -1 (255) and invalid -> ``unknown_cost``."""
    u = np.uint8(unknown_cost)
    for i in range(occ.size):
        v = occ[i]
        base[i] = np.uint8((v == 100) * np.uint8(254) + (v > 100) * u)


@njit(cache=True)
def _overlay_lethal(base: U8Array, mask: U8Array) -> None:
    """base = 254 where mask (bool as uint8), branch-free."""
    for i in range(base.size):
        m = mask[i]
        base[i] = np.uint8(m * np.uint8(254) + (1 - m) * base[i])


# ---------------------------------------------------------------------------------------------
# inflation
# ---------------------------------------------------------------------------------------------
def inflation_cells(resolution: float, robot_radius: float, inflation_radius: float) -> int:
    """Radius in cells reached by inflation: ceil(max(inflation, robot) / resolution) (nav2)."""
    r = max(float(inflation_radius), float(robot_radius), 0.0)
    if r <= 0.0:
        return 0
    return max(0, math.ceil(r / resolution - 1e-9))


def cost_lut(
    resolution: float, robot_radius: float, inflation_radius: float, cost_scaling_factor: float
) -> U8Array:
    """Inflation cost by squared cell distance: ``lut[dx*dx + dy*dy]`` for distances <= radius."""
    rc = inflation_cells(resolution, robot_radius, inflation_radius)
    d2 = np.arange(rc * rc + 1, dtype=np.float64)
    d = np.sqrt(d2) * resolution
    lut = np.empty(d2.shape, dtype=np.uint8)
    factor = np.exp(-cost_scaling_factor * (d - robot_radius))
    graded = np.floor(MAX_NON_OBSTACLE * factor)
    lut[:] = np.clip(graded, 0, MAX_NON_OBSTACLE).astype(np.uint8)
    lut[d <= robot_radius] = INSCRIBED_INFLATED_OBSTACLE
    lut[0] = LETHAL_OBSTACLE
    return lut


@njit(cache=True)
def _vertical_distance(base: npt.NDArray[np.uint8], cap: int, g: npt.NDArray[Any]) -> None:
    """Per column, |dy| to the nearest lethal (254) cell, capped at ``cap``: an initial pass
    and two min-plus-one sweeps, each a row-major loop that vectorises."""
    h, w = base.shape
    for y in range(h):
        for x in range(w):
            g[y, x] = (base[y, x] != 254) * cap
    for y in range(1, h):
        for x in range(w):
            v = g[y - 1, x] + 1
            if v < g[y, x]:  # noqa: PLR1730 - a conditional store is faster here
                g[y, x] = v
    _vertical_backward(g)


@njit(cache=True)
def _vertical_backward(g: npt.NDArray[Any]) -> None:
    """The upward pass: g = min(g, g below + 1)."""
    h, w = g.shape
    for y in range(h - 2, -1, -1):
        for x in range(w):
            v = g[y + 1, x] + 1
            if v < g[y, x]:  # noqa: PLR1730 - a conditional store is faster here
                g[y, x] = v


@njit(cache=True)
def _inflate_rows(
    out: npt.NDArray[np.uint8],
    g: npt.NDArray[Any],
    lut: npt.NDArray[np.uint8],
    rc: int,
    inflate_unknown: bool,
) -> None:
    """Row pass of a bounded exact EDT (Felzenszwalb-Huttenlocher lower envelope of the
    parabolas (x - q)^2 + g[y, q]^2 over the sites with g <= rc), writing costs in place."""
    h, w = out.shape
    span_of = np.empty(rc + 1, dtype=np.int64)  # floor(sqrt(rc^2 - g^2)), exactly
    for gg in range(rc + 1):
        reach = rc * rc - gg * gg
        sp = int(math.sqrt(reach))
        while (sp + 1) * (sp + 1) <= reach:
            sp += 1
        while sp * sp > reach:
            sp -= 1
        span_of[gg] = sp
    thr = 1 if inflate_unknown else 253
    v = np.empty(w, dtype=np.int64)  # sites (columns) of the lower envelope
    hv = np.empty(w, dtype=np.int64)  # their heights g
    key = np.empty(w, dtype=np.int64)  # g^2 + q^2
    z = np.empty(w + 1, dtype=np.float64)  # envelope boundaries
    for y in range(h):
        n = 0  # number of parabolas in the envelope
        for q in range(w):
            gq = np.int64(g[y, q])
            if gq > rc:
                continue
            if gq == 0 and 0 < q < w - 1 and g[y, q - 1] == 0 and g[y, q + 1] == 0:
                # inside a run of lethal cells: the run's ends dominate outside it, and the
                # cells inside are lethal already
                continue
            kq = gq * gq + q * q
            if n == 0:
                v[0] = q
                hv[0] = gq
                key[0] = kq
                z[0] = -1e30
                z[1] = 1e30
                n = 1
                continue
            while True:
                s = (kq - key[n - 1]) / (2.0 * (q - v[n - 1]))
                if s <= z[n - 1]:  # z[0] is -inf, so this stops at the first parabola
                    n -= 1
                    continue
                v[n] = q
                hv[n] = gq
                key[n] = kq
                z[n] = s
                z[n + 1] = 1e30
                n += 1
                break
        for k in range(n):
            p = v[k]
            gp = hv[k]
            span = span_of[gp]
            lo = p - span
            zl = z[k]
            if zl > lo:
                lo = math.ceil(zl)
            lo = max(lo, 0)
            hi = p + span
            zh = z[k + 1]
            if zh < hi:
                hi = math.floor(zh)
            hi = min(hi, w - 1)
            g2 = gp * gp
            for x in range(lo, hi + 1):
                c = lut[(x - p) * (x - p) + g2]
                b = out[y, x]
                # max with the static cost; unknown (255) only yields to thr and above
                if c > b or (b == 255 and c >= thr):
                    out[y, x] = c


def _inflate_scipy(
    base: U8Array, lethal: npt.NDArray[np.bool_], lut: U8Array, rc: int, inflate_unknown: bool
) -> U8Array:
    from scipy.ndimage import distance_transform_edt

    out = base.copy()
    if not lethal.any():
        return out
    dist = np.asarray(distance_transform_edt(~lethal), dtype=np.float64)
    d2 = np.rint(dist * dist).astype(np.int64)
    near = d2 <= rc * rc
    c = np.zeros(base.shape, dtype=np.uint8)
    c[near] = lut[d2[near]]
    unknown = base == NO_INFORMATION
    if inflate_unknown:
        take_unknown = unknown & (c > 0)
    else:
        take_unknown = unknown & (c >= INSCRIBED_INFLATED_OBSTACLE)
    m = (~unknown & (c > base)) | take_unknown
    out[m] = c[m]
    return out


def _check_resolution(resolution: float) -> None:
    if not (math.isfinite(resolution) and resolution > 0):
        raise InputError(f"resolution must be positive, got {resolution!r}")


# ---------------------------------------------------------------------------------------------
# the costmap
# ---------------------------------------------------------------------------------------------
def build_costmap(
    occ: npt.ArrayLike,
    spec: GridSpec,
    params: CostmapParams | None = None,
    keepout: npt.ArrayLike | None = None,
    *,
    obstacles: npt.ArrayLike | None = None,
    backend: str = "auto",
) -> U8Array:
    """The nav2 costmap (uint8 [iy, ix]) of an occupancy map, inflated, with keep-out applied.

    Args:
        occ: [iy, ix] int8 ROS occupancy on ``spec`` (-1 unknown, 0..100).
        spec: the grid (its resolution turns radii into cells).
        params: radii, decay and the static-layer interpretation (default
            ``CostmapParams()``, nav2's defaults).
        keepout: optional mask on ``spec`` (bool, or int8 0..100 as a nav2 keep-out mask).
        obstacles: optional bool mask of extra lethal cells inflated like map obstacles (live
            obstacles such as predicted people, an obstacle layer over the static map).
        backend: distance transform: "auto", "scipy" or "numba" (identical results).
    """
    p = params if params is not None else CostmapParams()
    data = np.asarray(occ)
    if data.shape != spec.shape:
        raise InputError(f"occupancy shape {data.shape} does not match the spec {spec.shape}")
    prep = _prepare(spec, p, keepout, obstacles, backend)
    occ_u8 = np.ascontiguousarray(data, dtype=np.int8).view(np.uint8)
    base = np.empty(spec.shape, dtype=np.uint8)
    if p.trinary and p.lethal_threshold == 100 and not prep.inflate_keep:
        _static_trinary(occ_u8.reshape(-1), int(prep.slut[255]), base.reshape(-1))
        if prep.has_obs:
            _overlay_lethal(
                base.reshape(-1), np.ascontiguousarray(prep.obstacles).view(np.uint8).reshape(-1)
            )
    else:
        _static_pass(
            occ_u8,
            prep.slut,
            prep.obstacles,
            prep.has_obs,
            prep.keep,
            prep.keep_lut,
            prep.inflate_keep,
            base,
        )
    return _finish(base, prep, p.inflate_unknown)


@dataclass
class _Prepared:
    slut: U8Array
    obstacles: npt.NDArray[np.bool_]
    has_obs: bool
    keep: U8Array
    keep_lut: U8Array
    has_keep: bool
    inflate_keep: bool
    rc: int
    lut: U8Array
    use_numba: bool
    g: npt.NDArray[Any]
    cap: int
    keep_is_bool: bool


def _prepare(
    spec: GridSpec,
    p: CostmapParams,
    keepout: npt.ArrayLike | None,
    obstacles: npt.ArrayLike | None,
    backend: str,
) -> _Prepared:
    _check_resolution(spec.resolution)
    if backend not in ("auto", "scipy", "numba"):
        raise InputError(f"backend must be auto, scipy or numba, got {backend!r}")
    slut = static_lut(p.unknown, p.lethal_threshold, p.trinary)
    ob = np.zeros((1, 1), dtype=np.bool_)
    if obstacles is not None:
        oa = np.asarray(obstacles)
        if oa.shape != spec.shape:
            raise InputError(
                f"obstacles mask shape {oa.shape} does not match the spec {spec.shape}"
            )
        ob = np.asarray(oa, dtype=np.bool_)
    keep_u8, keep_lut = np.zeros((1, 1), dtype=np.uint8), np.zeros(256, dtype=np.uint8)
    if keepout is not None:
        ka = np.asarray(keepout)
        if ka.shape != spec.shape:
            raise InputError(f"keepout mask shape {ka.shape} does not match the spec {spec.shape}")
        keep_u8, keep_lut = _keepout_view(ka)
    rc = p.inflation_cells(spec.resolution)
    if rc > 30000:
        raise InputError(f"inflation radius of {rc} cells is beyond what a costmap can use")
    lut = cost_lut(spec.resolution, p.robot_radius, p.inflation_radius, p.cost_scaling_factor)
    size = spec.width * spec.height
    use_numba = (
        rc > 0
        and size > 0
        and (backend == "numba" or (backend == "auto" and size >= _AUTO_NUMBA_CELLS))
    )
    if use_numba:
        g = np.empty(spec.shape, dtype=np.uint8 if rc + 1 <= 255 else np.int16)
        cap = rc + 1
    else:
        g = np.zeros((1, 1), dtype=np.uint8)
        cap = 0
    return _Prepared(
        slut,
        ob,
        obstacles is not None,
        keep_u8,
        keep_lut,
        keepout is not None,
        keepout is not None and p.inflate_keepout,
        rc,
        lut,
        use_numba,
        g,
        cap,
        keepout is not None and np.asarray(keepout).dtype == np.bool_,
    )


def _finish(base: U8Array, prep: _Prepared, inflate_unknown: bool) -> U8Array:
    """Inflation (the column pass started in the static pass) and the keep-out filter."""
    if prep.rc == 0 or base.size == 0:
        cost = base
    elif prep.use_numba:
        cost = base
        _vertical_distance(cost, prep.cap, prep.g)
        _inflate_rows(cost, prep.g, prep.lut, prep.rc, inflate_unknown)
    else:
        cost = _inflate_scipy(base, base == LETHAL_OBSTACLE, prep.lut, prep.rc, inflate_unknown)
    if prep.has_keep and not prep.inflate_keep:
        keep = np.ascontiguousarray(prep.keep).reshape(-1)
        if prep.keep_is_bool:
            _overlay_lethal(cost.reshape(-1), keep)  # 254 beats every cost and unknown
        else:
            _apply_keepout(cost.reshape(-1), keep, prep.keep_lut)
    return cost


def costmap_window(
    occ: npt.ArrayLike,
    spec: GridSpec,
    window: Window,
    out: U8Array,
    params: CostmapParams | None = None,
    keepout: npt.ArrayLike | None = None,
    *,
    obstacles: npt.ArrayLike | None = None,
) -> Window:
    """Recompute ``out`` (a full costmap of ``occ``) after cells in ``window`` changed.

    Costs can change up to the inflation radius around the window, so the window grown by it is
    rewritten, from a sub-grid grown by twice that radius. Returns the rewritten window; the
    result equals :func:`build_costmap` on the whole grid with the same ``params``.
    """
    if window.empty:
        return window
    p = params if params is not None else CostmapParams()
    data = np.asarray(occ)
    rc = p.inflation_cells(spec.resolution)
    write = window.grow(rc, spec.full_window())
    read = write.grow(rc, spec.full_window())
    sub_spec = GridSpec(spec.resolution, read.width, read.height)
    sub_keep = None if keepout is None else np.asarray(keepout)[read.slices]
    sub_obs = None if obstacles is None else np.asarray(obstacles)[read.slices]
    sub = build_costmap(
        data[read.slices],
        sub_spec,
        p,
        sub_keep,
        obstacles=sub_obs,
        backend="scipy" if read.width * read.height < _AUTO_NUMBA_CELLS else "numba",
    )
    oy, ox = write.iy0 - read.iy0, write.ix0 - read.ix0
    out[write.slices] = sub[oy : oy + write.height, ox : ox + write.width]
    return write


def costmap_to_occupancy_grid(cost: npt.ArrayLike) -> I8Array:
    """nav2's costmap publisher scaling to OccupancyGrid int8.

    0 -> 0, 253 -> 99, 254 -> 100, 255 -> -1, 1..252 -> 1 + 97 * (c - 1) // 251 (1..98).
    """
    lut = np.zeros(256, dtype=np.int8)
    c = np.arange(1, 253)
    lut[1:253] = (1 + (97 * (c - 1)) // 251).astype(np.int8)
    lut[253] = 99
    lut[254] = 100
    lut[255] = -1
    return lut[np.asarray(cost, dtype=np.uint8)]


# ---------------------------------------------------------------------------------------------
# keep-out filter mask export
# ---------------------------------------------------------------------------------------------
def keepout_mask_int8(keepout: npt.ArrayLike) -> I8Array:
    """A nav2 keep-out filter mask: keep-out cells 100, the rest 0 (bool or int8 input)."""
    k = np.asarray(keepout)
    if k.dtype == np.bool_:
        return np.where(k, np.int8(100), np.int8(0)).astype(np.int8)
    return np.clip(k.astype(np.int16), 0, 100).astype(np.int8)


def filter_info_yaml(
    mask_yaml_name: str,
    frame_id: str = "map",
    mask_topic: str = "/keepout_filter_mask",
    info_topic: str = "/costmap_filter_info",
) -> str:
    """nav2 params for the filter mask server and CostmapFilterInfo server (type 0 keep-out)."""
    return (
        "# nav2 keep-out filter: launch nav2_map_server's map_server (filter_mask_server) and\n"
        "# costmap_filter_info_server with these parameters, and add a KeepoutFilter whose\n"
        f"# filter_info_topic is {info_topic} to the costmap's filters.\n"
        "costmap_filter_info_server:\n"
        "  ros__parameters:\n"
        "    use_sim_time: false\n"
        "    type: 0\n"
        f'    filter_info_topic: "{info_topic}"\n'
        f'    mask_topic: "{mask_topic}"\n'
        "    base: 0.0\n"
        "    multiplier: 1.0\n"
        "filter_mask_server:\n"
        "  ros__parameters:\n"
        "    use_sim_time: false\n"
        f'    frame_id: "{frame_id}"\n'
        f'    topic_name: "{mask_topic}"\n'
        f'    yaml_filename: "{mask_yaml_name}"\n'
    )


def write_keepout_mask(
    path: str | Path,
    keepout: npt.ArrayLike,
    spec: GridSpec,
    info_path: str | Path | None = None,
) -> tuple[Path, Path]:
    """Write a keep-out mask as map YAML + PGM (trinary) and the filter-info params YAML.

    Args:
        path: the mask's YAML path (``keepout.yaml``; the PGM takes its stem).
        keepout: [iy, ix] bool or int8 mask on ``spec``.
        spec: the grid.
        info_path: where the params go (default ``keepout_filter_info.yaml`` beside the mask).

    Returns:
        (mask yaml path, filter info yaml path).
    """
    from augmap.grid.mapio import write_map

    p = Path(path)
    mask = keepout_mask_int8(keepout)
    if mask.shape != spec.shape:
        raise InputError(f"keepout mask shape {mask.shape} does not match the spec {spec.shape}")
    yaml_path = write_map(p, mask, spec, mode="trinary")
    info = Path(info_path) if info_path is not None else p.parent / "keepout_filter_info.yaml"
    info.parent.mkdir(parents=True, exist_ok=True)
    info.write_text(filter_info_yaml(yaml_path.name, spec.frame_id))
    return yaml_path, info


# ---------------------------------------------------------------------------------------------
# merge + costmap (whole-grid recomputation)
# ---------------------------------------------------------------------------------------------
def merge_costmap(
    spec: GridSpec,
    out: I8Array,
    prov: U8Array,
    layers: Layers,
    policy: str | Policy = "default",
    thresholds: MergeThresholds | None = None,
    params: CostmapParams | None = None,
    keepout: npt.ArrayLike | None = None,
    *,
    obstacles: npt.ArrayLike | None = None,
    backend: str = "auto",
) -> U8Array:
    """Whole-grid merge of ``layers`` into ``out``/``prov``
    (:func:`augmap.merge.policy.merge_into`) and the costmap of the result
    (:func:`build_costmap` with ``params``): what a session recomputes from scratch."""
    from augmap.merge.policy import merge_into

    merge_into(out, prov, None, layers, policy, thresholds)
    return build_costmap(out, spec, params, keepout, obstacles=obstacles, backend=backend)
