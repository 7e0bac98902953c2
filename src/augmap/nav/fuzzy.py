"""Fuzzy reactive obstacle avoidance: obstacle distance and angle -> wheel-speed changes.

The controller of the patrol-robot paper (Chiang & Huang 2026): the frontal 180 degrees is split
into three zones, right [0, 60), centre [60, 120) and left [120, 180] degrees (0 = the robot's
right, 90 = straight ahead, 180 = its left; :func:`bearing_to_angle` converts a REP 103 bearing).
Inputs are the nearest obstacle's distance D (Near / Medium / Far) and angle theta
(Right / Center / Left); outputs are the changes of the left and right wheel speeds dV_L, dV_R,
each Decrease / Maintain / Increase, applied as ``V_L += dV_L`` and ``V_R += dV_R``.

Inference is Mamdani: a rule fires with the minimum of its antecedent memberships, clips its
consequent set, the clipped sets are combined by maximum, and the result is defuzzified by its
centre of gravity (the exact piecewise-linear centroid scikit-fuzzy uses, on the same sampled
output universe, so the two agree to rounding). ``defuzzification="weighted_average"`` uses the
paper's form ``dV = sum(mu_i V_i) / sum(mu_i)`` over the firing strengths and set centres.

One decision must cost <= 50 us: :class:`FuzzyController` evaluates the rule base once on a
dense (distance, angle) grid and answers with a bilinear look-up compiled by numba (about 1 us,
within 0.5% of full scale of the exact inference);
:meth:`FuzzyController.evaluate` is the exact inference, vectorised over many inputs.

The rule table (readable, editable: :data:`DEFAULT_RULES`)::

    distance  angle    dV_L      dV_R       meaning
    near      left     increase  decrease   turn hard right, away from the left obstacle
    near      center   decrease  increase   obstacle dead ahead: slow and turn left
    near      right    decrease  increase   turn hard left
    medium    left     maintain  decrease   ease right
    medium    center   decrease  maintain   slow and bear left
    medium    right    decrease  maintain   ease left
    far       *        maintain  maintain   keep going
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt
from numba import njit

from augmap.errors import InputError
from augmap.typing import FloatArray

DISTANCE_SETS = ("near", "medium", "far")
ANGLE_SETS = ("right", "center", "left")
OUTPUT_SETS = ("decrease", "maintain", "increase")
ZONES = (("right", 0.0, 60.0), ("center", 60.0, 120.0), ("left", 120.0, 180.0))

Rule = tuple[str, str]  # (left wheel set, right wheel set)
RuleTable = Mapping[tuple[str, str], Rule]  # (distance set, angle set) -> outputs

DEFAULT_RULES: dict[tuple[str, str], Rule] = {
    ("near", "left"): ("increase", "decrease"),
    ("near", "center"): ("decrease", "increase"),
    ("near", "right"): ("decrease", "increase"),
    ("medium", "left"): ("maintain", "decrease"),
    ("medium", "center"): ("decrease", "maintain"),
    ("medium", "right"): ("decrease", "maintain"),
    ("far", "left"): ("maintain", "maintain"),
    ("far", "center"): ("maintain", "maintain"),
    ("far", "right"): ("maintain", "maintain"),
}


def trapmf(x: npt.ArrayLike, a: float, b: float, c: float, d: float) -> FloatArray:
    """Trapezoid membership (a <= b <= c <= d); a == b or c == d give vertical shoulders."""
    v = np.asarray(x, dtype=np.float64)
    out = np.zeros_like(v)
    out[(v >= b) & (v <= c)] = 1.0
    if b > a:
        m = (v > a) & (v < b)
        out[m] = (v[m] - a) / (b - a)
    if d > c:
        m = (v > c) & (v < d)
        out[m] = (d - v[m]) / (d - c)
    return out


@dataclass(frozen=True)
class FuzzyConfig:
    """Membership functions (trapezoids ``(a, b, c, d)``), universes and the rule table.

    Distances are metres, angles degrees in [0, 180] (0 right, 90 ahead, 180 left), outputs a
    fraction in [-1, 1] of ``max_delta`` (m/s per decision).
    """

    max_range: float = 3.0
    distance_sets: Mapping[str, tuple[float, float, float, float]] = field(
        default_factory=lambda: {
            "near": (0.0, 0.0, 0.35, 0.8),
            "medium": (0.35, 0.8, 1.2, 1.8),
            "far": (1.2, 1.8, 3.0, 3.0),
        }
    )
    angle_sets: Mapping[str, tuple[float, float, float, float]] = field(
        default_factory=lambda: {
            "right": (0.0, 0.0, 45.0, 75.0),
            "center": (45.0, 75.0, 105.0, 135.0),
            "left": (105.0, 135.0, 180.0, 180.0),
        }
    )
    output_sets: Mapping[str, tuple[float, float, float, float]] = field(
        default_factory=lambda: {
            "decrease": (-1.0, -1.0, -1.0, 0.0),
            "maintain": (-0.5, 0.0, 0.0, 0.5),
            "increase": (0.0, 1.0, 1.0, 1.0),
        }
    )
    rules: RuleTable = field(default_factory=lambda: dict(DEFAULT_RULES))
    max_delta: float = 0.1
    output_samples: int = 201
    defuzzification: Literal["centroid", "weighted_average"] = "centroid"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_range) and self.max_range > 0):
            raise InputError(f"max_range must be > 0 m, got {self.max_range!r}")
        for name, sets, want in (
            ("distance_sets", self.distance_sets, DISTANCE_SETS),
            ("angle_sets", self.angle_sets, ANGLE_SETS),
            ("output_sets", self.output_sets, OUTPUT_SETS),
        ):
            if set(sets) != set(want):
                raise InputError(f"{name} must define exactly {list(want)}, got {sorted(sets)}")
            for label, p in sets.items():
                if len(p) != 4 or not all(p[i] <= p[i + 1] for i in range(3)):
                    raise InputError(
                        f"{name}[{label!r}] must be a trapezoid a <= b <= c <= d, got {p!r}"
                    )
        for key, out in self.rules.items():
            if len(key) != 2 or key[0] not in DISTANCE_SETS or key[1] not in ANGLE_SETS:
                raise InputError(f"rule antecedent {key!r} must be (distance set, angle set)")
            if len(out) != 2 or out[0] not in OUTPUT_SETS or out[1] not in OUTPUT_SETS:
                raise InputError(
                    f"rule {key!r} -> {out!r}: outputs must be two of {list(OUTPUT_SETS)}"
                )
        if self.defuzzification not in ("centroid", "weighted_average"):
            raise InputError(
                f"defuzzification must be 'centroid' or 'weighted_average', got "
                f"{self.defuzzification!r}"
            )
        if self.output_samples < 3:
            raise InputError(f"output_samples must be >= 3, got {self.output_samples!r}")

    def output_universe(self) -> FloatArray:
        """The samples of the steering output's universe, -1..1."""
        return np.linspace(-1.0, 1.0, self.output_samples)

    def set_centre(self, label: str) -> float:
        """Centre of gravity of one output set (the V_i of the weighted-average form)."""
        u = np.linspace(-1.0, 1.0, 2001)
        return float(centroid(u, trapmf(u, *self.output_sets[label])[None, :])[0])


def centroid(x: FloatArray, mu: FloatArray) -> FloatArray:
    """Exact centroid of piecewise-linear memberships ``mu`` (N, M) sampled at ``x`` (M,).

    Each interval is a trapezoid of area (x2 - x1)(y1 + y2) / 2 with its centroid at
    x1 + (x2 - x1)(y1 + 2 y2) / (3 (y1 + y2)); an all-zero membership gives 0.
    """
    x1, x2 = x[:-1], x[1:]
    y1, y2 = mu[:, :-1], mu[:, 1:]
    area = 0.5 * (x2 - x1) * (y1 + y2)
    s = y1 + y2
    with np.errstate(invalid="ignore", divide="ignore"):
        mom = np.where(s > 0, x1 + (x2 - x1) * (y1 + 2.0 * y2) / (3.0 * s), 0.0)
    total = area.sum(axis=1)
    return np.where(total > 0, (mom * area).sum(axis=1) / np.maximum(total, 1e-300), 0.0)


@njit(cache=True)
def _clipped_centroids(
    strength: FloatArray, mf: FloatArray, x: FloatArray, out: FloatArray
) -> None:
    """Mamdani aggregation (max of consequents clipped at their strengths) and its exact
    piecewise-linear centroid, per input and wheel: ``strength`` (N, 2, S), ``mf`` (S, M)."""
    n = strength.shape[0]
    ns = mf.shape[0]
    m = x.shape[0]
    for i in range(n):
        for w in range(2):
            mom = 0.0
            area = 0.0
            prev = 0.0
            for j in range(m):
                mu = 0.0
                for k in range(ns):
                    v = min(strength[i, w, k], mf[k, j])
                    mu = max(mu, v)
                if j > 0:
                    s = prev + mu
                    if s > 0.0:
                        dx = x[j] - x[j - 1]
                        a = 0.5 * dx * s
                        mom += a * (x[j - 1] + dx * (prev + 2.0 * mu) / (3.0 * s))
                        area += a
                prev = mu
            out[i, w] = mom / area if area > 0.0 else 0.0


def zone_of(angle_deg: float) -> str:
    """The crisp zone of an angle: 'right' [0, 60), 'center' [60, 120), 'left' [120, 180]."""
    if not 0.0 <= angle_deg <= 180.0:
        raise InputError(f"angle must be in [0, 180] degrees, got {angle_deg!r}")
    for name, lo, hi in ZONES:
        if lo <= angle_deg < hi:
            return name
    return "left"


def bearing_to_angle(bearing_rad: npt.ArrayLike) -> FloatArray:
    """REP 103 bearing (rad, 0 ahead, + to the left) -> the controller's angle (deg, 0 right)."""
    return np.degrees(np.asarray(bearing_rad, dtype=np.float64)) + 90.0


def nearest_obstacle(
    ranges: npt.ArrayLike, bearings: npt.ArrayLike, max_range: float = math.inf
) -> tuple[float, float]:
    """Nearest valid return in the frontal 180 degrees: (distance m, angle deg) or (inf, 90).

    ``ranges`` and ``bearings`` (rad, REP 103) come from a laser scan or from the camera's 3D
    points (distance to the optical centre, as the paper uses); non-finite ranges are ignored.
    """
    r = np.asarray(ranges, dtype=np.float64).ravel()
    b = np.asarray(bearings, dtype=np.float64).ravel()
    if r.shape != b.shape:
        raise InputError(f"ranges ({r.shape[0]}) and bearings ({b.shape[0]}) differ in length")
    ok = np.isfinite(r) & (r > 0) & (r <= max_range) & (np.abs(b) <= math.pi / 2 + 1e-12)
    if not ok.any():
        return math.inf, 90.0
    i = int(np.argmin(np.where(ok, r, np.inf)))
    return float(r[i]), float(np.clip(bearing_to_angle(b[i]), 0.0, 180.0))


@njit(cache=True)
def _bilinear(
    table: FloatArray, d0: float, dd: float, a0: float, da: float, d: float, a: float
) -> tuple[float, float]:
    nd = table.shape[0]
    na = table.shape[1]
    fd = (d - d0) / dd
    fa = (a - a0) / da
    fd = min(max(fd, 0.0), nd - 1.0)
    fa = min(max(fa, 0.0), na - 1.0)
    i = min(int(fd), nd - 2)
    j = min(int(fa), na - 2)
    u = fd - i
    v = fa - j
    w00 = (1 - u) * (1 - v)
    w01 = (1 - u) * v
    w10 = u * (1 - v)
    w11 = u * v
    left = (
        w00 * table[i, j, 0]
        + w01 * table[i, j + 1, 0]
        + w10 * table[i + 1, j, 0]
        + w11 * table[i + 1, j + 1, 0]
    )
    right = (
        w00 * table[i, j, 1]
        + w01 * table[i, j + 1, 1]
        + w10 * table[i + 1, j, 1]
        + w11 * table[i + 1, j + 1, 1]
    )
    return left, right


class FuzzyController:
    """The fuzzy avoidance controller with a precomputed decision surface.

    Example::

        fc = FuzzyController()
        d, theta = nearest_obstacle(scan.ranges, scan.bearings)
        v_left, v_right = fc.step(v_left, v_right, d, theta)
    """

    def __init__(
        self,
        config: FuzzyConfig | None = None,
        distance_samples: int = 301,
        angle_samples: int = 361,
    ) -> None:
        self.config = config if config is not None else FuzzyConfig()
        cfg = self.config
        self._u = cfg.output_universe()
        self._out_mf = np.stack([trapmf(self._u, *cfg.output_sets[k]) for k in OUTPUT_SETS])
        self._centres = np.array([cfg.set_centre(k) for k in OUTPUT_SETS])
        self._rules = [
            (
                DISTANCE_SETS.index(dk),
                ANGLE_SETS.index(ak),
                OUTPUT_SETS.index(lo),
                OUTPUT_SETS.index(ro),
            )
            for (dk, ak), (lo, ro) in cfg.rules.items()
        ]
        self._d = np.linspace(0.0, cfg.max_range, distance_samples)
        self._a = np.linspace(0.0, 180.0, angle_samples)
        dd, aa = np.meshgrid(self._d, self._a, indexing="ij")
        out = self.evaluate(dd.ravel(), aa.ravel())
        self._table = np.ascontiguousarray(out.reshape(distance_samples, angle_samples, 2))
        self._dd = float(self._d[1] - self._d[0])
        self._da = float(self._a[1] - self._a[0])

    def memberships(
        self, distance: npt.ArrayLike, angle_deg: npt.ArrayLike
    ) -> tuple[FloatArray, FloatArray]:
        """Fuzzified inputs: (N, 3) distance memberships and (N, 3) angle memberships."""
        cfg = self.config
        d = np.clip(np.asarray(distance, dtype=np.float64).ravel(), 0.0, cfg.max_range)
        a = np.clip(np.asarray(angle_deg, dtype=np.float64).ravel(), 0.0, 180.0)
        md = np.stack([trapmf(d, *cfg.distance_sets[k]) for k in DISTANCE_SETS], axis=1)
        ma = np.stack([trapmf(a, *cfg.angle_sets[k]) for k in ANGLE_SETS], axis=1)
        return md, ma

    def evaluate(self, distance: npt.ArrayLike, angle_deg: npt.ArrayLike) -> FloatArray:
        """Exact Mamdani inference for N inputs -> (N, 2) [dV_L, dV_R] as fractions in [-1, 1].

        Distances beyond ``max_range`` (and inf: nothing seen) count as ``max_range``.
        """
        md, ma = self.memberships(distance, angle_deg)
        n = md.shape[0]
        strength = np.zeros((n, 2, 3))  # per output wheel, per output set: max over rules
        for di, ai, lo, ro in self._rules:
            w = np.minimum(md[:, di], ma[:, ai])
            strength[:, 0, lo] = np.maximum(strength[:, 0, lo], w)
            strength[:, 1, ro] = np.maximum(strength[:, 1, ro], w)
        out = np.empty((n, 2))
        if self.config.defuzzification == "weighted_average":
            total = strength.sum(axis=2)
            num = (strength * self._centres).sum(axis=2)
            return np.where(total > 0, num / np.maximum(total, 1e-300), 0.0)
        _clipped_centroids(strength, self._out_mf, self._u, out)
        return out

    def decide(self, distance: float, angle_deg: float) -> tuple[float, float]:
        """One decision from the precomputed surface: (dV_L, dV_R) in m/s (x ``max_delta``)."""
        d = distance if distance < self.config.max_range else self.config.max_range
        left, right = _bilinear(
            self._table, 0.0, self._dd, 0.0, self._da, float(d), float(angle_deg)
        )
        return left * self.config.max_delta, right * self.config.max_delta

    def step(
        self,
        v_left: float,
        v_right: float,
        distance: float,
        angle_deg: float,
        v_max: float = math.inf,
    ) -> tuple[float, float]:
        """Apply one decision: V_L + dV_L, V_R + dV_R, clamped to [-v_max, v_max] (m/s)."""
        dl, dr = self.decide(distance, angle_deg)
        return (min(max(v_left + dl, -v_max), v_max), min(max(v_right + dr, -v_max), v_max))

    def rule_table(self) -> list[dict[str, str]]:
        """The rules as rows (distance, angle, left, right), e.g. for a report."""
        return [
            {"distance": d, "angle": a, "left": lo, "right": ro}
            for (d, a), (lo, ro) in self.config.rules.items()
        ]
