"""Log-odds occupancy layer on a GridSpec, updated from beams, exported to ROS values.

Log-odds l = log(p / (1 - p)); 0 means never observed (p = 0.5, unknown). Values are float32 and
clamped, so a cell can always change its mind after enough contrary evidence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from augmap.grid.raytrace import update_beams
from augmap.grid.spec import GridSpec, embed
from augmap.typing import F32Array, I8Array

UNKNOWN = -1
FREE = 0
OCCUPIED = 100


def logit(p: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Log-odds log(p / (1 - p)) of probabilities, clipped to [1e-6, 1 - 1e-6] first."""
    q = np.clip(np.asarray(p, dtype=np.float64), 1e-6, 1 - 1e-6)
    return np.asarray(np.log(q / (1.0 - q)), dtype=np.float64)


@dataclass(frozen=True, slots=True)
class LogOddsParams:
    """Sensor model of a log-odds layer (probabilities, as in Cartographer/GMapping configs)."""

    p_hit: float = 0.7
    p_miss: float = 0.4
    p_min: float = 0.12
    p_max: float = 0.97
    occupied_thresh: float = 0.65
    free_thresh: float = 0.25

    @property
    def l_occ(self) -> float:
        """Log-odds added by a hit (``logit(p_hit)``)."""
        return float(logit(self.p_hit))

    @property
    def l_free(self) -> float:
        """Log-odds added by a miss (``logit(p_miss)``, negative)."""
        return float(logit(self.p_miss))

    @property
    def l_min(self) -> float:
        """Lower clamp of a cell's log-odds (``logit(p_min)``)."""
        return float(logit(self.p_min))

    @property
    def l_max(self) -> float:
        """Upper clamp of a cell's log-odds (``logit(p_max)``)."""
        return float(logit(self.p_max))


class OccupancyLayer:
    """A log-odds grid (``[iy, ix]``, float32) with beam updates and ROS conversions."""

    def __init__(
        self, spec: GridSpec, params: LogOddsParams | None = None, logodds: F32Array | None = None
    ) -> None:
        self.spec = spec
        self.params = params or LogOddsParams()
        if logodds is None:
            self.logodds: F32Array = np.zeros(spec.shape, dtype=np.float32)
        else:
            if logodds.shape != spec.shape:
                raise ValueError(f"logodds shape {logodds.shape} != spec shape {spec.shape}")
            self.logodds = np.ascontiguousarray(logodds, dtype=np.float32)

    # -- updates -------------------------------------------------------------------------------
    def update_beams(
        self,
        origins: npt.ArrayLike,
        endpoints: npt.ArrayLike,
        hits: npt.ArrayLike | None = None,
    ) -> int:
        """Insert beams given in map-frame metres.

        Args:
            origins: (2,) sensor position or (N, 2), one per beam.
            endpoints: (N, 2) beam ends.
            hits: (N,) bool; False for max-range / no-return beams, which clear but do not mark.
        Returns:
            Number of cell updates.
        """
        ends = np.asarray(endpoints, dtype=np.float64).reshape(-1, 2)
        org = np.asarray(origins, dtype=np.float64).reshape(-1, 2)
        h = np.ones(len(ends), dtype=np.bool_) if hits is None else np.asarray(hits, dtype=np.bool_)
        ok = np.isfinite(ends).all(axis=1)
        if org.shape[0] == ends.shape[0]:
            ok &= np.isfinite(org).all(axis=1)
            org = org[ok]
        ends, h = ends[ok], h[ok]
        if len(ends) == 0:
            return 0
        p = self.params
        return int(
            update_beams(
                self.logodds,
                np.ascontiguousarray(self.spec.world_to_grid(org)),
                np.ascontiguousarray(self.spec.world_to_grid(ends)),
                np.ascontiguousarray(h),
                p.l_free,
                p.l_occ,
                p.l_min,
                p.l_max,
            )
        )

    def update_scan(
        self,
        sensor_xy: tuple[float, float],
        sensor_yaw: float,
        ranges: npt.ArrayLike,
        angles: npt.ArrayLike,
        range_max: float,
        range_min: float = 0.0,
    ) -> int:
        """Insert a planar scan taken at (x, y, yaw): invalid ranges dropped, max range clears."""
        r = np.asarray(ranges, dtype=np.float64)
        a = np.asarray(angles, dtype=np.float64) + sensor_yaw
        finite = np.isfinite(r)
        valid = finite & (r > range_min)
        rr = np.where(valid, np.minimum(r, range_max), 0.0)
        hits = valid & (r < range_max)
        pts = np.stack([sensor_xy[0] + rr * np.cos(a), sensor_xy[1] + rr * np.sin(a)], axis=1)
        # inf ranges (no return) clear up to range_max as ROS does for +inf.
        posinf = np.isposinf(r)
        if posinf.any():
            pts[posinf, 0] = sensor_xy[0] + range_max * np.cos(a[posinf])
            pts[posinf, 1] = sensor_xy[1] + range_max * np.sin(a[posinf])
            valid |= posinf
        return self.update_beams(np.asarray(sensor_xy), pts[valid], hits[valid])

    def grow_to(self, spec: GridSpec, offset: tuple[int, int]) -> None:
        """Re-home the layer on a larger spec (from :meth:`GridSpec.grow`)."""
        self.logodds = embed(self.logodds, offset, spec.shape, 0.0)
        self.spec = spec

    # -- conversions ---------------------------------------------------------------------------
    def probability(self) -> npt.NDArray[np.float32]:
        """Occupancy probability per cell, float32 [iy, ix] (0.5 where never observed)."""
        return logodds_to_probability(self.logodds)

    def to_int8(self) -> I8Array:
        """ROS int8 values (see :func:`logodds_to_int8`)."""
        return logodds_to_int8(self.logodds)

    def to_trinary(self) -> I8Array:
        """Trinary ROS values (-1 / 0 / 100) under the layer's thresholds."""
        return logodds_to_trinary(
            self.logodds, self.params.occupied_thresh, self.params.free_thresh
        )

    @staticmethod
    def from_int8(
        spec: GridSpec, data: I8Array, params: LogOddsParams | None = None
    ) -> OccupancyLayer:
        """A layer on ``spec`` whose log-odds reproduce the int8 values ``data``."""
        return OccupancyLayer(spec, params, int8_to_logodds(data))


def logodds_to_probability(l: F32Array) -> npt.NDArray[np.float32]:
    """Occupancy probabilities 1 / (1 + exp(-l)) of log-odds, float32."""
    return (1.0 / (1.0 + np.exp(-l.astype(np.float32)))).astype(np.float32)


def logodds_to_int8(l: F32Array) -> I8Array:
    """ROS int8: -1 never observed (log-odds exactly 0), else rint(p * 100) in 0..100."""
    p = logodds_to_probability(l)
    out: I8Array = np.rint(p * 100.0).astype(np.int8)
    out[l == 0.0] = UNKNOWN
    return out


def logodds_to_trinary(
    l: F32Array, occupied_thresh: float = 0.65, free_thresh: float = 0.25
) -> I8Array:
    """-1 / 0 / 100 by probability thresholds (p > occupied -> 100, p < free -> 0)."""
    p = logodds_to_probability(l)
    out = np.full(l.shape, UNKNOWN, dtype=np.int8)
    out[p > occupied_thresh] = OCCUPIED
    out[p < free_thresh] = FREE
    out[l == 0.0] = UNKNOWN
    return out


def int8_to_logodds(data: I8Array, p_min: float = 0.01, p_max: float = 0.99) -> F32Array:
    """Inverse of :func:`logodds_to_int8` (0 and 100 map to the clamp bounds, -1 to 0)."""
    d = np.asarray(data).astype(np.float64)
    p = np.clip(d / 100.0, p_min, p_max)
    out = logit(p).astype(np.float32)
    out[(d < 0) | (d > 100)] = 0.0
    # 50 is exactly unknown in probability; keep it observed-but-unknown with a tiny offset.
    out[d == 50] = np.float32(1e-6)
    return out


def int8_to_trinary(
    data: I8Array, occupied_thresh: float = 0.65, free_thresh: float = 0.25
) -> I8Array:
    """Classify ROS int8 values with nav2's saver rule (<= free -> 0, >= occupied -> 100)."""
    d = np.asarray(data)
    out = np.full(d.shape, UNKNOWN, dtype=np.int8)
    valid = (d >= 0) & (d <= 100)
    out[valid & (d <= math.floor(free_thresh * 100 + 0.5))] = FREE
    out[valid & (d >= math.floor(occupied_thresh * 100 + 0.5))] = OCCUPIED
    return out
