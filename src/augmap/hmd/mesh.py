"""Headset meshes: loading, frame conversion to REP 103, validation, and ray casting.

(Over 800 lines on purpose: the mesh boundary in one place: every format's pre-checks against
the limits, the strict readers, cleaning and the frame conversion, then the ray engines built on
the cleaned arrays; the two halves are marked.)

A headset's spatial mesh (HoloLens / Windows Mixed Reality, Unity, Magic Leap, a phone scanner)
arrives as OBJ, PLY, GLB/GLTF or STL in the device's own conventions, mostly y-up. It is converted
once, here, into a right-handed z-up frame (REP 103) so that everything downstream measures
heights along +z.

Ray casting goes through one small interface, :class:`RayEngine`, with three backends:

* ``"embree"``: Intel Embree through ``embreex`` (a core dependency, trimesh's binding);
* ``"open3d"``: Open3D's ``RaycastingScene`` (optional extra ``open3d``; fastest where installed);
* ``"numpy"``: a chunked, vectorised Moller-Trumbore over all triangles, for small meshes and as the
  reference the fast engines are tested against.

``"auto"`` picks embree, then open3d, then numpy, whichever is importable. ``bench/hmd.py``
measures them on the same rays: on the copyroom scan (31k faces, 360 x 90 sweeps) on this 2-core
machine embree casts 4.0 M rays/s and open3d 3.8 M rays/s, so the core dependency wins: it is
as fast, always installed, and single-threaded (open3d's thread pool competes with the rest of
the loop for the cores).
"""

from __future__ import annotations

import importlib
import importlib.util
import math
import struct
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import numpy as np
import numpy.typing as npt
import trimesh

from augmap import limits
from augmap.errors import InputError, NotAvailableError
from augmap.streams import check_text_head
from augmap.typing import FloatArray, IntArray

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".stl")
UP_AXES = ("x", "y", "z", "-x", "-y", "-z")
BACKENDS = ("auto", "embree", "open3d", "numpy")

#: Rotation taking each named up axis to +z (columns are the images of +x, +y, +z).
#: ``y``: +Y -> +Z keeping +X, i.e. (x, y, z) -> (x, -z, y), the HoloLens / WMR convention.
_UP_ROTATIONS: dict[str, FloatArray] = {
    "z": np.eye(3),
    "-z": np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]]),
    "y": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),
    "-y": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),
    "x": np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]]),
    "-x": np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]),
}


def up_transform(up: str = "z", left_handed: bool = False) -> FloatArray:
    """4x4 transform from a mesh frame with the given up axis and handedness to z-up right-handed.

    Args:
        up: the mesh's up axis, one of ``x, y, z, -x, -y, -z``.
        left_handed: the mesh is left-handed (Unity exports): Z is mirrored before the rotation.
    """
    if up not in _UP_ROTATIONS:
        raise InputError(f"up axis must be one of {', '.join(UP_AXES)}, got {up!r}")
    m = np.eye(4)
    m[:3, :3] = _UP_ROTATIONS[up]
    if left_handed:
        m[:3, :3] = m[:3, :3] @ np.diag([1.0, 1.0, -1.0])
    return m


def rotation_to_up(up: npt.ArrayLike) -> FloatArray:
    """3 x 3 rotation taking ``up`` to +z that keeps the heading of the nearest axis convention.

    The mesh is first turned by the fixed rotation of the axis nearest ``up`` (as ``--up``
    would), then by the smallest rotation taking the remaining tilt out, so a mesh that is
    exactly y-up gets exactly the ``--up y`` frame.
    """
    u = np.asarray(up, dtype=np.float64).reshape(3)
    u = u / np.linalg.norm(u)
    axes = {"x": 0, "y": 1, "z": 2}
    name = max(UP_AXES, key=lambda a: (-1.0 if a[0] == "-" else 1.0) * u[axes[a[-1]]])
    r0 = up_transform(name)[:3, :3]
    v = r0 @ u
    z = np.array([0.0, 0.0, 1.0])
    w = np.cross(v, z)
    s, c = float(np.linalg.norm(w)), float(v @ z)
    if s < 1e-12:
        return np.asarray(r0, dtype=np.float64)
    k = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    r1 = np.eye(3) + k + k @ k * ((1 - c) / s**2)
    return np.asarray(r1 @ r0, dtype=np.float64)


def read_transform(path: str | Path) -> FloatArray:
    """Read a 4x4 affine transform: 16 numbers (``#`` comments allowed) or a ``.npy`` file.

    The last row must be ``0 0 0 1`` and the 3x3 part invertible; a scale (e.g. mm -> m) is
    allowed, a projection is not.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: transform file not found")
    if p.stat().st_size > 1 << 16:
        raise InputError(f"{p}: {p.stat().st_size:,} bytes, too large to be a 4x4 transform")
    if p.suffix.lower() == ".npy":
        try:
            arr = np.load(p, allow_pickle=False, mmap_mode="r")  # header first, no allocation
            if arr.size != 16:
                raise InputError(f"{p}: a transform needs 16 numbers (4x4), got shape {arr.shape}")
            values = np.asarray(arr, dtype=np.float64).reshape(-1)
        except InputError:
            raise
        except Exception as e:  # numpy's header parser raises several kinds (tokenize too)
            why = " ".join(str(e).split())[:160] or type(e).__name__
            raise InputError(f"{p}: cannot read a 4x4 matrix from .npy: {why}") from None
    else:
        numbers: list[float] = []
        data = p.read_bytes()
        check_text_head(p, data, "a 4x4 transform (text)")
        text = data.decode("utf-8", errors="replace")
        for lineno, raw in enumerate(text.splitlines(), 1):
            line = raw.split("#", 1)[0].replace(",", " ").replace("[", " ").replace("]", " ")
            for tok in line.split():
                try:
                    numbers.append(float(tok))
                except ValueError:
                    raise InputError(f"{p}:{lineno}: not a number: {tok!r}") from None
        values = np.asarray(numbers, dtype=np.float64)
    if values.size != 16:
        raise InputError(f"{p}: a transform needs 16 numbers (4x4), got {values.size}")
    m = values.reshape(4, 4)
    return validate_transform(m, str(p))


def validate_transform(m: npt.ArrayLike, where: str = "transform") -> FloatArray:
    """Check a 4x4 affine transform (finite, last row 0 0 0 1, invertible) and return it."""
    a = np.asarray(m, dtype=np.float64)
    if a.shape != (4, 4):
        raise InputError(f"{where}: a transform must be 4x4, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise InputError(f"{where}: the transform has entries that are not finite numbers")
    if not np.allclose(a[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise InputError(f"{where}: last row must be 0 0 0 1, got {a[3].tolist()}")
    with np.errstate(all="ignore"):  # subnormal or huge entries: judged by the result below
        s = np.linalg.svd(a[:3, :3], compute_uv=False)
    if not np.isfinite(s).all() or s[-1] <= 1e-12 * max(1.0, float(s[0])):
        raise InputError(
            f"{where}: the transform's 3x3 part is singular (it would flatten the mesh)"
        )
    return a


@dataclass(frozen=True, slots=True)
class LoadReport:
    """What :func:`load_mesh` found and did.

    Attributes:
        path: the file read.
        vertices: vertex count of the returned mesh.
        faces: face count of the returned mesh.
        dropped_nonfinite: faces dropped because a vertex is NaN or infinite.
        dropped_out_of_range: faces dropped because an index is negative or >= the vertex count.
        dropped_degenerate: faces dropped because two indices repeat or the area is ~zero.
        transform: the 4x4 applied to the file's coordinates (file frame -> returned frame).
    """

    path: str
    vertices: int
    faces: int
    dropped_nonfinite: int = 0
    dropped_out_of_range: int = 0
    dropped_degenerate: int = 0
    transform: tuple[tuple[float, ...], ...] = field(
        default_factory=lambda: tuple(tuple(r) for r in np.eye(4).tolist())
    )

    @property
    def dropped(self) -> int:
        """Faces dropped at load, for any reason."""
        return self.dropped_nonfinite + self.dropped_out_of_range + self.dropped_degenerate

    def as_dict(self) -> dict[str, Any]:
        """What loading the mesh found, as a JSON object."""
        return {
            "path": self.path,
            "vertices": self.vertices,
            "faces": self.faces,
            "dropped_nonfinite": self.dropped_nonfinite,
            "dropped_out_of_range": self.dropped_out_of_range,
            "dropped_degenerate": self.dropped_degenerate,
            "transform": [list(r) for r in self.transform],
        }


def _read_geometry(p: Path) -> tuple[FloatArray, npt.NDArray[np.int64]]:
    """Raw vertices and faces of a mesh file (scenes flattened with their node transforms).

    The counts the file declares (PLY/STL/glTF headers, OBJ records) are checked against the
    mesh limits before the file is parsed, and the parsed arrays again after.
    """
    precheck_mesh_file(p)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # casts of broken data: checked below
            loaded = trimesh.load(str(p), process=False, force=None, skip_materials=True)
    except MemoryError:
        raise InputError(f"{p}: the mesh does not fit in memory") from None
    except RecursionError:
        raise InputError(f"{p}: cannot read mesh: nested too deeply") from None
    except Exception as e:  # trimesh raises many types for broken files
        if p.suffix.lower() == ".obj":
            # trimesh's OBJ reader fails on out-of-range indices; read strictly to count them
            # (or to name the bad line).
            return _read_obj_strict(p)
        why = " ".join(str(e).split())[:200] or type(e).__name__
        raise InputError(
            f"{p}: cannot read the mesh (damaged or not a {p.suffix} file: {why})"
        ) from e
    if isinstance(loaded, trimesh.Scene):
        try:
            meshes = [g for g in loaded.dump(concatenate=False) if isinstance(g, trimesh.Trimesh)]
        except Exception as e:  # a scene graph that cannot be flattened
            why = " ".join(str(e).split())[:200]
            raise InputError(f"{p}: cannot read the mesh's scene: {why}") from e
        if not meshes:
            raise InputError(f"{p}: the file holds no triangle mesh (no faces found)")
        verts: list[FloatArray] = []
        faces: list[npt.NDArray[np.int64]] = []
        base = 0
        for g in meshes:
            v, f = _arrays(g, p)
            verts.append(v)
            faces.append(f + base)
            base += len(v)
            _check_counts(p, base, sum(len(x) for x in faces))
        return np.concatenate(verts), np.concatenate(faces)
    if not isinstance(loaded, trimesh.Trimesh):
        raise InputError(f"{p}: holds {type(loaded).__name__}, not a triangle mesh (no faces)")
    v, f = _arrays(loaded, p)
    _check_counts(p, len(v), len(f))
    return v, f


def _arrays(g: trimesh.Trimesh, p: Path) -> tuple[FloatArray, npt.NDArray[np.int64]]:
    v = np.asarray(g.vertices)
    f = np.asarray(g.faces)
    if v.ndim != 2 or v.shape[1] != 3:
        per = f"{v.shape[1]} coordinates each" if v.ndim == 2 else f"the shape {list(v.shape)}"
        raise InputError(f"{p}: not a 3D triangle mesh: its vertices have {per}, not x y z")
    if f.size and (f.ndim != 2 or f.shape[1] != 3):
        per = f"{f.shape[1]} corners each" if f.ndim == 2 else f"the shape {list(f.shape)}"
        raise InputError(f"{p}: not a triangle mesh: its faces have {per}, not 3")
    if not (
        np.issubdtype(v.dtype, np.number) and (f.size == 0 or np.issubdtype(f.dtype, np.integer))
    ):
        raise InputError(
            f"{p}: not a triangle mesh: its vertices are not numbers or its faces not vertex "
            f"indices (types {v.dtype} and {f.dtype})"
        )
    return v.astype(np.float64, copy=False), f.astype(np.int64, copy=False).reshape(-1, 3)


def _check_counts(p: Path | str, vertices: int, faces: int, declared: str = "") -> None:
    lim = limits.current()
    what = f"{p}: {declared}" if declared else f"{p}: mesh"
    if vertices > lim.max_mesh_vertices:
        raise limits.refuse(f"{what} has {vertices:,} vertices", vertices, "max_mesh_vertices")
    if faces > lim.max_mesh_faces:
        raise limits.refuse(f"{what} has {faces:,} faces", faces, "max_mesh_faces")


_PLY_SIZES = {
    "char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2,
    "uint16": 2, "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4,
    "double": 8, "float64": 8,
}  # fmt: skip
HEADER_MAX = 1 << 16  # bytes of a PLY header read to find its element counts


def precheck_mesh_file(p: Path) -> None:
    """The element counts a mesh file declares, against the limits and the file's size.

    PLY and binary STL headers, glTF/GLB accessors and OBJ ``v``/``f`` records are read
    without parsing the geometry, so a few bytes declaring 4 * 10^9 faces are refused before
    any array is allocated for them. Files that are not what their suffix says are left to
    the parser (which fails with its own message).
    """
    try:
        size = p.stat().st_size
        with open(p, "rb") as fh:
            head = fh.read(HEADER_MAX)
    except OSError as e:
        raise InputError(f"{p}: cannot read mesh ({e.strerror})") from e
    if size == 0:
        raise InputError(f"{p}: the mesh file is empty")
    suffix = p.suffix.lower()
    if head.startswith(b"ply"):
        _precheck_ply(p, head, size)
    elif head.startswith(b"glTF"):
        _precheck_glb(p, size)
    elif suffix == ".gltf":
        if size > limits.current().max_text_bytes:
            raise limits.refuse(f"{p}: glTF file", size, "max_text_bytes", "bytes")
        _precheck_gltf_json(p, p.read_bytes(), size)
    elif suffix == ".stl":
        _precheck_stl(p, head, size)
    elif suffix == ".obj":
        check_text_head(p, head, "an OBJ mesh (text)")
        _precheck_obj(p)


def _precheck_ply(p: Path, head: bytes, size: int) -> None:
    end = head.find(b"end_header")
    if end < 0:
        raise InputError(
            f"{p}: the PLY header has no end_header line in its first {HEADER_MAX:,} bytes"
        )
    text = head[:end].decode("ascii", errors="replace")
    binary = "binary" in text.split("\n", 2)[1] if "\n" in text else False
    need = 0
    elements: list[tuple[str, int, int]] = []  # name, count, min record bytes
    for raw in text.splitlines():
        tok = raw.split()
        if not tok:
            continue
        if tok[0] == "element" and len(tok) >= 3:
            try:
                n = int(tok[2])
            except ValueError:
                raise InputError(
                    f"{p}: PLY header: element {tok[1]} count {tok[2]!r} is not a whole number"
                ) from None
            if n < 0:
                raise InputError(f"{p}: PLY header: element {tok[1]} count {n} is negative")
            elements.append((tok[1], n, 0))
        elif tok[0] == "property" and elements and len(tok) >= 3:
            name, n, rec = elements[-1]
            if tok[1] == "list" and len(tok) >= 4:
                # a face lists >= 3 vertex indices (fewer is no face); other lists may be empty
                items = 3 if name == "face" else 0
                rec += _PLY_SIZES.get(tok[2], 1) + items * _PLY_SIZES.get(tok[3], 1)
            else:
                rec += _PLY_SIZES.get(tok[1], 1)
            elements[-1] = (name, n, rec)
    counts = {name: n for name, n, _ in elements}
    _check_counts(p, counts.get("vertex", 0), counts.get("face", 0), "the PLY header declares it")
    for name, n, rec in elements:
        if n > 4 * max(limits.current().max_mesh_vertices, limits.current().max_mesh_faces):
            raise limits.refuse(f"{p}: PLY element {name}", n, "max_mesh_faces")
        need += n * (rec if binary else 2)
    if need > size:
        raise InputError(
            f"{p}: truncated PLY: its header declares "
            f"{', '.join(f'{n:,} {k}' for k, n, _ in elements)} (at least {need:,} bytes), the "
            f"file has {size:,}"
        )


def _precheck_stl(p: Path, head: bytes, size: int) -> None:
    if head[:5].lower() == b"solid" and b"facet" in head[:HEADER_MAX]:
        return _precheck_obj_like(p, (b"facet",), "STL facets")
    if size < 84:
        raise InputError(f"{p}: truncated binary STL: {size} bytes, the header alone is 84")
    (n,) = struct.unpack("<I", head[80:84])
    _check_counts(p, 3 * n, n, "the STL header declares it")
    if 84 + 50 * n > size:
        raise InputError(
            f"{p}: truncated binary STL: its header declares {n:,} triangles "
            f"({84 + 50 * n:,} bytes), the file has {size:,}"
        )
    return None


def _precheck_glb(p: Path, size: int) -> None:
    with open(p, "rb") as fh:
        header = fh.read(20)
        if len(header) < 20:
            raise InputError(f"{p}: truncated GLB: {len(header)} bytes, the header alone is 20")
        _magic, _version, _length, jlen, jtype = struct.unpack("<4sIIII", header)
        if jtype != 0x4E4F534A:  # "JSON"
            raise InputError(f"{p}: broken GLB: the first chunk is not the JSON chunk")
        if jlen > size - 20:
            raise InputError(
                f"{p}: truncated GLB: its JSON chunk declares {jlen:,} bytes, the file has {size:,}"
            )
        if jlen > limits.current().max_text_bytes:
            raise limits.refuse(f"{p}: GLB JSON chunk", jlen, "max_text_bytes", "bytes")
        _precheck_gltf_json(p, fh.read(jlen), size)


def _precheck_gltf_json(p: Path, data: bytes, size: int) -> None:
    import json

    try:
        doc = json.loads(data.decode("utf-8", errors="replace"))
    except (ValueError, RecursionError) as e:
        raise InputError(
            f"{p}: the glTF JSON is not valid: {' '.join(str(e).split())[:120]}"
        ) from None
    if not isinstance(doc, dict):
        raise InputError(f"{p}: the glTF JSON is not an object")
    acc = doc.get("accessors", [])
    if not isinstance(acc, list):
        raise InputError(f"{p}: glTF 'accessors' is not a list")
    lim = limits.current()
    cap = 3 * max(lim.max_mesh_vertices, lim.max_mesh_faces)
    total = 0
    for i, a in enumerate(acc):
        n = a.get("count", 0) if isinstance(a, dict) else 0
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise InputError(f"{p}: glTF accessors[{i}].count is {n!r}, not a count")
        total += n
        if n > cap or total > 4 * cap:
            raise limits.refuse(
                f"{p}: glTF accessors[{i}] ({n:,} elements)", n, "max_mesh_vertices"
            )


def _precheck_obj(p: Path) -> None:
    _precheck_obj_like(p, (b"v", b"f"), "OBJ records")


def _precheck_obj_like(p: Path, keys: tuple[bytes, ...], what: str) -> None:
    """Count lines starting with each key (chunked, no parse) against the mesh limits."""
    patterns = {k: (b"\n" + k + b" ", b"\n" + k + b"\t") for k in keys}
    keep = max(len(k) for k in keys) + 1  # a pattern is one byte longer than what is kept
    counts = dict.fromkeys(keys, 0)
    overlap = b"\n"
    with open(p, "rb") as fh:
        while chunk := fh.read(1 << 22):
            buf = overlap + chunk
            for k, pats in patterns.items():
                counts[k] += buf.count(pats[0]) + buf.count(pats[1])
            overlap = buf[-keep:]
    if what == "STL facets":
        _check_counts(p, 3 * counts[b"facet"], counts[b"facet"], "it")
    else:
        _check_counts(p, counts[b"v"], counts[b"f"], "it")


def _read_obj_strict(p: Path) -> tuple[FloatArray, npt.NDArray[np.int64]]:
    """Vertices and (fan-triangulated) faces of an OBJ, keeping out-of-range indices for counting.

    Raises :class:`InputError` naming the line of a malformed ``v`` or ``f`` record.
    """
    verts: list[tuple[float, float, float]] = []
    faces: list[tuple[int, int, int]] = []
    lim = limits.current()
    size = p.stat().st_size
    if size > lim.max_text_bytes:
        raise limits.refuse(f"{p}: OBJ file", size, "max_text_bytes", "bytes")
    text = p.read_text(encoding="utf-8", errors="replace")
    for lineno, raw in enumerate(text.splitlines(), 1):
        parts = raw.split("#", 1)[0].split()
        if not parts:
            continue
        if parts[0] == "v":
            if len(parts) < 4:
                raise InputError(
                    f"{p}:{lineno}: a vertex needs 3 coordinates: {raw.strip()[:80]!r}"
                )
            try:
                verts.append((float(parts[1]), float(parts[2]), float(parts[3])))
            except ValueError:
                raise InputError(
                    f"{p}:{lineno}: a vertex coordinate is not a number: {raw.strip()[:80]!r}"
                ) from None
        elif parts[0] == "f":
            if len(parts) < 4:
                raise InputError(f"{p}:{lineno}: a face needs >= 3 vertices: {raw.strip()[:80]!r}")
            idx: list[int] = []
            for tok in parts[1:]:
                try:
                    k = int(tok.split("/", 1)[0])
                except ValueError:
                    raise InputError(
                        f"{p}:{lineno}: face index {tok[:40]!r} is not a whole number"
                    ) from None
                # OBJ is 1-based; negative indices count back from the latest vertex; an index
                # beyond any vertex count stays out of range (-1), to be counted and dropped.
                if abs(k) > len(verts):
                    idx.append(-1)
                else:
                    idx.append(k - 1 if k > 0 else (len(verts) + k if k < 0 else -1))
            for j in range(1, len(idx) - 1):
                faces.append((idx[0], idx[j], idx[j + 1]))
        if len(verts) > lim.max_mesh_vertices or len(faces) > lim.max_mesh_faces:
            _check_counts(p, len(verts), len(faces))
    v = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    return v, f


def clean_mesh(
    vertices: npt.ArrayLike,
    faces: npt.ArrayLike,
    where: str = "mesh",
    area_eps: float = 1e-12,
) -> tuple[trimesh.Trimesh, LoadReport]:
    """Validate raw arrays and build a mesh, dropping broken faces with counts.

    Raises :class:`InputError` when nothing usable remains (empty mesh, all faces broken).
    """
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces).reshape(-1, 3)
    if len(v) == 0 or len(f) == 0:
        raise InputError(f"{where}: empty mesh ({len(v)} vertices, {len(f)} faces)")
    f = f.astype(np.int64)
    in_range = ((f >= 0) & (f < len(v))).all(axis=1)
    n_range = int((~in_range).sum())
    f = f[in_range]
    # a vertex beyond max_coordinate_m is as unusable as a NaN one (and would ask for a grid of
    # astronomical size): its faces are dropped and counted as non-finite
    lim = limits.current().max_coordinate_m
    with np.errstate(invalid="ignore"):
        finite_v: npt.NDArray[np.bool_] = np.asarray(
            (np.isfinite(v) & (np.abs(v) <= lim)).all(axis=1)
        )
    finite_f = np.asarray(finite_v[f].all(axis=1)) if len(f) else np.zeros(0, dtype=bool)
    n_nonfinite = int((~finite_f).sum())
    f = f[finite_f]
    if len(f):
        rep = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
        tri = v[f]
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area2 = np.linalg.norm(cross, axis=1)
        good = ~rep & (area2 > 2.0 * area_eps)
    else:
        good = np.zeros(0, dtype=bool)
    n_degen = int((~good).sum())
    f = f[good]
    if len(f) == 0:
        raise InputError(
            f"{where}: no usable face among {n_range + n_nonfinite + n_degen}: "
            f"{drop_summary(n_range, n_nonfinite, n_degen)}"
        )
    # Non-finite vertices no face uses would poison bounds: replace them by a used vertex.
    if not finite_v.all():
        v = v.copy()
        v[~finite_v] = v[f[0, 0]]
    mesh = trimesh.Trimesh(vertices=v, faces=f, process=False, validate=False)
    report = LoadReport(
        path=where,
        vertices=len(v),
        faces=len(f),
        dropped_nonfinite=n_nonfinite,
        dropped_out_of_range=n_range,
        dropped_degenerate=n_degen,
    )
    return mesh, report


def drop_summary(out_of_range: int, nonfinite: int, degenerate: int) -> str:
    """What was wrong with dropped faces, as a phrase."""
    parts = []
    if out_of_range:
        parts.append(f"{out_of_range} with a vertex index beyond the vertex list")
    if nonfinite:
        parts.append(
            f"{nonfinite} with a vertex that is not finite or lies beyond "
            f"+-{limits.current().max_coordinate_m:g} m (max_coordinate_m)"
        )
    if degenerate:
        parts.append(f"{degenerate} without area (repeated or collinear vertices)")
    return ", ".join(parts) or "none"


def transform_mesh(mesh: trimesh.Trimesh, transform: npt.ArrayLike) -> trimesh.Trimesh:
    """A new mesh with vertices mapped by a 4x4 affine; winding is flipped for reflections."""
    m = np.asarray(transform, dtype=np.float64)
    v = np.asarray(mesh.vertices, dtype=np.float64) @ m[:3, :3].T + m[:3, 3]
    f = np.asarray(mesh.faces, dtype=np.int64)
    if np.linalg.det(m[:3, :3]) < 0:
        f = np.ascontiguousarray(f[:, ::-1])
    return trimesh.Trimesh(vertices=v, faces=f, process=False, validate=False)


def load_mesh_with_report(
    path: str | Path,
    up: str = "z",
    left_handed: bool = False,
    transform: npt.ArrayLike | str | Path | None = None,
    up_near: npt.ArrayLike | None = None,
) -> tuple[trimesh.Trimesh, LoadReport]:
    """Load a mesh into a z-up right-handed frame and report what was dropped.

    Args:
        path: OBJ, PLY, GLB/GLTF or STL file (metres).
        up: the file's up axis (``x, y, z, -x, -y, -z``); ``y`` for HoloLens / WMR / glTF exports;
            ``auto``: the normal of the floor found in the mesh
            (:func:`augmap.hmd.upaxis.estimate_up`, kept in ``mesh.metadata["up_estimate"]``,
            in the file's frame), turned to +z.
        up_near: with ``up="auto"``, the floor normal is looked for within 35 degrees of this
            direction (file frame): the mean up vector of the head poses, which are upright on
            average (a camera pitched down at a counter stays within about 25 degrees).
        left_handed: the file is left-handed (Unity): Z is mirrored first.
        transform: a 4x4 matrix (or a file holding one) applied instead of ``up``/``left_handed``.

    Returns:
        (mesh, report). Faces with NaN/inf vertices, out-of-range indices or zero area are
        dropped and counted; an empty or wholly broken mesh raises :class:`InputError`.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: mesh file not found")
    if p.suffix.lower() not in MESH_SUFFIXES:
        raise InputError(
            f"{p}: unsupported mesh format {p.suffix!r} (use {', '.join(MESH_SUFFIXES)})"
        )
    if transform is not None and (up != "z" or left_handed):
        raise InputError("give either a transform or up/left_handed, not both")
    auto = up == "auto"
    if transform is None:
        m = up_transform("z" if auto else up, left_handed)
    elif isinstance(transform, str | Path):
        m = read_transform(transform)
    else:
        m = validate_transform(transform)
    v, f = _read_geometry(p)
    # Apply the frame change to the raw vertices first so validation sees the final geometry.
    with np.errstate(invalid="ignore", over="ignore"):
        v = v @ m[:3, :3].T + m[:3, 3]
    if np.linalg.det(m[:3, :3]) < 0:
        f = np.ascontiguousarray(f[:, ::-1])
    mesh, report = clean_mesh(v, f, where=str(p))
    est = None
    if auto:  # the floor's normal, found in the (mirrored) file frame, becomes +z
        from augmap.hmd.upaxis import estimate_up

        mesh.metadata["file_name"] = p.name
        near = None if up_near is None else m[:3, :3] @ np.asarray(up_near, dtype=np.float64)
        est = estimate_up(mesh, near=near, max_angle=math.radians(35.0))
        if est is None:
            raise InputError(
                f"{p}: no floor faces within 35 deg of the head poses' up direction: give --up"
            )
        r = np.eye(4)
        r[:3, :3] = rotation_to_up(est.up)  # a rotation: the winding stays
        mesh = trimesh.Trimesh(
            vertices=np.asarray(mesh.vertices) @ r[:3, :3].T,
            faces=mesh.faces,
            process=False,
            validate=False,
        )
        m = r @ m
    report = LoadReport(
        path=str(p),
        vertices=report.vertices,
        faces=report.faces,
        dropped_nonfinite=report.dropped_nonfinite,
        dropped_out_of_range=report.dropped_out_of_range,
        dropped_degenerate=report.dropped_degenerate,
        transform=tuple(tuple(float(x) for x in r) for r in m),
    )
    mesh.metadata["load_report"] = report
    mesh.metadata["file_name"] = p.name
    if est is not None:
        mesh.metadata["up_estimate"] = est
    return mesh, report


def load_mesh(
    path: str | Path,
    up: str = "z",
    left_handed: bool = False,
    transform: npt.ArrayLike | str | Path | None = None,
) -> trimesh.Trimesh:
    """Load and validate a mesh (see :func:`load_mesh_with_report`).

    The :class:`LoadReport` is kept in ``mesh.metadata["load_report"]``.
    """
    mesh, _ = load_mesh_with_report(path, up=up, left_handed=left_handed, transform=transform)
    return mesh


def load_report(mesh: trimesh.Trimesh) -> LoadReport | None:
    """The :class:`LoadReport` of a mesh from :func:`load_mesh`, or None."""
    r = mesh.metadata.get("load_report")
    return r if isinstance(r, LoadReport) else None


# ------------------------------------------------------------------------------------------------
# Ray casting


class RayHits(NamedTuple):
    """First hits of N rays.

    Attributes:
        distance: (N,) float64, metres along the (unit) direction; ``inf`` for a miss.
        points: (N, 3) float64 hit points in the mesh frame; NaN for a miss.
        triangle: (N,) int64 index of the face hit; -1 for a miss.
    """

    distance: FloatArray
    points: FloatArray
    triangle: IntArray

    @property
    def hit(self) -> npt.NDArray[np.bool_]:
        """Which rays hit a face."""
        return self.triangle >= 0


class RayEngine(Protocol):
    """First-hit ray casting against one mesh (in the mesh's frame)."""

    name: str
    mesh: trimesh.Trimesh

    def intersect(self, origins: npt.ArrayLike, directions: npt.ArrayLike) -> RayHits:
        """First hit of each ray. ``origins`` (N, 3) or (3,), ``directions`` (N, 3) unit."""
        ...


def _prepare_rays(
    origins: npt.ArrayLike, directions: npt.ArrayLike
) -> tuple[FloatArray, FloatArray]:
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    if len(o) == 1 and len(d) != 1:
        o = np.broadcast_to(o, d.shape)
    if o.shape != d.shape:
        raise InputError(f"origins {o.shape} and directions {d.shape} do not match")
    return np.ascontiguousarray(o), np.ascontiguousarray(d)


def _hits_from_distance(o: FloatArray, d: FloatArray, dist: FloatArray, tri: IntArray) -> RayHits:
    pts = o + d * np.where(np.isfinite(dist), dist, np.nan)[:, None]
    return RayHits(dist, pts, tri)


class EmbreeEngine:
    """Intel Embree through ``embreex`` (the binding trimesh uses), called directly.

    Embree works in float32: the mesh is shifted to its own corner first so coordinates stay
    small, and distances come back in metres (sub-millimetre for rooms).
    """

    name = "embree"

    def __init__(self, mesh: trimesh.Trimesh) -> None:
        try:
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh
        except ImportError as e:  # pragma: no cover - embreex is a core dependency
            raise NotAvailableError(f"embree backend needs embreex: {e}") from e
        self.mesh = mesh
        v = np.asarray(mesh.vertices, dtype=np.float64)
        self._shift = v.min(axis=0)
        self._scene = rtcore_scene.EmbreeScene()
        TriangleMesh(
            scene=self._scene,
            vertices=(v - self._shift).astype(np.float32),
            indices=np.asarray(mesh.faces, dtype=np.int32),
        )

    def intersect(self, origins: npt.ArrayLike, directions: npt.ArrayLike) -> RayHits:
        """Cast rays (N, 3 origins and unit directions, mesh frame) with Embree."""
        o, d = _prepare_rays(origins, directions)
        if len(o) == 0:
            return RayHits(np.zeros(0), np.zeros((0, 3)), np.zeros(0, dtype=np.int64))
        res = self._scene.run(
            np.ascontiguousarray(o - self._shift, dtype=np.float32),
            np.ascontiguousarray(d, dtype=np.float32),
            output=1,
        )
        prim = np.asarray(res["primID"], dtype=np.int64)
        t = np.asarray(res["tfar"], dtype=np.float64)
        miss = prim < 0
        t[miss] = np.inf
        prim[miss] = -1
        return _hits_from_distance(o, d, t, prim)


class Open3DEngine:
    """Open3D's ``RaycastingScene`` (optional extra ``open3d``; float32 inside)."""

    name = "open3d"

    def __init__(self, mesh: trimesh.Trimesh) -> None:
        try:
            o3d: Any = importlib.import_module("open3d")
        except ImportError as e:
            raise NotAvailableError(
                "open3d backend needs the optional extra: pip install 'augmap[open3d]'"
            ) from e
        self.mesh = mesh
        self._o3d = o3d
        self._scene = o3d.t.geometry.RaycastingScene()
        verts = o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32))
        faces = o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32))
        self._scene.add_triangles(verts, faces)
        self._invalid = int(self._scene.INVALID_ID)

    def intersect(self, origins: npt.ArrayLike, directions: npt.ArrayLike) -> RayHits:
        """Cast rays (N, 3 origins and unit directions, mesh frame) with Open3D."""
        o, d = _prepare_rays(origins, directions)
        if len(o) == 0:
            return RayHits(np.zeros(0), np.zeros((0, 3)), np.zeros(0, dtype=np.int64))
        rays = np.concatenate([o, d], axis=1).astype(np.float32)
        ans = self._scene.cast_rays(self._o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy().astype(np.float64)
        prim = ans["primitive_ids"].numpy().astype(np.int64)
        miss = (prim == self._invalid) | ~np.isfinite(t)
        prim[miss] = -1
        t[miss] = np.inf
        return _hits_from_distance(o, d, t, prim)


class NumpyEngine:
    """Moller-Trumbore against every triangle, vectorised in chunks of rays (small meshes).

    Memory per chunk is about ``chunk_elements`` float64 temporaries of (rays x triangles).
    """

    name = "numpy"

    def __init__(
        self, mesh: trimesh.Trimesh, chunk_elements: int = 2_000_000, eps: float = 1e-12
    ) -> None:
        self.mesh = mesh
        tri = np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces, dtype=np.int64)]
        self._v0 = tri[:, 0]
        self._e1 = tri[:, 1] - tri[:, 0]
        self._e2 = tri[:, 2] - tri[:, 0]
        self._chunk = max(1, chunk_elements // max(1, len(tri)))
        self._eps = eps

    def intersect(self, origins: npt.ArrayLike, directions: npt.ArrayLike) -> RayHits:
        """Cast rays (N, 3 origins and unit directions, mesh frame): Moller-Trumbore in chunks."""
        o, d = _prepare_rays(origins, directions)
        n = len(o)
        dist = np.full(n, np.inf)
        tri = np.full(n, -1, dtype=np.int64)
        e1, e2, v0, eps = self._e1, self._e2, self._v0, self._eps
        for s in range(0, n, self._chunk):
            oc = o[s : s + self._chunk, None, :]
            dc = d[s : s + self._chunk, None, :]
            pvec = np.cross(dc, e2[None])
            det = np.einsum("rtk,tk->rt", pvec, e1)
            ok = np.abs(det) > eps
            inv = np.divide(1.0, det, out=np.zeros_like(det), where=ok)
            tvec = oc - v0[None]
            u = np.einsum("rtk,rtk->rt", tvec, pvec) * inv
            qvec = np.cross(tvec, e1[None])
            v = np.einsum("rtk,rk->rt", qvec, dc[:, 0, :]) * inv
            t = np.einsum("rtk,tk->rt", qvec, e2) * inv
            good = ok & (u >= 0.0) & (v >= 0.0) & (u + v <= 1.0) & (t > eps)
            t = np.where(good, t, np.inf)
            k = np.argmin(t, axis=1)
            tk = t[np.arange(len(k)), k]
            hit = np.isfinite(tk)
            dist[s : s + self._chunk] = tk
            tri[s : s + self._chunk] = np.where(hit, k, -1)
        return _hits_from_distance(o, d, dist, tri)


def available_backends() -> list[str]:
    """The ray-engine backends importable here, in the order ``auto`` prefers them."""
    out: list[str] = []
    if importlib.util.find_spec("embreex") is not None:
        out.append("embree")
    if importlib.util.find_spec("open3d") is not None:
        out.append("open3d")
    out.append("numpy")
    return out


def make_engine(mesh: trimesh.Trimesh, backend: str = "auto") -> RayEngine:
    """A first-hit ray engine on ``mesh``.

    Args:
        mesh: triangle mesh (its frame is the frame of rays and hits).
        backend: ``auto`` (embree, else open3d, else numpy), ``embree``, ``open3d`` or ``numpy``.
    Raises:
        NotAvailableError: the requested backend is not installed.
    """
    if backend not in BACKENDS:
        raise InputError(f"ray backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if len(mesh.faces) == 0:
        raise InputError("cannot cast rays into a mesh without faces")
    if backend == "auto":
        backend = available_backends()[0]
    if backend == "open3d":
        return Open3DEngine(mesh)
    if backend == "embree":
        return EmbreeEngine(mesh)
    return NumpyEngine(mesh)


def unit_directions(yaw: npt.ArrayLike, pitch: npt.ArrayLike) -> FloatArray:
    """(N, 3) unit vectors at heading ``yaw`` (about +z from +x) and elevation ``pitch`` (up +)."""
    y = np.asarray(yaw, dtype=np.float64).reshape(-1)
    p = np.asarray(pitch, dtype=np.float64).reshape(-1)
    cp = np.cos(p)
    return np.stack([cp * np.cos(y), cp * np.sin(y), np.sin(p)], axis=1)


def mesh_bounds_xy(mesh: trimesh.Trimesh) -> tuple[float, float, float, float]:
    """(xmin, ymin, xmax, ymax) of the mesh's vertices used by faces, metres."""
    v = np.asarray(mesh.vertices)[np.unique(np.asarray(mesh.faces).reshape(-1))]
    lo = v.min(axis=0)
    hi = v.max(axis=0)
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def estimate_floor_z(
    mesh: trimesh.Trimesh, bin_m: float = 0.02, min_normal_z: float = 0.9, lowest_share: float = 0.5
) -> float:
    """Height of the floor: the dominant up-facing surface.

    Up-facing faces (normal z >= ``min_normal_z``) are binned by height, weighted by area. The
    floor is the lowest bin holding at least ``lowest_share`` of the largest bin's area (so a big
    table top in a partial scan does not win over the floor), refined to the area-weighted mean
    height of that bin and its neighbours.
    """
    tri = np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces, dtype=np.int64)]
    with np.errstate(invalid="ignore", over="ignore"):
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area2 = np.linalg.norm(n, axis=1)
        ok = np.isfinite(area2) & (area2 > 0)
        nz = np.divide(n[:, 2], area2, out=np.zeros(len(n)), where=ok)
    up = ok & (nz >= min_normal_z)
    if not up.any():
        name = mesh.metadata.get("file_name")
        raise InputError(
            f"{name + ': ' if name else ''}cannot find a floor: the mesh has no up-facing "
            "surface (is its up axis right? see --up, or give --floor)"
        )
    z = tri[up, :, 2].mean(axis=1)
    w = area2[up]
    lo = float(z.min())
    idx = np.floor((z - lo) / bin_m).astype(np.int64)
    # occupied bins only (a mesh spanning kilometres must not allocate a bin per 2 cm)
    bins, inverse = np.unique(idx, return_inverse=True)
    hist = np.bincount(inverse.reshape(-1), weights=w)
    strong = bins[hist >= lowest_share * hist.max()]
    b = int(strong[0])
    sel = np.abs(idx - b) <= 1
    return float(np.average(z[sel], weights=w[sel]))
