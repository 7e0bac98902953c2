"""Per-cell merge of the map layers into the augmented map, with provenance.

Inputs, all on one :class:`GridSpec` (``[iy, ix]``):

- ``robot``, ``hmd``, ``objects``, ``dynamic``: ROS int8 (-1 unknown, 0..100 occupancy);
  a sensor cell is *occupied* at or above ``MergeThresholds.occupied`` (65), *free* at or below
  ``MergeThresholds.free`` (25) and unknown otherwise (as map_server's thresholds);
- ``edits``: the human decision codes of :mod:`augmap.edits.log` (0 none, 1 free,
  2 occupied, 3 unknown).

Output: the augmented map (ROS int8) and ``provenance`` (uint8 :class:`Source`: which layer
decided the cell). The policies (:class:`Policy`), each a pure function of the inputs:

``default``
    a human edit wins; otherwise occupied if any sensor layer says occupied (the HMD adds what
    the LiDAR cannot see: glass, table tops), free if none says occupied and one says free, else
    unknown. Output is trinary (-1/0/100). Provenance of an occupied cell: the first of robot,
    hmd, objects, dynamic that says occupied; of a free cell the first of robot, hmd, objects.
``human>hmd>robot``
    a human edit wins; then a dynamic obstacle; then the first *known* (occupied or free) of
    objects, hmd, robot: the headset's fresh free space may erase a stale robot obstacle.
    Trinary output.
``human>robot``
    a human edit wins, else the robot's classification (HMD, objects, dynamic ignored). Trinary.
``max``
    a human edit wins, else the largest raw value of the sensor layers, unknown (-1) lowest, as
    multi-robot map merging (m-explore) combines grids; graded values are kept.
``robot_only``
    the robot layer unchanged (a baseline for comparisons).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum, StrEnum
from typing import Any

import numpy as np
import numpy.typing as npt
from numba import njit

from augmap.errors import InputError
from augmap.grid.render import FREE_RGB, UNKNOWN_RGB, LegendItem
from augmap.grid.spec import Window
from augmap.typing import I8Array, U8Array


class Source(IntEnum):
    """Which layer decided a cell of the augmented map."""

    NONE = 0
    ROBOT = 1
    HMD = 2
    HUMAN = 3
    OBJECTS = 4
    DYNAMIC = 5


class Policy(StrEnum):
    """How layers combine into the augmented map (the policies of the module docstring)."""

    DEFAULT = "default"
    HUMAN_HMD_ROBOT = "human>hmd>robot"
    HUMAN_ROBOT = "human>robot"
    MAX = "max"
    ROBOT_ONLY = "robot_only"

    @staticmethod
    def parse(name: str | Policy) -> Policy:
        """A policy from its name; InputError listing the names for an unknown one."""
        if isinstance(name, Policy):
            return name
        try:
            return Policy(name)
        except ValueError:
            names = ", ".join(p.value for p in Policy)
            raise InputError(f"unknown merge policy {name!r} (expected one of {names})") from None


_POLICY_CODE = {
    Policy.DEFAULT: 0,
    Policy.HUMAN_HMD_ROBOT: 1,
    Policy.HUMAN_ROBOT: 2,
    Policy.MAX: 3,
    Policy.ROBOT_ONLY: 4,
}


@dataclass(frozen=True, slots=True)
class MergeThresholds:
    """Sensor classification: occupied at >= ``occupied``, free at <= ``free`` (0..100)."""

    occupied: int = 65
    free: int = 25

    def __post_init__(self) -> None:
        if not 0 <= self.free < self.occupied <= 100:
            raise InputError(
                f"merge thresholds must satisfy 0 <= free ({self.free}) < occupied "
                f"({self.occupied}) <= 100"
            )


@dataclass(frozen=True, slots=True)
class Layers:
    """The merge's inputs: whole ``[iy, ix]`` layers on one spec, each optional.

    A missing layer (None) is all unknown (for ``edits``: no decisions).

    Attributes:
        robot: int8 ROS occupancy of the robot's SLAM map.
        hmd: int8 ROS occupancy of the headset's virtual-LiDAR layer.
        edits: uint8 human decision codes of :mod:`augmap.edits.log` (0 none, 1 free,
            2 occupied, 3 unknown).
        objects: int8 object footprints (100 occupy, 0 free, -1 elsewhere).
        dynamic: int8 live obstacles (100, else -1).
    """

    robot: I8Array | None = None
    hmd: I8Array | None = None
    edits: U8Array | None = None
    objects: I8Array | None = None
    dynamic: I8Array | None = None

    def items(self) -> list[tuple[str, npt.NDArray[Any]]]:
        """(name, array) of the layers that are present, in field order."""
        return [
            (name, a)
            for name, a in (
                ("robot", self.robot),
                ("hmd", self.hmd),
                ("edits", self.edits),
                ("objects", self.objects),
                ("dynamic", self.dynamic),
            )
            if a is not None
        ]

    @property
    def shape(self) -> tuple[int, int] | None:
        """The shape of the first present layer (None when there is none)."""
        items = self.items()
        return (int(items[0][1].shape[0]), int(items[0][1].shape[1])) if items else None

    def check(self, shape: tuple[int, int]) -> None:
        """InputError naming the first layer whose shape is not ``shape``."""
        for name, a in self.items():
            if a.shape != shape:
                raise InputError(f"layer '{name}' has shape {a.shape}, expected {shape}")


@njit(cache=True, inline="always")
def _cls(v: int, occ_t: int, free_t: int) -> int:
    """1 occupied, 0 free, -1 unknown."""
    if v < 0 or v > 100:
        return -1
    if v >= occ_t:
        return 1
    if v <= free_t:
        return 0
    return -1


@njit(cache=True)
def _merge(
    robot: npt.NDArray[np.int8],
    hmd: npt.NDArray[np.int8],
    edits: npt.NDArray[np.uint8],
    objects: npt.NDArray[np.int8],
    dynamic: npt.NDArray[np.int8],
    has_r: bool,
    has_h: bool,
    has_e: bool,
    has_o: bool,
    has_d: bool,
    policy: int,
    occ_t: int,
    free_t: int,
    out: npt.NDArray[np.int8],
    prov: npt.NDArray[np.uint8],
) -> None:
    h, w = out.shape
    for y in range(h):
        for x in range(w):
            e = edits[y, x] if has_e else 0
            if policy != 4 and e != 0:
                out[y, x] = 0 if e == 1 else (100 if e == 2 else -1)
                prov[y, x] = 3
                continue
            rv = int(robot[y, x]) if has_r else -1
            if policy == 4:
                out[y, x] = rv
                prov[y, x] = 1 if 0 <= rv <= 100 else 0
                continue
            rc = _cls(rv, occ_t, free_t)
            if policy == 2:
                out[y, x] = 100 if rc == 1 else (0 if rc == 0 else -1)
                prov[y, x] = 1 if rc >= 0 else 0
                continue
            hv = int(hmd[y, x]) if has_h else -1
            ov = int(objects[y, x]) if has_o else -1
            dv = int(dynamic[y, x]) if has_d else -1
            if policy == 3:
                best = -1
                src = 0
                if 0 <= rv <= 100 and rv > best:
                    best = rv
                    src = 1
                if 0 <= hv <= 100 and hv > best:
                    best = hv
                    src = 2
                if 0 <= ov <= 100 and ov > best:
                    best = ov
                    src = 4
                if 0 <= dv <= 100 and dv > best:
                    best = dv
                    src = 5
                out[y, x] = best
                prov[y, x] = src
                continue
            hc = _cls(hv, occ_t, free_t)
            oc = _cls(ov, occ_t, free_t)
            dc = _cls(dv, occ_t, free_t)
            if policy == 1:
                if dc == 1:
                    out[y, x] = 100
                    prov[y, x] = 5
                elif oc >= 0:
                    out[y, x] = 100 if oc == 1 else 0
                    prov[y, x] = 4
                elif hc >= 0:
                    out[y, x] = 100 if hc == 1 else 0
                    prov[y, x] = 2
                elif rc >= 0:
                    out[y, x] = 100 if rc == 1 else 0
                    prov[y, x] = 1
                else:
                    out[y, x] = -1
                    prov[y, x] = 0
                continue
            # default
            if rc == 1:
                out[y, x] = 100
                prov[y, x] = 1
            elif hc == 1:
                out[y, x] = 100
                prov[y, x] = 2
            elif oc == 1:
                out[y, x] = 100
                prov[y, x] = 4
            elif dc == 1:
                out[y, x] = 100
                prov[y, x] = 5
            elif rc == 0:
                out[y, x] = 0
                prov[y, x] = 1
            elif hc == 0:
                out[y, x] = 0
                prov[y, x] = 2
            elif oc == 0:
                out[y, x] = 0
                prov[y, x] = 4
            else:
                out[y, x] = -1
                prov[y, x] = 0


# Class-based policies run through a table: key = cr + 3 ch + 9 co + 27 cd + 81 e with the
# sensor classes c (0 unknown, 1 free, 2 occupied) and the edit code e (0..3).
_CLASS_VALUE = (-1, 0, 100)


def _class_rule(policy: Policy, cr: int, ch: int, co: int, cd: int, e: int) -> tuple[int, int]:
    """One cell of a class-based policy (the rules of the module docstring)."""
    if e:
        return (0, 100, -1)[e - 1], Source.HUMAN
    if policy == Policy.HUMAN_ROBOT:
        return _CLASS_VALUE[cr], (Source.ROBOT if cr else Source.NONE)
    if policy == Policy.HUMAN_HMD_ROBOT:
        if cd == 2:
            return 100, Source.DYNAMIC
        for c, s in ((co, Source.OBJECTS), (ch, Source.HMD), (cr, Source.ROBOT)):
            if c:
                return _CLASS_VALUE[c], s
        return -1, Source.NONE
    for c, s in ((cr, Source.ROBOT), (ch, Source.HMD), (co, Source.OBJECTS), (cd, Source.DYNAMIC)):
        if c == 2:
            return 100, s
    for c, s in ((cr, Source.ROBOT), (ch, Source.HMD), (co, Source.OBJECTS)):
        if c == 1:
            return 0, s
    return -1, Source.NONE


def _tables(policy: Policy, th: MergeThresholds) -> tuple[U8Array, I8Array, U8Array]:
    key = (policy, th.occupied, th.free)
    hit = _TABLE_CACHE.get(key)
    if hit is not None:
        return hit
    cls = np.zeros(256, dtype=np.uint8)  # by int8 value viewed as uint8
    for v in range(0, 101):
        cls[v] = 2 if v >= th.occupied else (1 if v <= th.free else 0)
    aug = np.empty(324, dtype=np.int8)
    prov = np.empty(324, dtype=np.uint8)
    for k in range(324):
        cr, ch, co, cd, e = k % 3, (k // 3) % 3, (k // 9) % 3, (k // 27) % 3, k // 81
        a, s = _class_rule(policy, cr, ch, co, cd, e)
        aug[k] = a
        prov[k] = int(s)
    _TABLE_CACHE[key] = (cls, aug, prov)
    return cls, aug, prov


_TABLE_CACHE: dict[tuple[Policy, int, int], tuple[U8Array, I8Array, U8Array]] = {}


@njit(cache=True)
def _merge_table(
    robot: npt.NDArray[np.uint8],
    hmd: npt.NDArray[np.uint8],
    edits: npt.NDArray[np.uint8],
    objects: npt.NDArray[np.uint8],
    dynamic: npt.NDArray[np.uint8],
    has_r: bool,
    has_h: bool,
    has_e: bool,
    has_o: bool,
    has_d: bool,
    cls: npt.NDArray[np.uint8],
    taug: npt.NDArray[np.int8],
    tprov: npt.NDArray[np.uint8],
    out: npt.NDArray[np.int8],
    prov: npt.NDArray[np.uint8],
) -> None:
    h, w = out.shape
    for y in range(h):
        for x in range(w):
            k = 0
            if has_r:
                k += cls[robot[y, x]]
            if has_h:
                k += 3 * cls[hmd[y, x]]
            if has_o:
                k += 9 * cls[objects[y, x]]
            if has_d:
                k += 27 * cls[dynamic[y, x]]
            if has_e:
                e = edits[y, x]
                k += 81 * (e if e < 4 else 0)
            out[y, x] = taug[k]
            prov[y, x] = tprov[k]


@njit(cache=True)
def _merge_table_flat(
    robot: npt.NDArray[np.uint8],
    hmd: npt.NDArray[np.uint8],
    edits: npt.NDArray[np.uint8],
    objects: npt.NDArray[np.uint8],
    dynamic: npt.NDArray[np.uint8],
    has_r: bool,
    has_h: bool,
    has_e: bool,
    has_o: bool,
    has_d: bool,
    cls: npt.NDArray[np.uint8],
    taug: npt.NDArray[np.int8],
    tprov: npt.NDArray[np.uint8],
    out: npt.NDArray[np.int8],
    prov: npt.NDArray[np.uint8],
) -> None:
    """:func:`_merge_table` over whole contiguous grids seen as 1-D arrays."""
    for i in range(out.size):
        k = 0
        if has_r:
            k += cls[robot[i]]
        if has_h:
            k += 3 * cls[hmd[i]]
        if has_o:
            k += 9 * cls[objects[i]]
        if has_d:
            k += 27 * cls[dynamic[i]]
        if has_e:
            e = edits[i]
            k += 81 * (e if e < 4 else 0)
        out[i] = taug[k]
        prov[i] = tprov[k]


def _flat_inputs(
    robot: I8Array | None,
    hmd: I8Array | None,
    edits: U8Array | None,
    objects: I8Array | None,
    dynamic: I8Array | None,
    size: int,
    fill: bool = False,
) -> tuple[U8Array, U8Array, U8Array, U8Array, U8Array]:
    """Whole layers as flat uint8 views; a missing one is a 1-cell dummy, or with ``fill`` a
    full array of "unknown" (255, i.e. int8 -1) / "no edit" (0)."""

    def flat(a: npt.NDArray[Any] | None, empty: int) -> U8Array:
        if a is None:
            return np.full(size if fill else 1, empty, dtype=np.uint8)
        return np.ascontiguousarray(a).view(np.uint8).reshape(size)

    return (
        flat(robot, 255),
        flat(hmd, 255),
        flat(edits, 0),
        flat(objects, 255),
        flat(dynamic, 255),
    )


@njit(cache=True)
def _merge_default_flat(
    r: npt.NDArray[np.uint8],
    h: npt.NDArray[np.uint8],
    e: npt.NDArray[np.uint8],
    o: npt.NDArray[np.uint8],
    d: npt.NDArray[np.uint8],
    occ_t: int,
    free_t: int,
    out: npt.NDArray[np.uint8],
    prov: npt.NDArray[np.uint8],
) -> None:
    """The default policy in branch-free arithmetic over flat uint8 views (int8 -1 is 255), so
    that it vectorises; equal to the table kernel (tested)."""
    ot = np.uint8(occ_t)
    ft = np.uint8(free_t)
    for i in range(out.size):
        rv = r[i]
        hv = h[i]
        ov = o[i]
        dv = d[i]
        ev = e[i]
        o_r = np.uint8((rv >= ot) & (rv <= 100))
        o_h = np.uint8((hv >= ot) & (hv <= 100))
        o_o = np.uint8((ov >= ot) & (ov <= 100))
        o_d = np.uint8((dv >= ot) & (dv <= 100))
        f_r = np.uint8(rv <= ft)
        f_h = np.uint8(hv <= ft)
        f_o = np.uint8(ov <= ft)
        any_o = o_r | o_h | o_o | o_d
        any_f = f_r | f_h | f_o
        sensor = np.uint8(any_o * 100 + (1 - any_o) * (1 - any_f) * 255)
        e2 = np.uint8(ev == 2)
        e3 = np.uint8(ev == 3)
        human = np.uint8(ev == 1) | e2 | e3
        out[i] = np.uint8(human * (e2 * 100 + e3 * 255) + (1 - human) * sensor)
        p_free = f_r + (1 - f_r) * (f_h * 2 + (1 - f_h) * f_o * 4)
        p_occ = o_r + (1 - o_r) * (o_h * 2 + (1 - o_h) * (o_o * 4 + (1 - o_o) * o_d * 5))
        prov[i] = np.uint8(human * 3 + (1 - human) * (any_o * p_occ + (1 - any_o) * p_free))


_DUMMY_I8 = np.full((1, 1), -1, dtype=np.int8)
_DUMMY_U8 = np.zeros((1, 1), dtype=np.uint8)


def merge_into(
    out: I8Array,
    prov: U8Array,
    window: Window | None,
    layers: Layers,
    policy: str | Policy = Policy.DEFAULT,
    thresholds: MergeThresholds | None = None,
) -> None:
    """Recompute ``out`` / ``prov`` (full-size arrays) inside ``window`` (None: everywhere).

    ``layers`` are full-size arrays on the same spec as ``out``.
    """
    pol = Policy.parse(policy)
    th = thresholds or MergeThresholds()
    win = window if window is not None else Window(0, 0, out.shape[1], out.shape[0])
    if win.empty:
        return
    sl = win.slices
    layers.check((int(out.shape[0]), int(out.shape[1])))
    robot, hmd, edits = layers.robot, layers.hmd, layers.edits
    objects, dynamic = layers.objects, layers.dynamic

    def part_i8(a: I8Array | None) -> I8Array:
        return _DUMMY_I8 if a is None else a[sl]

    if pol in (Policy.DEFAULT, Policy.HUMAN_HMD_ROBOT, Policy.HUMAN_ROBOT):
        cls, taug, tprov = _tables(pol, th)
        whole = window is None or win == Window(0, 0, out.shape[1], out.shape[0])
        if whole and out.flags.c_contiguous and prov.flags.c_contiguous and pol == Policy.DEFAULT:
            r, hm, e, o, d = _flat_inputs(robot, hmd, edits, objects, dynamic, out.size, True)
            _merge_default_flat(
                r,
                hm,
                e,
                o,
                d,
                int(th.occupied),
                int(th.free),
                out.reshape(-1).view(np.uint8),
                prov.reshape(-1),
            )
            return
        if whole and out.flags.c_contiguous and prov.flags.c_contiguous:
            _merge_table_flat(
                *_flat_inputs(robot, hmd, edits, objects, dynamic, out.size),
                robot is not None,
                hmd is not None and pol != Policy.HUMAN_ROBOT,
                edits is not None,
                objects is not None and pol != Policy.HUMAN_ROBOT,
                dynamic is not None and pol != Policy.HUMAN_ROBOT,
                cls,
                taug,
                tprov,
                out.reshape(-1),
                prov.reshape(-1),
            )
            return
        _merge_table(
            part_i8(robot).view(np.uint8),
            part_i8(hmd).view(np.uint8),
            _DUMMY_U8 if edits is None else edits[sl],
            part_i8(objects).view(np.uint8),
            part_i8(dynamic).view(np.uint8),
            robot is not None,
            hmd is not None and pol != Policy.HUMAN_ROBOT,
            edits is not None,
            objects is not None and pol != Policy.HUMAN_ROBOT,
            dynamic is not None and pol != Policy.HUMAN_ROBOT,
            cls,
            taug,
            tprov,
            out[sl],
            prov[sl],
        )
        return
    _merge(
        part_i8(robot),
        part_i8(hmd),
        _DUMMY_U8 if edits is None else edits[sl],
        part_i8(objects),
        part_i8(dynamic),
        robot is not None,
        hmd is not None,
        edits is not None,
        objects is not None,
        dynamic is not None,
        _POLICY_CODE[pol],
        int(th.occupied),
        int(th.free),
        out[sl],
        prov[sl],
    )


def merge_layers(
    layers: Layers,
    policy: str | Policy = Policy.DEFAULT,
    thresholds: MergeThresholds | None = None,
    shape: tuple[int, int] | None = None,
) -> tuple[I8Array, U8Array]:
    """The augmented map (int8) and provenance (uint8 Source) of whole layers.

    ``shape`` is needed only when no layer is given (the result is then all unknown).
    """
    shape = shape or layers.shape
    if shape is None:
        raise InputError("merge_layers needs at least one layer or a shape")
    out = np.empty(shape, dtype=np.int8)
    prov = np.empty(shape, dtype=np.uint8)
    merge_into(out, prov, None, layers, policy, thresholds)
    return out, prov


# colours of merged.png / provenance.png (RGB)
SOURCE_COLOURS: dict[int, tuple[int, int, int]] = {
    Source.NONE: UNKNOWN_RGB,
    Source.ROBOT: (40, 40, 40),
    Source.HMD: (0, 140, 255),
    Source.HUMAN: (230, 120, 0),
    Source.OBJECTS: (0, 170, 80),
    Source.DYNAMIC: (220, 0, 60),
}


SOURCE_NAMES: dict[int, str] = {
    Source.NONE: "no source",
    Source.ROBOT: "robot (SLAM)",
    Source.HMD: "headset",
    Source.HUMAN: "human edit",
    Source.OBJECTS: "semantic objects",
    Source.DYNAMIC: "dynamic (people)",
}


def source_legend() -> list[LegendItem]:
    """Legend of :func:`provenance_rgb`: one colour per source."""
    return [LegendItem(SOURCE_NAMES[k], c) for k, c in SOURCE_COLOURS.items()]


def merged_legend() -> list[LegendItem]:
    """Legend of :func:`merged_rgb`: free and unknown, and occupied cells by source."""
    items = [LegendItem("free", FREE_RGB), LegendItem("unknown", UNKNOWN_RGB)]
    items += [
        LegendItem(f"occupied: {SOURCE_NAMES[k]}", c)
        for k, c in SOURCE_COLOURS.items()
        if k != Source.NONE
    ]
    return items


def provenance_rgb(prov: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """(H, W, 3) picture of a provenance array: one colour per source."""
    p = np.asarray(prov, dtype=np.uint8)
    lut = np.zeros((256, 3), dtype=np.uint8)
    for k, c in SOURCE_COLOURS.items():
        lut[int(k)] = c
    return lut[p]


def merged_rgb(aug: npt.ArrayLike, prov: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """(H, W, 3) picture of the augmented map coloured by source.

    Occupied cells take their source's colour (robot black, HMD blue, human orange, objects
    green, dynamic red); free cells are white, lightly tinted when a source other than the robot
    freed them; unknown cells are grey (tinted orange when a human set them unknown).
    """
    a = np.asarray(aug).astype(np.int16)
    p = np.asarray(prov, dtype=np.uint8)
    colour = provenance_rgb(p).astype(np.float32)
    rgb = np.empty_like(colour)
    white = np.array([255, 255, 255], dtype=np.float32)
    grey = np.array(UNKNOWN_RGB, dtype=np.float32)
    free = (a >= 0) & (a < 50)
    occupied = (a >= 50) & (a <= 100)
    unknown = ~(free | occupied)
    rgb[occupied] = colour[occupied]
    plain = (p == Source.ROBOT) | (p == Source.NONE)
    tint = np.where(plain, 0.0, 0.3).astype(np.float32)[..., None]
    mixed_free = white * (1 - tint) + colour * tint
    rgb[free] = mixed_free[free]
    mixed_unknown = grey * (1 - tint) + colour * tint
    rgb[unknown] = mixed_unknown[unknown]
    return np.asarray(np.clip(rgb, 0, 255), dtype=np.uint8)
