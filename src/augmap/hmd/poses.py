"""Head-pose files: TUM trajectories and folders (or zips) of 4x4 ``*.pose.txt`` matrices.

A TUM file holds one pose per line, ``t x y z qx qy qz qw`` (``#`` comments). A pose folder holds
one camera-to-world (or head-to-world) 4x4 matrix per file, as the 7-Scenes / BundleFusion data
do (``frame-000123.pose.txt``); a ``.zip`` of such files is read in place. Malformed entries are
skipped and counted (with the reason), never fatal: real captures contain them (tracking
failures are written as ``-1.#IND``).
"""

from __future__ import annotations

import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from augmap.errors import InputError
from augmap.geometry import pose3_matrix

FloatArray = npt.NDArray[np.float64]
POSE_SUFFIX = ".pose.txt"


@dataclass(frozen=True, slots=True)
class PoseSeries:
    """Poses read from a file or folder.

    Attributes:
        names: one label per pose (file name, or ``line N`` for TUM).
        stamps: (N,) times (s); the file order index when the source has no times.
        poses: (N, 4, 4) float64 rigid transforms.
        skipped: (label, reason) of every malformed entry that was left out.
    """

    names: list[str]
    stamps: FloatArray
    poses: FloatArray
    skipped: list[tuple[str, str]] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.names)

    def every(self, n: int) -> PoseSeries:
        """Every n-th pose (n >= 1)."""
        if n < 1:
            raise InputError(f"pose stride must be >= 1, got {n}")
        return PoseSeries(self.names[::n], self.stamps[::n], self.poses[::n], list(self.skipped))


def check_rigid(m: FloatArray, tol: float = 1e-3) -> str | None:
    """Why a 4x4 is not a rigid transform, or None when it is."""
    if m.shape != (4, 4):
        return f"shape {m.shape}, expected 4x4"
    if not np.isfinite(m).all():
        return "non-finite values"
    if not np.allclose(m[3], [0, 0, 0, 1], atol=tol):
        return f"last row {m[3].tolist()} is not 0 0 0 1"
    r = m[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=tol) or np.linalg.det(r) < 0:
        return "rotation part is not orthonormal"
    return None


def parse_matrix_text(text: str) -> FloatArray:
    """A 4x4 from 16 whitespace-separated numbers; raises ValueError with the reason."""
    toks = text.split()
    if len(toks) != 16:
        raise ValueError(f"{len(toks)} numbers, expected 16")
    vals = np.array([float(t) for t in toks], dtype=np.float64).reshape(4, 4)
    why = check_rigid(vals)
    if why is not None:
        raise ValueError(why)
    return vals


def _stem_index(name: str) -> float:
    digits = "".join(ch for ch in Path(name).name.split(".")[0] if ch.isdigit())
    return float(digits) if digits else math.nan


def _from_named_texts(items: list[tuple[str, str]]) -> PoseSeries:
    names: list[str] = []
    poses: list[FloatArray] = []
    stamps: list[float] = []
    skipped: list[tuple[str, str]] = []
    for i, (name, text) in enumerate(sorted(items)):
        try:
            m = parse_matrix_text(text)
        except ValueError as e:
            skipped.append((name, str(e)))
            continue
        names.append(name)
        poses.append(m)
        k = _stem_index(name)
        stamps.append(k if math.isfinite(k) else float(i))
    arr = np.stack(poses) if poses else np.zeros((0, 4, 4))
    return PoseSeries(names, np.asarray(stamps, dtype=np.float64), arr, skipped)


def read_pose_dir(path: str | Path) -> PoseSeries:
    """All ``*.pose.txt`` in a folder or a ``.zip``, sorted by name; bad files skipped."""
    p = Path(path)
    items: list[tuple[str, str]] = []
    if p.is_dir():
        for f in p.iterdir():
            if f.name.endswith(POSE_SUFFIX) and f.is_file():
                items.append((f.name, f.read_text(encoding="utf-8", errors="replace")))
    elif p.is_file() and p.suffix.lower() == ".zip":
        try:
            with zipfile.ZipFile(p) as z:
                for info in z.infolist():
                    if info.filename.endswith(POSE_SUFFIX) and not info.is_dir():
                        text = z.read(info).decode("utf-8", errors="replace")
                        items.append((Path(info.filename).name, text))
        except zipfile.BadZipFile as e:
            raise InputError(f"{p}: not a readable zip: {e}") from e
    else:
        raise InputError(f"{p}: not a folder or .zip of {POSE_SUFFIX} files")
    if not items:
        raise InputError(f"{p}: holds no {POSE_SUFFIX} files")
    return _from_named_texts(items)


def read_tum(path: str | Path) -> PoseSeries:
    """A TUM trajectory (``t x y z qx qy qz qw`` per line); malformed lines skipped."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: pose file not found")
    names: list[str] = []
    stamps: list[float] = []
    poses: list[FloatArray] = []
    skipped: list[tuple[str, str]] = []
    for lineno, raw in enumerate(p.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        label = f"{p.name}:{lineno}"
        toks = line.replace(",", " ").split()
        if len(toks) != 8:
            skipped.append((label, f"{len(toks)} fields, expected 8 (t x y z qx qy qz qw)"))
            continue
        try:
            vals = [float(t) for t in toks]
        except ValueError:
            skipped.append((label, f"not a number in {line!r}"))
            continue
        if not all(math.isfinite(v) for v in vals):
            skipped.append((label, "non-finite values"))
            continue
        q = np.asarray(vals[4:8])
        if abs(float(np.linalg.norm(q)) - 1.0) > 1e-2:
            skipped.append((label, f"quaternion norm {np.linalg.norm(q):.4f} is not 1"))
            continue
        names.append(label)
        stamps.append(vals[0])
        poses.append(pose3_matrix(vals[1:4], q))
    if not names and not skipped:
        raise InputError(f"{p}: holds no poses")
    arr = np.stack(poses) if poses else np.zeros((0, 4, 4))
    return PoseSeries(names, np.asarray(stamps, dtype=np.float64), arr, skipped)


def read_poses(path: str | Path) -> PoseSeries:
    """Head poses from a TUM file, a folder of ``*.pose.txt`` or a ``.zip`` of them."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: poses not found")
    if p.is_dir() or p.suffix.lower() == ".zip":
        return read_pose_dir(p)
    return read_tum(p)


def transform_poses(transform: npt.ArrayLike, poses: FloatArray) -> FloatArray:
    """Apply a mesh-frame change (4x4 affine, maybe scaled) to rigid poses (N, 4, 4).

    Positions follow the affine; orientations follow its rotation part (the scale is removed by
    a polar decomposition), so poses stay rigid.
    """
    t = np.asarray(transform, dtype=np.float64)
    u, _, vt = np.linalg.svd(t[:3, :3])
    r = u @ vt  # orthogonal factor (det -1 for a mirror)
    out = np.array(poses, dtype=np.float64, copy=True)
    out[:, :3, 3] = poses[:, :3, 3] @ t[:3, :3].T + t[:3, 3]
    out[:, :3, :3] = r @ poses[:, :3, :3]
    if np.linalg.det(r) < 0:
        # A mirror maps forward (x) and up (z) exactly; y is rebuilt so the pose stays
        # right-handed (y = z x x).
        out[:, :3, 1] *= -1.0
    return out
