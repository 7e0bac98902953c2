"""Fuzz targets, one per reader the command line reaches, shared by the hypothesis tests in this
folder and by ``bench/fuzz.py``.

A target is a set of seed inputs (cut from the real files in ``../shared/datasets`` where they
exist, written here otherwise) and the library entry point the CLI command calls on them. A
:class:`Case` is the files of one input; :func:`mutate` derives a new case from a seed (byte
flips, header fields set to extreme integers, numbers replaced by extreme values, lines
duplicated or cut, compressed members re-packed after a text mutation, or plain junk).
:func:`classify` sorts what happened: returned, refused with augmap's own error (the wanted
outcome for bad input), or escaped with anything else (a crash, with a signature naming where).
"""

from __future__ import annotations

import bz2
import contextlib
import gzip
import io
import json
import random
import struct
import traceback
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from augmap.datasets import datasets_dir
from augmap.errors import AugmapError


@dataclass(frozen=True)
class Case:
    """One input: its files (name -> bytes) and the one the entry point is given.

    Attributes:
        files: every file of the input (written side by side in one folder).
        main: the file named on the command line.
        mutable: the files mutations may change.
        label: where the case came from (seed name and the mutations applied).
    """

    files: dict[str, bytes]
    main: str
    mutable: tuple[str, ...]
    label: str = ""

    def write(self, folder: Path) -> Path:
        folder.mkdir(parents=True, exist_ok=True)
        for name, data in self.files.items():
            (folder / name).write_bytes(data)
        return folder / self.main


@dataclass(frozen=True)
class Target:
    """A reader: its seeds and its entry point (called with the main file's path)."""

    name: str
    seeds: Callable[[Path | None], list[Case]]
    run: Callable[[Path], Any]
    cli: Callable[[Path, Path], list[str]] | None = None  # (main file, out dir) -> argv
    note: str = ""
    weight_text: float = 0.5  # share of text-level mutations


# ------------------------------------------------------------------------------------------------
# mutation

INTERESTING_NUMBERS = (
    "nan",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "1e-308",
    "0",
    "-0",
    "-1",
    "1e6",
    "1e9",
    "65535",
    "2147483647",
    "2147483648",
    "4294967296",
    "9223372036854775807",
    "18446744073709551616",
    "99999999999999999999999999",
    "1e400",
    "-2.5e-324",
    "0x10",
    "1_000",
    "",
    "٣",
)
INTERESTING_INTS = (0, 1, 0x7F, 0x80, 0xFF, 0x7FFF, 0xFFFF, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF)


def _number_spans(text: str) -> list[tuple[int, int]]:
    spans = []
    i, n = 0, len(text)
    while i < n:
        if text[i].isdigit() or (text[i] in "-." and i + 1 < n and text[i + 1].isdigit()):
            j = i + 1
            while j < n and (text[j].isdigit() or text[j] in ".eE-+"):
                j += 1
            spans.append((i, j))
            i = j
        else:
            i += 1
    return spans


def mutate_text(data: bytes, rng: random.Random) -> bytes:
    """One structured change to text: a number, a line, a token."""
    text = data.decode("latin-1")
    lines = text.split("\n")
    op = rng.randrange(8)
    if op <= 2:  # replace a number (most changes that matter to a parser)
        spans = _number_spans(text)
        if spans:
            a, b = spans[rng.randrange(len(spans))]
            value = rng.choice(INTERESTING_NUMBERS) if op < 2 else str(rng.randint(-9, 10**6))
            return (text[:a] + value + text[b:]).encode("latin-1", errors="replace")
    if op == 3 and lines:  # duplicate a line many times
        k = rng.randrange(len(lines))
        lines[k:k] = [lines[k]] * rng.choice((1, 2, 10, 200))
    elif op == 4 and lines:  # drop a line
        del lines[rng.randrange(len(lines))]
    elif op == 5 and lines:  # drop or duplicate a token in a line
        k = rng.randrange(len(lines))
        tok = lines[k].split(" ")
        if tok:
            j = rng.randrange(len(tok))
            if rng.random() < 0.5:
                del tok[j]
            else:
                tok.insert(j, tok[j])
            lines[k] = " ".join(tok)
    elif op == 6 and lines:  # junk token
        k = rng.randrange(len(lines))
        junk = rng.choice(
            (
                "[",
                "]",
                "{",
                "}",
                ":",
                "- ",
                "&a",
                "*a",
                "!!python/object",
                "\t",
                "#",
                "\x00",
                "\udcff",
                "é",
                "\\",
                '"',
                "'",
                "%",
                "|",
                "? ",
                "~",
                "\r",
            )
        )
        pos = rng.randrange(len(lines[k]) + 1)
        lines[k] = lines[k][:pos] + junk + lines[k][pos:]
    elif lines:  # swap two lines
        a, b = rng.randrange(len(lines)), rng.randrange(len(lines))
        lines[a], lines[b] = lines[b], lines[a]
    return "\n".join(lines).encode("latin-1", errors="replace")


def mutate_bytes(data: bytes, rng: random.Random) -> bytes:
    """One change to raw bytes: bits, bytes, header integers, cuts, copies."""
    b = bytearray(data)
    n = len(b)
    op = rng.randrange(9)
    if n == 0:
        return bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 64)))
    pos = rng.randrange(n)
    if op == 0:
        b[pos] ^= 1 << rng.randrange(8)
    elif op == 1:
        b[pos] = rng.choice((0, 0xFF, 0x7F, 0x80, rng.getrandbits(8)))
    elif op in (2, 3):  # an integer field near the start or the end (headers, directories)
        where = rng.randrange(min(n, 96)) if op == 2 else max(0, n - 1 - rng.randrange(min(n, 96)))
        fmt = rng.choice(("<I", ">I", "<H", ">H", "<Q"))
        size = struct.calcsize(fmt)
        v = rng.choice(INTERESTING_INTS) & ((1 << (8 * size)) - 1)
        b[where : where + size] = struct.pack(fmt, v)
    elif op == 4:
        del b[pos : pos + rng.choice((1, 4, 64, 4096))]
    elif op == 5:
        b[pos:pos] = bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 16)))
    elif op == 6:
        k = rng.randrange(1, min(n, 512) + 1)
        chunk = bytes(b[pos : pos + k])
        b[rng.randrange(n) : 0] = chunk * rng.choice((1, 2, 16))
    elif op == 7:
        del b[pos:]
    else:
        b[pos : pos + 8] = bytes(rng.getrandbits(8) for _ in range(8))
    return bytes(b)


def _codec(data: bytes) -> str:
    if data[:2] == b"\x1f\x8b":
        return "gz"
    if data[:3] == b"BZh":
        return "bz2"
    if data[:4] == b"PK\x03\x04":
        return "zip"
    return ""


def _repack(data: bytes, rng: random.Random) -> bytes:
    """Decompress, mutate the text inside, compress again (the parser then sees the change)."""
    kind = _codec(data)
    if kind == "gz":
        return gzip.compress(mutate_text(gzip.decompress(data), rng), mtime=0)
    if kind == "bz2":
        return bz2.compress(mutate_text(bz2.decompress(data), rng))
    if kind == "zip":
        src = zipfile.ZipFile(io.BytesIO(data))
        out = io.BytesIO()
        methods = (zipfile.ZIP_DEFLATED, zipfile.ZIP_STORED, zipfile.ZIP_BZIP2, zipfile.ZIP_LZMA)
        with zipfile.ZipFile(out, "w", rng.choice(methods)) as z:
            names = src.namelist()
            victim = rng.randrange(len(names)) if names else -1
            for i, name in enumerate(names):
                body = src.read(name)
                if i == victim:
                    body = mutate_text(body, rng)
                z.writestr(name, body)
        return out.getvalue()
    return mutate_text(data, rng)


def junk(rng: random.Random) -> bytes:
    """Generated input with no seed: empty, random bytes, or random tokens."""
    k = rng.randrange(4)
    if k == 0:
        return b""
    if k == 1:
        return bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 2048)))
    toks = [
        rng.choice((*INTERESTING_NUMBERS, "a", ":", "[", "]", "\n", " ", "-", "#"))
        for _ in range(rng.randrange(1, 200))
    ]
    return " ".join(toks).encode("utf-8", errors="replace")


def mutate(case: Case, rng: random.Random, text_share: float = 0.5) -> Case:
    """A mutated copy of ``case`` (1-4 changes to one of its mutable files, or junk)."""
    name = rng.choice(case.mutable)
    data = case.files[name]
    ops = []
    if rng.random() < 0.06:
        data = junk(rng)
        ops.append("junk")
    else:
        for _ in range(rng.choice((1, 1, 1, 2, 2, 3, 4))):
            r = rng.random()
            try:
                if r < text_share:
                    data = _repack(data, rng) if _codec(data) else mutate_text(data, rng)
                    ops.append("text")
                else:
                    data = mutate_bytes(data, rng)
                    ops.append("bytes")
            except Exception:  # an earlier change broke the container: mutate its bytes
                data = mutate_bytes(data, rng)
                ops.append("bytes")
    files = dict(case.files)
    files[name] = data
    return replace(case, files=files, label=f"{case.label} {name}:{'+'.join(ops)}")


# ------------------------------------------------------------------------------------------------
# outcomes


@dataclass(frozen=True)
class Outcome:
    kind: str  # ok | refused | crash | memory
    signature: str = ""
    message: str = ""


def classify(fn: Callable[[], Any]) -> Outcome:
    """Run ``fn``: ok, refused (augmap's own error), memory (MemoryError) or crash (anything
    else, with a signature: the exception type and the deepest augmap frame)."""
    try:
        fn()
    except AugmapError as e:
        return Outcome("refused", "", str(e))
    except MemoryError as e:
        return Outcome("memory", _signature(e), str(e)[:300])
    except RecursionError as e:
        return Outcome("crash", _signature(e), "RecursionError")
    except Exception as e:
        return Outcome("crash", _signature(e), f"{type(e).__name__}: {e}"[:300])
    return Outcome("ok")


def _signature(e: BaseException) -> str:
    frames = traceback.extract_tb(e.__traceback__)
    ours = [f for f in frames if "/augmap/" in f.filename.replace("\\", "/")]
    where = ours[-1] if ours else (frames[-1] if frames else None)
    last = frames[-1] if frames else None

    def fmt(f: traceback.FrameSummary | None) -> str:
        if f is None:
            return "?"
        parts = f.filename.replace("\\", "/").split("/")
        short = "/".join(parts[-3:]) if "augmap" in parts else "/".join(parts[-2:])
        return f"{short}:{f.lineno}:{f.name}"

    return f"{type(e).__name__} @ {fmt(where)} <- {fmt(last)}"


# ------------------------------------------------------------------------------------------------
# seeds


def _ds(root: Path | None, *parts: str) -> Path | None:
    if root is None:
        return None
    p = root.joinpath(*parts)
    return p if p.exists() else None


def _head_lines(path: Path, n: int) -> bytes:
    opener: Any = bz2.open if path.suffix == ".bz2" else open
    out = []
    with opener(path, "rb") as f:
        for _ in range(n):
            line = f.readline()
            if not line:
                break
            out.append(line)
    return b"".join(out)


def _synthetic_log(n: int = 40) -> bytes:
    rng = np.random.default_rng(0)
    lines = ["PARAM laser_front_laser_max_range 81.9 nohost 0"]
    for i in range(n):
        r = " ".join(f"{v:.2f}" for v in 2.0 + rng.random(180))
        x = 0.05 * i
        lines.append(f"ODOM {x:.6f} 0.000000 0.000000 0.1 0 0 {100 + i * 0.1:.6f} nohost 0")
        lines.append(
            f"FLASER 180 {r} {x:.6f} 0.000000 0.000000 {x:.6f} 0.000000 0.000000 "
            f"{100 + i * 0.1:.6f} nohost 0"
        )
    return ("\n".join(lines) + "\n").encode()


def carmen_seeds(root: Path | None) -> list[Case]:
    texts: list[tuple[str, bytes]] = [("synthetic", _synthetic_log())]
    for name, parts in (
        ("intel", ("slam", "intel", "intel.clf.bz2")),
        ("aces", ("slam", "aces", "aces.clf.bz2")),
        ("fr-clinic", ("slam", "fr-clinic", "fr-clinic_robotlaser.clf.bz2")),
    ):
        p = _ds(root, *parts)
        if p is not None:
            texts.append((name, _head_lines(p, 120)))
    cases = []
    for name, text in texts:
        cases.append(Case({"log.clf": text}, "log.clf", ("log.clf",), name))
        cases.append(
            Case(
                {"log.clf.gz": gzip.compress(text, mtime=0)},
                "log.clf.gz",
                ("log.clf.gz",),
                f"{name}.gz",
            )
        )
        cases.append(
            Case(
                {"log.clf.bz2": bz2.compress(text)}, "log.clf.bz2", ("log.clf.bz2",), f"{name}.bz2"
            )
        )
    return cases


def run_carmen(p: Path) -> None:
    from augmap.slam.logs import read_carmen

    with contextlib.suppress(AugmapError):
        read_carmen(p)
    read_carmen(p, skip_bad_lines=True)


def run_carmen_slam(p: Path) -> None:
    from augmap.slam.config import SlamConfig
    from augmap.slam.logs import read_carmen
    from augmap.slam.run import run_mapper

    log = read_carmen(p, skip_bad_lines=True)
    mapper, _ = run_mapper(log.scans[:8], SlamConfig().replace(loop_enabled=False))
    mapper.occupancy()


def bag_seeds(root: Path | None) -> list[Case]:
    from rosbags.rosbag1 import Reader, Writer

    cases = []
    for name in ("aces.clf2bag.bag", "intel.clf2bag.bag"):
        src = _ds(root, "slam", "bags", name)
        if src is None:
            continue
        tmp = Path(_tmpdir()) / f"seed-{name}"
        tmp.unlink(missing_ok=True)
        counts: dict[str, int] = {}
        with Reader(src) as r, Writer(tmp) as w:
            conns = {}
            for c in r.connections:
                conns[c.id] = w.add_connection(
                    c.topic,
                    c.msgtype,
                    msgdef=c.msgdef.data,
                    md5sum=c.digest,
                    callerid=c.ext.callerid,  # type: ignore[union-attr]
                    latching=c.ext.latching,  # type: ignore[union-attr]
                )
            for c, t, raw in r.messages():
                if counts.get(c.topic, 0) < 12:
                    counts[c.topic] = counts.get(c.topic, 0) + 1
                    w.write(conns[c.id], t, raw)
        cases.append(Case({"log.bag": tmp.read_bytes()}, "log.bag", ("log.bag",), name))
        mcap = _to_mcap(tmp)
        if mcap is not None:
            cases.append(Case({"log.mcap": mcap}, "log.mcap", ("log.mcap",), f"{name}.mcap"))
        tmp.unlink()
    return cases


def _to_mcap(bag: Path) -> bytes | None:
    """The same messages as a ROS 2 MCAP file (read bare, through its embedded schemas)."""
    import shutil

    from rosbags.convert import convert
    from rosbags.typesys import Stores, get_typestore

    out = bag.parent / f"{bag.stem}-mcap"
    shutil.rmtree(out, ignore_errors=True)
    try:
        convert(
            [bag],
            out,
            "mcap",
            8,
            None,
            "file",
            get_typestore(Stores.ROS1_NOETIC),
            get_typestore(Stores.ROS2_HUMBLE),
            [],
            [],
            [],
            [],
        )
        files = sorted(out.glob("*.mcap"))
        return files[0].read_bytes() if files else None
    except Exception:  # an older rosbags without MCAP output: ROS 1 seeds only
        return None
    finally:
        shutil.rmtree(out, ignore_errors=True)


def run_bag(p: Path) -> None:
    from augmap.slam.bags import read_bag

    read_bag(p)


_TMP: list[str] = []


def _tmpdir() -> str:
    import tempfile

    if not _TMP:
        _TMP.append(tempfile.mkdtemp(prefix="augmap-fuzz-"))
    return _TMP[0]


MAP_YAML = (
    "image: {image}\nmode: {mode}\nresolution: 0.05\norigin: [-1.5, -2.0, 0.0]\nnegate: {neg}\n"
    "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
)


def _png(arr: np.ndarray, mode: str) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(arr, mode=mode).save(buf, format="PNG")
    return buf.getvalue()


def map_seeds(root: Path | None) -> list[Case]:
    from PIL import Image

    grids: list[tuple[str, np.ndarray]] = []
    for name, parts in (
        ("willow", ("maps", "willow_garage", "willow-2010-02-18-0.10.pgm")),
        ("hbrs", ("maps", "hbrs_brsu_c069", "map.pgm")),
    ):
        p = _ds(root, *parts)
        if p is not None:
            a = np.asarray(Image.open(p).convert("L"))
            h, w = a.shape
            grids.append(
                (name, np.ascontiguousarray(a[h // 3 : h // 3 + 96, w // 3 : w // 3 + 128]))
            )
    if not grids:
        rng = np.random.default_rng(1)
        grids.append(("synthetic", rng.choice(np.array([0, 205, 254], np.uint8), (64, 80))))
    cases = []
    for name, a in grids:
        pgm = b"P5\n# cut from a real map\n%d %d\n255\n" % (a.shape[1], a.shape[0]) + a.tobytes()
        variants = [
            ("map.pgm", pgm, "trinary", 0),
            ("map.png", _png(a, "L"), "scale", 0),
            (
                "map.png",
                _png(np.dstack([a, np.where(a == 205, 0, 255).astype(np.uint8)]), "LA"),
                "scale",
                0,
            ),
            ("map.png", _png(np.dstack([a, a, a]), "RGB"), "raw", 1),
        ]
        for image, data, mode, neg in variants:
            yaml = MAP_YAML.format(image=image, mode=mode, neg=neg).encode()
            cases.append(
                Case(
                    {"map.yaml": yaml, image: data},
                    "map.yaml",
                    ("map.yaml", image),
                    f"{name}-{image}-{mode}",
                )
            )
    return cases


def run_map(p: Path) -> None:
    from augmap.grid.mapio import read_map

    read_map(p).counts()


def mesh_seeds(root: Path | None) -> list[Case]:
    import trimesh

    src = _ds(root, "meshes", "copyroom", "copyroom_c2000_opt.ply")
    if src is not None:
        full = trimesh.load(src, process=False)
        # the scan is not gravity-aligned: turn its measured up vector (SOURCES.md) to +z
        up = np.array([-0.005, -0.804, -0.595])
        rot = trimesh.geometry.align_vectors(up / np.linalg.norm(up), [0.0, 0.0, 1.0])
        faces = np.asarray(full.faces)[:400]
        used, inv = np.unique(faces, return_inverse=True)
        v = np.asarray(full.vertices)[used] @ rot[:3, :3].T
        m = trimesh.Trimesh(v, inv.reshape(-1, 3), process=False)
        name = "copyroom"
    else:
        m = trimesh.creation.box((2.0, 1.5, 1.0))
        name = "box"
    cases = []
    kinds: list[tuple[str, dict[str, str]]] = [
        (".obj", {}),
        (".ply", {"encoding": "binary"}),
        (".ply", {"encoding": "ascii"}),
        (".glb", {}),
        (".stl", {}),
    ]
    for suffix, kw in kinds:
        data = m.export(file_type=suffix[1:], **kw)
        if isinstance(data, str):
            data = data.encode()
        label = f"{name}{suffix}{kw.get('encoding', '')}"
        cases.append(Case({f"mesh{suffix}": data}, f"mesh{suffix}", (f"mesh{suffix}",), label))
    return cases


def run_mesh(p: Path) -> None:
    from augmap.hmd.mesh import load_mesh_with_report
    from augmap.hmd.project import grid_for_mesh, project_mesh
    from augmap.hmd.sensor import HmdSensorConfig

    mesh, _ = load_mesh_with_report(p)
    spec = grid_for_mesh(mesh, 0.05)
    project_mesh(mesh, spec, "full", HmdSensorConfig())


def pose_seeds(root: Path | None) -> list[Case]:
    entries: list[tuple[str, bytes]] = []
    src = _ds(root, "meshes", "copyroom", "copyroom_gt_poses.zip")
    if src is not None:
        with zipfile.ZipFile(src) as z:
            names = sorted(n for n in z.namelist() if n.endswith(".pose.txt"))
            for n in names[1640:1660]:  # includes the real malformed frame-001655
                entries.append((n, z.read(n)))
    else:
        for i in range(6):
            m = np.eye(4)
            m[0, 3] = 0.1 * i
            entries.append(
                (
                    f"frame-{i:06d}.pose.txt",
                    "\n".join(" ".join(f"{v:.6f}" for v in row) for row in m).encode(),
                )
            )
    cases = []
    for method in (zipfile.ZIP_DEFLATED, zipfile.ZIP_STORED, zipfile.ZIP_BZIP2, zipfile.ZIP_LZMA):
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", method) as z:
            for n, data in entries:
                z.writestr(n, data)
        cases.append(
            Case({"poses.zip": buf.getvalue()}, "poses.zip", ("poses.zip",), f"zip{method}")
        )
    tum = []
    from augmap.geometry import matrix_to_quat

    for i, (_n, data) in enumerate(entries):
        try:
            m = np.array(data.split(), dtype=float).reshape(4, 4)
            q = matrix_to_quat(m[:3, :3])
        except ValueError:
            continue
        tum.append(
            f"{i * 0.1:.6f} {m[0, 3]:.6f} {m[1, 3]:.6f} {m[2, 3]:.6f} "
            + " ".join(f"{v:.9f}" for v in q)
        )
    cases.append(
        Case({"poses.txt": ("\n".join(tum) + "\n").encode()}, "poses.txt", ("poses.txt",), "tum")
    )
    return cases


def run_poses(p: Path) -> None:
    from augmap.hmd.poses import read_poses, transform_poses

    s = read_poses(p)
    if len(s):
        transform_poses(np.eye(4), s.poses)


def relation_seeds(root: Path | None) -> list[Case]:
    log = _ds(root, "slam", "intel", "intel.clf.bz2")
    rel = _ds(root, "slam", "intel", "intel.relations")
    if log is not None and rel is not None:
        stamps = []
        traj = []
        for line in _head_lines(log, 900).decode().splitlines():
            t = line.split()
            if t and t[0] == "FLASER":
                n = int(t[1])
                x, y, th, stamp = t[2 + n + 3], t[2 + n + 4], t[2 + n + 5], t[2 + n + 6]
                q = (0.0, 0.0, np.sin(float(th) / 2), np.cos(float(th) / 2))
                traj.append(f"{stamp} {x} {y} 0 " + " ".join(f"{v:.9f}" for v in q))
                stamps.append(stamp)
        keep = set(stamps)
        rels = [
            ln
            for ln in rel.read_text().splitlines()
            if ln.split()[:1] and ln.split()[0] in keep and ln.split()[1] in keep
        ][:80]
        name = "intel"
    else:
        traj = [f"{i}.000000 {0.1 * i} 0 0 0 0 0 1" for i in range(20)]
        rels = [f"{i}.000000 {i + 1}.000000 0.1 0 0 0 0 0" for i in range(19)]
        name = "synthetic"
    files = {
        "traj.txt": ("\n".join(traj) + "\n").encode(),
        "rel.relations": ("\n".join(rels) + "\n").encode(),
    }
    return [Case(files, "rel.relations", ("traj.txt", "rel.relations"), name)]


def run_relations(p: Path) -> None:
    from augmap.slam.evaluate import evaluate_relations, read_relations, read_tum

    evaluate_relations(read_tum(p.parent / "traj.txt"), read_relations(p))


def world_seeds(root: Path | None) -> list[Case]:
    import trimesh

    from augmap.sim.scenarios import builtin_path

    classroom = builtin_path("classroom").read_bytes()
    small = (
        b"format: 1\nname: small\nroom: {size: [4.0, 3.0], height: 2.5, doors: [{wall: west, "
        b"at: 1.5, width: 0.8}]}\nobjects:\n  - {id: m1, class: thing, shape: mesh, file: "
        b"thing.obj, pose: [3.0, 2.0, 0.0], scale: 0.5}\n  - {id: t1, class: table, shape: "
        b"table, pose: [1.5, 1.0, 0.3], size: [1.0, 0.6, 0.75]}\npeople:\n  - {id: p1, path: "
        b"[[0.5, 0.5], [3.5, 2.5]], speed: 1.0, mode: pingpong}\nchanges:\n  - {time: 5, action:"
        b" move, object: t1, pose: [2.0, 1.5, 0.0]}\nrobot: {start: [0.5, 0.5, 0.0], radius: "
        b"0.2, explore: [[1, 1], [3, 2]], patrol: [[1, 1], [3, 2]]}\nhmd: {path: [[1, 1], "
        b"[2, 2]], speed: 0.7}\nedits:\n  - {op: line, action: occupy, points: [[1, 2], [2, 2]]"
        b", thickness: 0.05, time: 3}\n"
    )
    thing = trimesh.creation.box((0.4, 0.3, 0.5)).export(file_type="obj").encode()
    return [
        Case({"world.yaml": classroom}, "world.yaml", ("world.yaml",), "classroom"),
        Case(
            {"world.yaml": small, "thing.obj": thing},
            "world.yaml",
            ("world.yaml", "thing.obj"),
            "small",
        ),
    ]


def run_world(p: Path) -> None:
    from augmap.sim.world import load_world

    w = load_world(p)
    w.ground_truth(w.grid_spec(0.05))


def frame_seeds(root: Path | None) -> list[Case]:
    d = _ds(root, "rgbd", "7scenes-redkitchen")
    files: dict[str, bytes] = {}
    if d is not None:
        for f in sorted((d / "frames").iterdir())[:3]:
            files[f.name] = f.read_bytes()
        files["camera-intrinsics.txt"] = (d / "camera-intrinsics.txt").read_bytes()
        files["gravity-direction.txt"] = (d / "gravity-direction.txt").read_bytes()
        name = "7scenes"
    else:
        import cv2

        depth = (np.full((48, 64), 1500, np.uint16)).copy()
        ok, png = cv2.imencode(".png", depth)
        assert ok
        files["frame-000000.depth.png"] = png.tobytes()
        files["frame-000000.pose.txt"] = b"1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n"
        files["camera-intrinsics.txt"] = b"58.5 0 32\n0 58.5 24\n0 0 1\n"
        files["gravity-direction.txt"] = b"0 1 0\n"
        name = "synthetic"
    files["intrinsics.yaml"] = (
        b"fx: 585.0\nfy: 585.0\ncx: 320.0\ncy: 240.0\nwidth: 640\nheight: 480\n"
    )
    mutable = tuple(n for n in files if not n.endswith(".jpg")) + tuple(
        n for n in files if n.endswith(".jpg")
    )
    return [Case(files, "camera-intrinsics.txt", mutable, name)]


def run_frames(p: Path) -> None:
    from augmap.semantic.camera import Intrinsics
    from augmap.semantic.frames import list_frames, read_color, read_depth, read_gravity, read_pose

    d = p.parent
    files = list_frames(d)
    Intrinsics.from_file(d / "camera-intrinsics.txt", 640, 480)
    Intrinsics.from_file(d / "intrinsics.yaml")
    read_gravity(d / "gravity-direction.txt")
    for f in files:
        read_depth(f.depth)
        read_pose(f.pose)
        if f.color is not None:
            read_color(f.color)


EDITS_SEED = {
    "edits": [
        {"op": "cells", "action": "occupy", "points": [[0.3, 0.3], [0.35, 0.3]]},
        {
            "op": "stroke",
            "action": "free",
            "points": [[0.0, 0.0], [0.4, 0.2], [0.5, 0.4]],
            "width": 0.2,
            "author": "fuzz",
        },
        {"op": "line", "action": "occupy", "points": [[-0.5, 0.4], [0.5, 0.4]], "thickness": 0.05},
        {"op": "polygon", "action": "keepout", "points": [[0, 0], [0.4, 0], [0.4, 0.3], [0, 0.3]]},
        {"op": "rectangle", "action": "unknown", "points": [[-0.5, -0.5], [-0.1, -0.2]]},
        {"op": "circle", "action": "clear", "center": [0.2, -0.2], "radius": 0.2},
    ]
}  # inside every seed map (x -1..1, y -0.75..0.75 and larger)


def edit_seeds(root: Path | None) -> list[Case]:
    rng = np.random.default_rng(2)
    a = rng.choice(np.array([0, 205, 254], np.uint8), (80, 100))
    pgm = b"P5\n%d %d\n255\n" % (a.shape[1], a.shape[0]) + a.tobytes()
    yaml = MAP_YAML.format(image="robot.pgm", mode="trinary", neg=0).encode()
    from augmap.edits.ops import parse_edits

    seed = json.loads(json.dumps(EDITS_SEED))
    try:
        parse_edits(seed)
    except AugmapError:  # the edit format moved on: keep the ops the reader accepts
        kept = []
        for e in seed["edits"]:
            try:
                parse_edits([e])
                kept.append(e)
            except AugmapError:
                pass
        seed = {"edits": kept}
    text = json.dumps(seed, indent=1).encode()
    return [
        Case(
            {"edits.json": text, "robot.yaml": yaml, "robot.pgm": pgm},
            "edits.json",
            ("edits.json",),
            "all-ops",
        )
    ]


def run_edits(p: Path) -> None:
    from augmap.edits.ops import load_edits_file
    from augmap.grid.mapio import read_map
    from augmap.session import Session

    m = read_map(p.parent / "robot.yaml")
    parsed = load_edits_file(p)
    s = Session(m.spec)
    s.set_robot_map(m.data)
    if parsed:
        s.apply_edits(parsed, author="fuzz")
    s.costmap()


def session_seeds(root: Path | None) -> list[Case]:
    from augmap.edits.ops import parse_edits
    from augmap.grid.spec import GridSpec
    from augmap.session import Session

    tmp = Path(_tmpdir()) / "seed-session.sqlite"
    for suffix in ("", "-wal", "-shm"):
        Path(str(tmp) + suffix).unlink(missing_ok=True)
    spec = GridSpec(0.05, 60, 40, (-1.5, -1.0, 0.0))
    s = Session(spec, db=tmp)
    rng = np.random.default_rng(3)
    s.set_robot_map(rng.choice(np.array([-1, 0, 100], np.int8), spec.shape))
    with contextlib.suppress(AugmapError):
        s.apply_edits(parse_edits(EDITS_SEED), author="fuzz")
    s.close()
    data = tmp.read_bytes()
    for suffix in ("", "-wal", "-shm"):
        Path(str(tmp) + suffix).unlink(missing_ok=True)
    return [Case({"session.sqlite": data}, "session.sqlite", ("session.sqlite",), "session")]


def run_session(p: Path) -> None:
    from augmap.session import Session

    s = Session.open(p)
    try:
        s.layer("augmented")
        s.costmap()
    finally:
        s.close()


def config_seeds(root: Path | None) -> list[Case]:
    from augmap.slam.config import SlamConfig

    text = SlamConfig().to_yaml().encode()
    short = b"resolution: 0.05\nmax_range: 20.0\nloop_enabled: false\nsubmap_scans: 40\n"
    return [
        Case({"slam.yaml": text}, "slam.yaml", ("slam.yaml",), "all settings"),
        Case({"slam.yaml": short}, "slam.yaml", ("slam.yaml",), "a few settings"),
    ]


def run_config(p: Path) -> None:
    from augmap.slam.config import SlamConfig

    SlamConfig.from_yaml(p)


def transform_seeds(root: Path | None) -> list[Case]:
    text = b"# map <- mesh\n0 -1 0 1.5\n1 0 0 -0.25\n0 0 1 0\n0 0 0 1\n"
    buf = io.BytesIO()
    np.save(buf, np.eye(4))
    return [
        Case({"transform.txt": text}, "transform.txt", ("transform.txt",), "text"),
        Case({"transform.npy": buf.getvalue()}, "transform.npy", ("transform.npy",), "npy"),
    ]


def run_transform(p: Path) -> None:
    from augmap.hmd.mesh import read_transform
    from augmap.semantic.frames import read_matrix

    read_transform(p)
    if p.suffix == ".txt":
        read_matrix(p, what="transform")


TARGETS: dict[str, Target] = {
    t.name: t
    for t in (
        Target("carmen", carmen_seeds, run_carmen, note="read_carmen, strict and skip_bad_lines"),
        Target("carmen_slam", carmen_seeds, run_carmen_slam, note="read_carmen + 8 scans of SLAM"),
        Target("bags", bag_seeds, run_bag, note="read_bag (ROS 1 bag, MCAP)", weight_text=0.0),
        Target("map", map_seeds, run_map, note="read_map (YAML + PGM/PNG)", weight_text=0.4),
        Target("mesh", mesh_seeds, run_mesh, note="load_mesh + full projection", weight_text=0.4),
        Target("poses", pose_seeds, run_poses, note="read_poses (zip, TUM)"),
        Target("relations", relation_seeds, run_relations, note="read_tum + read_relations"),
        Target("world", world_seeds, run_world, note="load_world + ground truth"),
        Target(
            "frames",
            frame_seeds,
            run_frames,
            note="frame folder + intrinsics + gravity",
            weight_text=0.4,
        ),
        Target("config", config_seeds, run_config, note="SlamConfig.from_yaml (--config)"),
        Target("transform", transform_seeds, run_transform, note="4x4 transform files"),
        Target("edits", edit_seeds, run_edits, note="load_edits_file + session edits"),
        Target("session", session_seeds, run_session, note="Session.open", weight_text=0.0),
    )
}


def build_seeds(root: Path | None = None) -> dict[str, list[Case]]:
    """Seeds of every target (from the datasets folder when present)."""
    root = datasets_dir() if root is None else root
    return {name: t.seeds(root) for name, t in TARGETS.items()}


@dataclass
class Tally:
    """Counts of one target's outcomes."""

    inputs: int = 0
    ok: int = 0
    refused: int = 0
    crashes: int = 0
    hangs: int = 0
    memory: int = 0
    died: int = 0
    signatures: dict[str, int] = field(default_factory=dict)
    examples: dict[str, str] = field(default_factory=dict)

    def add(self, kind: str, signature: str = "", example: str = "") -> None:
        self.inputs += 1
        if kind == "ok":
            self.ok += 1
        elif kind == "refused":
            self.refused += 1
        else:
            attr = {"crash": "crashes", "hang": "hangs", "memory": "memory", "died": "died"}[kind]
            setattr(self, attr, getattr(self, attr) + 1)
            sig = signature or kind
            self.signatures[sig] = self.signatures.get(sig, 0) + 1
            self.examples.setdefault(sig, example)
