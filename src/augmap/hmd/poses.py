"""Head-pose files: TUM trajectories and folders (or zips) of 4x4 ``*.pose.txt`` matrices.

A TUM file holds one pose per line, ``t x y z qx qy qz qw`` (``#`` comments). A pose folder holds
one camera-to-world (or head-to-world) 4x4 matrix per file, as the 7-Scenes / BundleFusion data
do (``frame-000123.pose.txt``); a ``.zip`` of such files is read in place. Malformed entries are
skipped and counted (with the reason), never fatal: real captures contain them (tracking
failures are written as ``-1.#IND``).
"""

from __future__ import annotations

import lzma
import math
import struct
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from augmap import limits
from augmap.errors import InputError
from augmap.geometry import pose3_matrix
from augmap.streams import iter_lines, sniff_binary
from augmap.typing import FloatArray

POSE_SUFFIX = ".pose.txt"
MAX_POSES = 10_000_000  # poses of one TUM file (a day at 100 Hz)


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
    if np.abs(r).max() > 1.0 + tol:  # (and r.T @ r could overflow)
        return "rotation part is not orthonormal"
    if not np.allclose(r.T @ r, np.eye(3), atol=tol) or np.linalg.det(r) < 0:
        return "rotation part is not orthonormal"
    return None


def parse_matrix_text(text: str) -> FloatArray:
    """A 4x4 from 16 whitespace-separated numbers; raises ValueError with the reason."""
    toks = text.split()
    if len(toks) != 16:
        raise ValueError(f"{len(toks)} numbers, expected 16")
    try:
        vals = np.array([float(t) for t in toks], dtype=np.float64).reshape(4, 4)
    except ValueError:
        bad = next(t for t in toks if not _is_float(t))
        raise ValueError(f"{bad[:40]!r} is not a number") from None
    why = check_rigid(vals)
    if why is not None:
        raise ValueError(why)
    if np.abs(vals[:3, 3]).max() > limits.current().max_coordinate_m:
        raise ValueError(f"the position lies beyond +-{limits.current().max_coordinate_m:g} m")
    return vals


def _is_float(t: str) -> bool:
    try:
        float(t)
    except ValueError:
        return False
    return True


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


POSE_FILE_MAX_BYTES = 1 << 16  # a 4x4 matrix as text is < 1 KB; a larger "pose" is not one


def _zip_entry_count(p: Path) -> int | None:
    """Entries the end-of-central-directory record declares (zip64 too), read before
    :mod:`zipfile` builds one object per entry; None when the record is not found."""
    try:
        with open(p, "rb") as f:
            size = f.seek(0, 2)
            f.seek(max(0, size - (1 << 16) - 22))
            tail = f.read()
    except OSError as e:
        raise InputError(f"{p}: cannot read ({e.strerror})") from e
    k = tail.rfind(b"PK\x05\x06")
    if k < 0 or len(tail) < k + 22:
        return None
    (n,) = struct.unpack("<H", tail[k + 10 : k + 12])
    if n == 0xFFFF:
        z = tail.rfind(b"PK\x06\x06", 0, k)
        if z >= 0 and len(tail) >= z + 56:
            (n,) = struct.unpack("<Q", tail[z + 32 : z + 40])
    return int(n)


def _zip_why(e: BaseException) -> str:
    text = " ".join(str(e).split())
    if isinstance(e, NotImplementedError):
        return f"uses a zip feature that is not supported ({text})"
    if isinstance(e, RuntimeError) and "encrypted" in text:
        return "is encrypted (password protected)"
    if isinstance(e, EOFError):
        return "has compressed data that ends early (truncated archive)"
    if isinstance(e, zipfile.BadZipFile) and "CRC" in text:
        return "has data that does not match its CRC-32 checksum"
    if isinstance(e, zipfile.BadZipFile):
        return f"has a damaged local header ({text})"
    if isinstance(e, OSError) and e.errno is not None:
        return "points outside the file (damaged zip directory)"
    if isinstance(e, zlib.error):
        text = text.split(":", 1)[-1].strip()
    return f"has damaged compressed data ({text or type(e).__name__})"


LZMA_MAX_DICTIONARY = 1 << 26  # 64 MiB; encoders use 8 MiB by default, a pose needs 1 KB


def _check_lzma_dictionary(p: Path, info: zipfile.ZipInfo) -> None:
    """An LZMA entry names its dictionary size before its data; the decompressor allocates it
    whole, so a few bytes could ask for 4 GiB: refuse a dictionary no pose entry needs."""
    try:
        with open(p, "rb") as f:
            f.seek(info.header_offset)
            head = f.read(30)
            if len(head) < 30 or head[:4] != b"PK\x03\x04":
                return  # zipfile names the damage when it opens the entry
            n, m = struct.unpack("<HH", head[26:30])
            f.seek(info.header_offset + 30 + n + m)
            props = f.read(9)  # version (2), properties size (2), properties (5)
    except OSError:
        return
    if len(props) == 9:
        (dict_size,) = struct.unpack("<I", props[5:9])
        if dict_size > LZMA_MAX_DICTIONARY:
            raise InputError(
                f"{p}: entry {info.filename!r} asks for an LZMA dictionary of {dict_size:,} "
                f"bytes (more than {LZMA_MAX_DICTIONARY:,}): a damaged or hostile archive"
            )


def _read_zip(p: Path) -> tuple[list[tuple[str, str]], list[tuple[str, str]]]:
    """(name, text) of the ``*.pose.txt`` entries of a zip, and (name, reason) of entries too
    large to be a pose. An entry that cannot be read (encrypted, unsupported method, damaged
    data) is an error naming it."""
    lim = limits.current()
    n = _zip_entry_count(p)
    if n is not None and n > lim.max_zip_entries:
        raise limits.refuse(f"{p}: zip with {n:,} entries", n, "max_zip_entries")
    items: list[tuple[str, str]] = []
    bad: list[tuple[str, str]] = []
    total = 0
    try:
        z = zipfile.ZipFile(p)
    except zipfile.BadZipFile as e:
        if p.stat().st_size == 0:
            raise InputError(f"{p}: the file is empty, not a zip of poses") from None
        with open(p, "rb") as f:
            kind = sniff_binary(f.read(1024))
        if kind is not None and kind not in (
            "binary data",
            "a zip archive",
            "an empty zip archive",
        ):
            raise InputError(f"{p}: this is {kind}, not a zip of poses") from None
        why = "not a zip file" if "not a zip file" in str(e) else str(e)
        raise InputError(
            f"{p}: not a readable zip ({why}; a truncated or damaged archive?)"
        ) from None
    except UnicodeDecodeError as e:
        raise InputError(
            f"{p}: not a readable zip: an entry name is not valid UTF-8 ({e.reason})"
        ) from None
    except NotImplementedError as e:
        raise InputError(f"{p}: the zip uses a feature that is not supported ({e})") from None
    except (OSError, EOFError, ValueError, struct.error, IndexError) as e:
        raise InputError(
            f"{p}: not a readable zip: its directory is damaged ({type(e).__name__}: {e})"
        ) from None
    with z:
        infos = z.infolist()
        if len(infos) > lim.max_zip_entries:
            raise limits.refuse(
                f"{p}: zip with {len(infos):,} entries", len(infos), "max_zip_entries"
            )
        for info in infos:
            if not info.filename.endswith(POSE_SUFFIX) or info.is_dir():
                continue
            name = Path(info.filename).name
            if info.file_size > POSE_FILE_MAX_BYTES:
                bad.append((name, f"{info.file_size:,} bytes: too large to be a 4x4 pose"))
                continue
            if info.compress_type == zipfile.ZIP_LZMA:
                _check_lzma_dictionary(p, info)
            try:
                with z.open(info) as f:
                    data = f.read(POSE_FILE_MAX_BYTES + 1)
            except (zipfile.BadZipFile, NotImplementedError, RuntimeError, OSError, EOFError,
                    ValueError, zlib.error, lzma.LZMAError, struct.error) as e:  # fmt: skip
                # a damaged archive is an error (unlike a malformed matrix inside a good one)
                raise InputError(f"{p}: entry {info.filename!r} {_zip_why(e)}") from None
            except MemoryError:
                raise InputError(
                    f"{p}: entry {info.filename!r} needs more memory to decompress than this "
                    "machine has (a damaged or hostile archive)"
                ) from None
            if len(data) > POSE_FILE_MAX_BYTES:
                bad.append((name, "more data than its header says: too large to be a 4x4 pose"))
                continue
            total += len(data)
            if total > lim.max_zip_total_bytes:
                raise limits.refuse(
                    f"{p}: data read from the zip", total, "max_zip_total_bytes", "bytes"
                )
            items.append((name, data.decode("utf-8", errors="replace")))
    return items, bad


def read_pose_dir(path: str | Path) -> PoseSeries:
    """All ``*.pose.txt`` in a folder or a ``.zip``, sorted by name; bad files skipped."""
    p = Path(path)
    items: list[tuple[str, str]] = []
    bad: list[tuple[str, str]] = []
    if p.is_dir():
        for f in p.iterdir():
            if f.name.endswith(POSE_SUFFIX) and f.is_file():
                try:
                    size = f.stat().st_size
                    if size > POSE_FILE_MAX_BYTES:
                        bad.append((f.name, f"{size:,} bytes: too large to be a 4x4 pose"))
                        continue
                    items.append((f.name, f.read_bytes().decode("utf-8", errors="replace")))
                except OSError as e:
                    bad.append((f.name, f"cannot be read ({e.strerror})"))
    elif p.is_file() and p.suffix.lower() == ".zip":
        items, bad = _read_zip(p)
    else:
        raise InputError(f"{p}: not a folder or .zip of {POSE_SUFFIX} files")
    if not items and not bad:
        raise InputError(f"{p}: holds no {POSE_SUFFIX} files")
    series = _from_named_texts(items)
    return PoseSeries(series.names, series.stamps, series.poses, sorted(bad) + series.skipped)


def read_tum(path: str | Path) -> PoseSeries:
    """A TUM trajectory (``t x y z qx qy qz qw`` per line); malformed lines skipped."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: pose file not found")
    names: list[str] = []
    stamps: list[float] = []
    poses: list[FloatArray] = []
    skipped: list[tuple[str, str]] = []
    lim = limits.current().max_coordinate_m
    for lineno, raw in iter_lines(p):
        label = f"{p.name}:{lineno}"
        if raw is None:
            skipped.append((label, "the line is too long to be a pose"))
            continue
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        toks = line.replace(",", " ").split()
        if len(toks) != 8:
            skipped.append((label, f"{len(toks)} fields, expected 8 (t x y z qx qy qz qw)"))
            continue
        try:
            vals = [float(t) for t in toks]
        except ValueError:
            skipped.append((label, f"not a number in {line[:80]!r}"))
            continue
        if not all(math.isfinite(v) for v in vals):
            skipped.append((label, "a value is not finite"))
            continue
        if max(abs(v) for v in vals[1:4]) > lim:
            skipped.append((label, f"the position lies beyond +-{lim:g} m (max_coordinate_m)"))
            continue
        q = np.asarray(vals[4:8])
        if np.abs(q).max() > 2.0 or abs(float(np.linalg.norm(q)) - 1.0) > 1e-2:
            norm = float(np.sqrt(np.sum((q / max(1.0, float(np.abs(q).max()))) ** 2)))
            norm *= max(1.0, float(np.abs(q).max()))
            skipped.append((label, f"quaternion norm {norm:.4g} is not 1"))
            continue
        names.append(label)
        stamps.append(vals[0])
        poses.append(pose3_matrix(vals[1:4], q))
        if len(names) + len(skipped) > MAX_POSES:
            raise InputError(f"{p}: more than {MAX_POSES:,} poses")
    if not names and not skipped:
        raise InputError(f"{p}: holds no poses")
    arr = np.stack(poses) if poses else np.zeros((0, 4, 4))
    return PoseSeries(names, np.asarray(stamps, dtype=np.float64), arr, skipped)


def read_poses(path: str | Path) -> PoseSeries:
    """Head poses from a TUM file, a folder of ``*.pose.txt`` or a ``.zip`` of them."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such pose file, folder or .zip")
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
