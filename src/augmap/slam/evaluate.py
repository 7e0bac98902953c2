"""The benchmark's relation-based error (Kuemmerle et al. 2009) and TUM trajectory files.

For each relation (t1, t2, delta*) - the pose at t2 in the frame of the pose at t1 - the estimate
gives delta = x1^-1 (+) x2, and the error is epsilon = delta*^-1 (+) delta; the metric is the mean
(and population std) of |trans(epsilon)| in metres and |yaw(epsilon)| in degrees, plus the means
of their squares. Cartographer's tool composes the other way (delta (+) delta*^-1); both are
reported, the headline is Kuemmerle's.

Timestamps are matched as integer microseconds parsed from the text (exact), falling back to the
nearest scan within 1 ms; rounding to milliseconds picks the wrong scan on Intel, where hundreds of
scans are < 1 ms apart.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from augmap import limits
from augmap.errors import InputError
from augmap.geometry import Pose2, quat_to_yaw, wrap_angles, yaw_to_quat
from augmap.streams import check_text_file, iter_lines
from augmap.typing import FloatArray

MAX_ABS_STAMP_S = 1e12  # beyond 30,000 years from the epoch is not a clock reading


def stamp_us(text: str) -> int:
    """Integer microseconds of a decimal timestamp string (exact; rounds beyond 6 decimals).

    Raises ValueError for text that is not a finite time within +-1e12 s (so the result always
    fits an int64).
    """
    t = text.strip()
    neg = t.startswith("-")
    if neg:
        t = t[1:]
    if t.startswith(("+", "-")):
        raise ValueError(f"not a timestamp: {text!r}")
    if "e" in t.lower() or "inf" in t.lower() or "nan" in t.lower():
        f = float(t)
        if not (math.isfinite(f) and abs(f) <= MAX_ABS_STAMP_S):
            raise ValueError(f"not a time within +-{MAX_ABS_STAMP_S:g} s: {text!r}")
        v = round(f * 1e6)
        return -v if neg else v
    whole, _, frac = t.partition(".")
    if not whole:
        whole = "0"
    if not (
        whole.isascii() and whole.isdigit() and (frac == "" or (frac.isascii() and frac.isdigit()))
    ):
        raise ValueError(f"not a timestamp: {text!r}")
    if len(whole.lstrip("0")) > 13 or int(whole) > MAX_ABS_STAMP_S:
        raise ValueError(f"not a time within +-{MAX_ABS_STAMP_S:g} s: {text!r}")
    us = int(whole) * 1_000_000 + int((frac + "000000")[:6])
    if len(frac) > 6 and int(frac[6]) >= 5:
        us += 1
    return -us if neg else us


@dataclass(frozen=True, slots=True)
class Relation:
    """A ground-truth relative pose: the pose at t2 in the frame of the pose at t1."""

    t1: str
    t2: str
    delta: Pose2
    line: int


def _numbers(
    p: Path, lineno: int, tok: list[str], names: tuple[str, ...], stamps: int, lim: float
) -> list[float]:
    """The first len(names) fields as finite numbers; the first ``stamps`` are timestamps and
    the others within +-lim."""
    vals = []
    for k, name in enumerate(names):
        try:
            v = float(tok[k])
        except ValueError:
            raise InputError(f"{p}:{lineno}: field {name} is {tok[k]!r}, not a number") from None
        if not math.isfinite(v):
            raise InputError(f"{p}:{lineno}: field {name} is {tok[k]!r}, not a finite number")
        if k < stamps:
            try:
                stamp_us(tok[k])
            except ValueError:
                raise InputError(
                    f"{p}:{lineno}: field {name} is {tok[k]!r}, not a timestamp in seconds "
                    f"(a decimal number within +-{MAX_ABS_STAMP_S:g})"
                ) from None
        elif abs(v) > lim:
            raise InputError(
                f"{p}:{lineno}: field {name} is {tok[k]}, beyond +-{lim:g} (max_coordinate_m; "
                f"{limits.how_to_raise('max_coordinate_m')})"
            )
        vals.append(v)
    return vals


def _rows(
    p: Path, kind: str, names: tuple[str, ...], n_text: int
) -> Iterator[tuple[int, list[str], list[float]]]:
    """(line number, fields, numbers) of each row of ``len(names)`` fields (comments and blank
    lines skipped; the first ``n_text`` fields are text, the rest bounded numbers)."""
    lim = limits.current().max_coordinate_m
    for lineno, line in iter_lines(p):
        if line is None:
            raise InputError(f"{p}:{lineno}: line is too long to be {kind}")
        tok = line.split()
        if not tok or tok[0].startswith("#"):
            continue
        if len(tok) < len(names):
            raise InputError(
                f"{p}:{lineno}: {kind} has {len(names)} fields ({' '.join(names)}); "
                f"this line has {len(tok)}"
            )
        yield lineno, tok, _numbers(p, lineno, tok, names, n_text, lim)


def read_relations(path: str | Path) -> list[Relation]:
    """Read a relations file (``t1 t2 x y z roll pitch yaw`` per line, ``#`` comments skipped)."""
    p = Path(path)
    out: list[Relation] = []
    names = ("t1", "t2", "x", "y", "z", "roll", "pitch", "yaw")
    check_text_file(p, "a relations file (text: t1 t2 x y z roll pitch yaw per line)")
    for lineno, tok, vals in _rows(p, "a relation", names, 2):
        out.append(Relation(tok[0], tok[1], Pose2(vals[2], vals[3], vals[7]), lineno))
    if not out:
        raise InputError(f"{p}: no relations found")
    return out


def write_tum(path: str | Path, trajectory: list[tuple[str, Pose2]]) -> Path:
    """TUM trajectory ``t x y z qx qy qz qw``, one line per pose, timestamp text verbatim."""
    p = Path(path)
    lines = []
    for text, pose in trajectory:
        q = yaw_to_quat(pose.yaw)
        lines.append(
            f"{text} {pose.x:.6f} {pose.y:.6f} 0.000000 {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}"
        )
    p.write_text("\n".join(lines) + ("\n" if lines else ""), encoding="utf-8")
    return p


def read_tum(path: str | Path) -> list[tuple[str, Pose2]]:
    """Read a TUM trajectory (file order kept; ``#`` comments skipped)."""
    p = Path(path)
    out: list[tuple[str, Pose2]] = []
    names = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")
    check_text_file(p, "a TUM trajectory (text: t x y z qx qy qz qw per line)")
    for lineno, tok, vals in _rows(p, "a TUM pose", names, 1):
        if vals[4] == vals[5] == vals[6] == vals[7] == 0.0:
            raise InputError(
                f"{p}:{lineno}: the orientation quaternion qx qy qz qw is all zeros; a TUM "
                "trajectory has t x y z qx qy qz qw (is this a relations file?)"
            )
        out.append((tok[0], Pose2(vals[1], vals[2], quat_to_yaw(vals[4:8]))))
    if not out:
        raise InputError(f"{p}: no poses found")
    return out


def _match_indices(
    keys: npt.NDArray[np.int64], queries: npt.NDArray[np.int64], tol_us: int
) -> npt.NDArray[np.int64]:
    """Index into ``keys`` of each query: exact key (first occurrence), else nearest within tol."""
    order = np.argsort(keys, kind="stable")
    sk = keys[order]
    pos = np.searchsorted(sk, queries, side="left")
    out = np.full(len(queries), -1, dtype=np.int64)
    n = len(sk)
    for side in (0, -1):
        cand = np.clip(pos + side, 0, n - 1)
        d = np.abs(sk[cand] - queries)
        big = np.iinfo(np.int64).max
        best_d = np.where(out >= 0, np.abs(keys[np.clip(out, 0, None)] - queries), big)
        better = (d <= tol_us) & (d < best_d)
        out = np.where(better, order[cand], out)
    # exact hits: first occurrence in file order among equal keys
    exact = (pos < n) & (sk[np.clip(pos, 0, n - 1)] == queries)
    out = np.where(exact, order[np.clip(pos, 0, n - 1)], out)
    return out


def _compose_arrays(a: FloatArray, b: FloatArray) -> FloatArray:
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    return np.stack(
        [
            a[:, 0] + c * b[:, 0] - s * b[:, 1],
            a[:, 1] + s * b[:, 0] + c * b[:, 1],
            wrap_angles(a[:, 2] + b[:, 2]),
        ],
        axis=1,
    )


def _inverse_arrays(a: FloatArray) -> FloatArray:
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    return np.stack([-c * a[:, 0] - s * a[:, 1], s * a[:, 0] - c * a[:, 1], -a[:, 2]], axis=1)


def evaluate_relations(
    trajectory: list[tuple[str, Pose2]], relations: list[Relation], tolerance_s: float = 1e-3
) -> dict[str, Any]:
    """The relation error of a trajectory (see the module doc). Missing timestamps are counted.

    Returns a dict with ``n``, ``missing``, ``trans_mean``, ``trans_std``, ``rot_mean``,
    ``rot_std`` (deg), ``trans2_mean`` (m^2), ``rot2_mean`` (deg^2), the same for Cartographer's
    composition under ``carto_*``, ``trans_max``, ``trans_median`` and per-relation arrays under
    ``per_relation`` (translational error, NaN when missing).
    """
    if not trajectory:
        raise InputError("the trajectory has no poses")
    keys = np.array([stamp_us(t) for t, _ in trajectory], dtype=np.int64)
    poses = np.array([[p.x, p.y, p.yaw] for _, p in trajectory], dtype=np.float64)
    q1 = np.array([stamp_us(r.t1) for r in relations], dtype=np.int64)
    q2 = np.array([stamp_us(r.t2) for r in relations], dtype=np.int64)
    tol = round(tolerance_s * 1e6)
    i1 = _match_indices(keys, q1, tol)
    i2 = _match_indices(keys, q2, tol)
    ok = (i1 >= 0) & (i2 >= 0)
    truth = np.array([[r.delta.x, r.delta.y, r.delta.yaw] for r in relations], dtype=np.float64)
    res: dict[str, Any] = {"n": int(ok.sum()), "missing": int((~ok).sum())}
    per = np.full(len(relations), np.nan)
    if ok.any():
        x1, x2, ts = poses[i1[ok]], poses[i2[ok]], truth[ok]
        delta = _compose_arrays(_inverse_arrays(x1), x2)
        e = _compose_arrays(_inverse_arrays(ts), delta)
        ec = _compose_arrays(delta, _inverse_arrays(ts))
        for prefix, err in (("", e), ("carto_", ec)):
            tr = np.hypot(err[:, 0], err[:, 1])
            rot = np.degrees(np.abs(wrap_angles(err[:, 2])))
            res[f"{prefix}trans_mean"] = float(tr.mean())
            res[f"{prefix}trans_std"] = float(tr.std())
            res[f"{prefix}rot_mean"] = float(rot.mean())
            res[f"{prefix}rot_std"] = float(rot.std())
            res[f"{prefix}trans2_mean"] = float((tr**2).mean())
            res[f"{prefix}rot2_mean"] = float((rot**2).mean())
            if prefix == "":
                res["trans_median"] = float(np.median(tr))
                res["trans_max"] = float(tr.max())
                per[ok] = tr
    else:
        for k in ("trans_mean", "trans_std", "rot_mean", "rot_std", "trans2_mean", "rot2_mean"):
            res[k] = float("nan")
    res["per_relation"] = per
    return res


def restamp(
    trajectory: list[tuple[str, Pose2]], stamps: list[str], source: str | Path = "log"
) -> list[tuple[str, Pose2]]:
    """The trajectory with its i-th pose stamped ``stamps[i]`` (scan index matching).

    For a trajectory from a bag whose stamps were rewritten (e.g. t0 + i / rate by a converter)
    scored against relations that refer to the original log's timestamps. The trajectory may be
    a prefix of the log (a run over its first scans), never longer.
    """
    if len(trajectory) > len(stamps):
        raise InputError(
            f"{source}: has {len(stamps)} scans but the trajectory has {len(trajectory)} poses; "
            "--stamps-from needs the log the trajectory was made from"
        )
    return [(stamps[i], p) for i, (_, p) in enumerate(trajectory)]


def _span(stamps: list[str]) -> tuple[float, float]:
    v = [float(t) for t in stamps]
    return min(v), max(v)


def unmatched_cause(
    trajectory: list[tuple[str, Pose2]],
    relations: list[Relation],
    trajectory_path: str | Path = "trajectory",
    relations_path: str | Path = "relations",
) -> str:
    """A sentence naming the likely reason relations found no poses in a trajectory."""
    t0, t1 = _span([t for t, _ in trajectory])
    r0, r1 = _span([r.t1 for r in relations] + [r.t2 for r in relations])
    # a TUM file read as relations: columns 4-7 are a unit quaternion, column 2 a coordinate
    if looks_like_tum(relations_path):
        return (
            f"{relations_path} looks like a TUM trajectory (its last four columns are unit "
            "quaternions): the arguments may be swapped (TRAJECTORY first, RELATIONS second)"
        )
    if r1 < t0 or r0 > t1:
        return (
            f"the trajectory's timestamps ({t0:.3f} .. {t1:.3f} s) do not overlap the "
            f"relations' ({r0:.3f} .. {r1:.3f} s): a trajectory of another log, or one whose "
            "timestamps were rewritten (a converted bag: score it with --stamps-from LOG)"
        )
    if r0 < t0 or r1 > t1:
        return (
            f"the relations span {r0:.3f} .. {r1:.3f} s but the trajectory only "
            f"{t0:.3f} .. {t1:.3f} s: a run over part of the log (raise --max-missing to score "
            "the part), or a trajectory of another log"
        )
    return (
        "the timestamps overlap but do not match (within 1 ms): a trajectory of another log, "
        "one resampled in time, or written with fewer than 6 decimals"
    )


def looks_like_tum(path: str | Path) -> bool:
    """Whether the first rows of a file end in unit quaternions (a TUM trajectory)."""
    try:
        rows = []
        for _, line in iter_lines(path):
            tok = line.split() if line is not None else []
            if tok and not tok[0].startswith("#"):
                rows.append(tok)
            if len(rows) >= 20:
                break
        q = np.array([[float(v) for v in r[4:8]] for r in rows if len(r) >= 8])
    except (OSError, ValueError, InputError):
        return False
    return bool(len(q)) and bool(np.all(np.abs(np.linalg.norm(q, axis=1) - 1.0) < 1e-3))


def relation_report(res: dict[str, Any]) -> dict[str, Any]:
    """The JSON-serialisable part of :func:`evaluate_relations`'s result."""
    return {k: v for k, v in res.items() if k != "per_relation"}
