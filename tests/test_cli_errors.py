"""Every command, fed a truncated, a wrong-type or an empty file in each file argument, ends with
exit code 2 and exactly one ``error:`` line, never a traceback.

One table: a row per (command, file argument), each file argument tried with three bad
variants of a small valid file of its kind (the other arguments get valid files). Commands that
would start a server or publish run in a subprocess with a timeout; the others in-process
through the console entry point.
"""

from __future__ import annotations

import bz2
import json
import re
import shutil
import subprocess
import sys
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from augmap.datasets import dataset_path
from augmap.grid.mapio import write_map
from augmap.grid.spec import GridSpec
from tests.fuzz.cli import run_cli
from tests.fuzz.targets import EDITS_SEED, _synthetic_log

PNG = (
    b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00\x00\x01\x00\x00\x00\x01\x08\x00\x00\x00\x00:~"
    b"\x9bU\x00\x00\x00\nIDATx\x9cc\xf8\x0f\x00\x01\x01\x01\x00\x18\xdd\x8d\xb0\x00\x00\x00\x00"
    b"IEND\xaeB`\x82"
)
POSE = b"1 0 0 0.5\n0 1 0 0.5\n0 0 1 1.2\n0 0 0 1\n"


@dataclass(frozen=True)
class Kind:
    """A file kind: how to write a valid one, and its bad variants (name -> path maker)."""

    make: Callable[[Path], Path]
    bad: dict[str, Callable[[Path, Path], Path]]  # variant -> (good path, scratch dir) -> path


def _map(d: Path) -> Path:
    rng = np.random.default_rng(0)
    data = rng.choice(np.array([-1, 0, 100], np.int8), (30, 40))
    data[10:20, 10:30] = 0
    return write_map(d / "map" / "map.yaml", data, GridSpec(0.05, 40, 30, (-1.0, -0.75, 0.0)))


def _copy_map(good: Path, d: Path) -> Path:
    dst = d / "badmap"
    shutil.copytree(good.parent, dst)
    return dst / good.name


def _truncated_image(good: Path, d: Path) -> Path:
    y = _copy_map(good, d)
    img = y.with_suffix(".pgm")
    img.write_bytes(img.read_bytes()[:10])  # cut inside the PGM header
    return y


def _truncated_yaml(good: Path, d: Path) -> Path:
    y = _copy_map(good, d)
    text = y.read_text()
    y.write_text(text[: text.index("origin") + 9])
    return y


def _image_as_yaml(good: Path, d: Path) -> Path:
    return good.with_suffix(".pgm")  # the image where the YAML belongs


def _empty(name: str) -> Callable[[Path, Path], Path]:
    def make(good: Path, d: Path) -> Path:
        p = d / name
        p.write_bytes(b"")
        return p

    return make


def _bytes(name: str, data: bytes) -> Callable[[Path, Path], Path]:
    def make(good: Path, d: Path) -> Path:
        p = d / name
        p.write_bytes(data)
        return p

    return make


def _cut(name: str, at: Callable[[bytes], int]) -> Callable[[Path, Path], Path]:
    def make(good: Path, d: Path) -> Path:
        data = good.read_bytes()
        p = d / name
        p.write_bytes(data[: at(data)])
        return p

    return make


def _mid_last_line(data: bytes) -> int:
    """Cut a text file in the middle of one of its lines (the line is left incomplete)."""
    lines = data.splitlines(keepends=True)
    k = max(1, len(lines) // 2)
    return sum(len(x) for x in lines[:k]) + len(lines[k]) // 2


def _write(name: str, data: bytes | str) -> Callable[[Path], Path]:
    def make(d: Path) -> Path:
        p = d / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data.encode() if isinstance(data, str) else data)
        return p

    return make


def _log(d: Path) -> Path:
    return _write("log.clf", _synthetic_log(30))(d)


def _bz2_cut(good: Path, d: Path) -> Path:
    data = bz2.compress(good.read_bytes())
    p = d / "log.clf.bz2"
    p.write_bytes(data[: len(data) // 2])  # a truncated .clf.bz2
    return p


def _traj_and_rel() -> tuple[str, str]:
    traj = [f"{100 + i}.000000 {0.1 * i:.6f} 0.000000 0 0 0 0 1" for i in range(20)]
    rel = [f"{100 + i}.000000 {101 + i}.000000 0.1 0 0 0 0 0" for i in range(19)]
    return "\n".join(traj) + "\n", "\n".join(rel) + "\n"


def _mesh(d: Path) -> Path:
    import trimesh

    m = trimesh.creation.box((2.0, 1.5, 1.0))
    m.apply_translation((0.0, 0.0, 0.5))
    floor = trimesh.creation.box((4.0, 3.0, 0.02))
    p = d / "mesh.ply"
    trimesh.util.concatenate([m, floor]).export(p, file_type="ply", encoding="binary")
    return p


def _poses(d: Path) -> Path:
    p = d / "poses.zip"
    with zipfile.ZipFile(p, "w", zipfile.ZIP_DEFLATED) as z:
        for i in range(3):
            z.writestr(f"frame-{i:06d}.pose.txt", POSE)
    return p


def _frames(d: Path) -> Path:
    import cv2

    f = d / "frames"
    f.mkdir()
    depth = np.full((48, 64), 1500, np.uint16)
    depth[:, :20] = 2500
    cv2.imwrite(str(f / "frame-000000.depth.png"), depth)
    (f / "frame-000000.pose.txt").write_bytes(b"1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    (f / "camera-intrinsics.txt").write_text("58.5 0 32\n0 58.5 24\n0 0 1\n")
    (f / "gravity-direction.txt").write_text("0 1 0\n")
    return f


def _frames_variant(change: Callable[[Path], None]) -> Callable[[Path, Path], Path]:
    def make(good: Path, d: Path) -> Path:
        dst = d / "badframes"
        shutil.copytree(good, dst)
        change(dst)
        return dst

    return make


def _truncate_file(name: str, n: int) -> Callable[[Path], None]:
    def change(folder: Path) -> None:
        p = folder / name
        p.write_bytes(p.read_bytes()[:n])

    return change


def _replace_file(name: str, data: bytes) -> Callable[[Path], None]:
    def change(folder: Path) -> None:
        (folder / name).write_bytes(data)

    return change


def _world(d: Path) -> Path:
    text = (
        "format: 1\nname: tiny\nroom: {size: [4.0, 3.0], height: 2.5}\nobjects:\n"
        "  - {id: t1, class: table, shape: table, pose: [2.0, 1.5, 0.0], size: [1.0, 0.6, 0.75]}"
        "\nrobot: {start: [0.5, 0.5, 0.0], radius: 0.2}\n"
    )
    return _write("world.yaml", text)(d)


def _db(d: Path) -> Path:
    from augmap.session import Session

    p = d / "session.sqlite"
    s = Session(GridSpec(0.05, 40, 30), db=p)
    s.set_robot_map(np.zeros((30, 40), np.int8))
    s.close()
    return p


def _onnx(d: Path) -> Path:
    import onnx
    from onnx import TensorProto, helper

    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, 8, 8])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 3, 8, 8])
    graph = helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "g", [x], [y])
    p = d / "model.onnx"
    onnx.save(helper.make_model(graph), p)
    return p


COCO = {
    "images": [{"id": 1, "file_name": "frame-000000.color.png", "width": 64, "height": 48}],
    "annotations": [
        {
            "id": 1,
            "image_id": 1,
            "category_id": 1,
            "segmentation": [[10, 10, 30, 10, 30, 30]],
            "bbox": [10, 10, 20, 20],
            "area": 200,
            "iscrowd": 0,
        }
    ],
    "categories": [{"id": 1, "name": "box"}],
}


def _half(data: bytes) -> int:
    return len(data) // 2


TRAJ, REL = _traj_and_rel()
KINDS: dict[str, Kind] = {
    "map": Kind(
        _map,
        {
            "truncated-image": _truncated_image,
            "truncated-yaml": _truncated_yaml,
            "wrong-type": _image_as_yaml,
            "empty": _empty("empty.yaml"),
        },
    ),
    "log": Kind(
        _log,
        {
            "truncated-bz2": _bz2_cut,
            "truncated": _cut("cut.clf", _mid_last_line),
            "wrong-type": _bytes("image.clf", PNG),
            "empty": _empty("empty.clf"),
        },
    ),
    "config": Kind(
        _write("slam.yaml", "resolution: 0.05\nmax_range: 20.0\n"),
        {
            "truncated": _cut("cut.yaml", lambda b: b.index(b"max_range") + 7),
            "wrong-type": _bytes("image.yaml", PNG),
        },  # an empty config is valid: every setting at its default
    ),
    "traj": Kind(
        _write("traj.txt", TRAJ),
        {
            "truncated": _cut("cut.txt", _mid_last_line),
            "wrong-type": _bytes("image.txt", PNG),
            "empty": _empty("empty.txt"),
        },
    ),
    "rel": Kind(
        _write("rel.relations", REL),
        {
            "truncated": _cut("cut.relations", _mid_last_line),
            "wrong-type": _bytes("map.relations", b"image: map.pgm\nresolution: 0.05\n"),
            "empty": _empty("empty.relations"),
        },
    ),
    "mesh": Kind(
        _mesh,
        {
            "truncated": _cut("cut.ply", _half),
            "wrong-type": _bytes("yaml.obj", b"image: map.pgm\nresolution: 0.05\n"),
            "empty": _empty("empty.obj"),
        },
    ),
    "poses": Kind(
        _poses,
        {
            "truncated": _cut("cut.zip", _half),
            "wrong-type": _bytes("image.zip", PNG),
            "empty": _empty("empty.zip"),
        },
    ),
    "transform": Kind(
        _write("transform.txt", "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n"),
        {
            "truncated": _cut("cut.txt", lambda b: 20),
            "wrong-type": _bytes("image.txt", PNG),
            "empty": _empty("empty.txt"),
        },
    ),
    "edits": Kind(
        _write("edits.json", json.dumps(EDITS_SEED)),
        {
            "truncated": _cut("cut.json", _half),
            "wrong-type": _bytes("image.json", PNG),
            "empty": _empty("empty.json"),
        },
    ),
    "objects": Kind(
        _write(
            "objects.json",
            json.dumps(
                {
                    "objects": [
                        {
                            "id": "o1",
                            "class_name": "box",
                            "polygon": [[0, 0], [0.4, 0], [0.4, 0.3]],
                            "action": "occupy",
                        }
                    ]
                }
            ),
        ),
        {
            "truncated": _cut("cut.json", _half),
            "wrong-type": _bytes("image.json", PNG),
            "empty": _empty("empty.json"),
        },
    ),
    "world": Kind(
        _world,
        {
            "truncated": _cut("cut.yaml", lambda b: b.index(b"objects") + 12),
            "wrong-type": _bytes("image.yaml", PNG),
            "empty": _empty("empty.yaml"),
        },
    ),
    "frames": Kind(
        _frames,
        {
            "truncated": _frames_variant(_truncate_file("frame-000000.depth.png", 60)),
            "wrong-type": _frames_variant(
                _replace_file("frame-000000.depth.png", b"image: map.pgm\n")
            ),
            "empty": _frames_variant(_replace_file("frame-000000.pose.txt", b"")),
        },
    ),
    "intrinsics": Kind(
        _write("intrinsics.txt", "58.5 0 32\n0 58.5 24\n0 0 1\n"),
        {
            "truncated": _cut("cut.txt", lambda b: 12),
            "wrong-type": _bytes("image.txt", PNG),
            "empty": _empty("empty.txt"),
        },
    ),
    "masks": Kind(
        _write("masks.json", json.dumps(COCO)),
        {
            "truncated": _cut("cut.json", _half),
            "wrong-type": _bytes("image.json", PNG),
            "empty": _empty("empty.json"),
        },
    ),
    "onnx": Kind(
        _onnx,
        {
            "truncated": _cut("cut.onnx", _half),
            "wrong-type": _bytes("image.onnx", PNG),
            "empty": _empty("empty.onnx"),
        },
    ),
    "db": Kind(
        _db,
        {
            "truncated": _cut("cut.sqlite", lambda b: 300),
            "wrong-type": _bytes("image.sqlite", PNG * 40),
        },  # an empty file is where a new session is created
    ),
}

KINDS["keepout"] = KINDS["map"]  # a keep-out filter mask is a map file

HMD = ["hmd", "project", "{mesh}", "--out", "{out}/hmd.yaml", "--quiet"]
SEM = ["semantic", "project", "--frames", "{frames}", "--out", "{out}", "--resolution", "0.05"]
MERGE = ["merge", "--robot", "{map}", "--out", "{out}"]
SLAM = ["slam", "{log}", "--out", "{out}", "--quiet", "--max-scans", "5", "--no-loop-closure"]
# (row id, argv template, the slot fed bad files, run in a subprocess)
ROWS: list[tuple[str, list[str], str, bool]] = [
    ("map-info", ["map", "info", "{map}"], "map", False),
    ("map-convert", ["map", "convert", "{map}", "{out}/o.yaml"], "map", False),
    ("map-show", ["map", "show", "{map}", "--out", "{out}/m.png"], "map", False),
    ("slam", SLAM, "log", False),
    ("slam-config", [*SLAM, "--config", "{config}"], "config", False),
    ("eval-relations-trajectory", ["eval", "relations", "{traj}", "{rel}"], "traj", False),
    ("eval-relations-relations", ["eval", "relations", "{traj}", "{rel}"], "rel", False),
    ("hmd-project", HMD, "mesh", False),
    ("hmd-project-map", [*HMD, "--map", "{map}"], "map", False),
    ("hmd-project-poses", [*HMD, "--poses", "{poses}", "--max-distance", "3"], "poses", False),
    ("hmd-project-transform", [*HMD, "--transform", "{transform}"], "transform", False),
    ("merge-robot", MERGE, "map", False),
    ("merge-hmd", [*MERGE, "--hmd", "{map}"], "map", False),
    ("merge-edits", [*MERGE, "--edits", "{edits}"], "edits", False),
    ("merge-objects", [*MERGE, "--objects", "{objects}"], "objects", False),
    (
        "plan",
        ["plan", "{map}", "--start", "-0.5,-0.5", "--goal", "0.5,0.2", "--out", "{out}/p.json"],
        "map",
        False,
    ),
    (
        "plan-keepout",
        [
            *["plan", "{map}", "--start", "-0.5,-0.5", "--goal", "0.5,0.2"],
            *["--out", "{out}/p.json", "--keepout", "{keepout}"],
        ],
        "keepout",
        False,
    ),
    ("semantic-project", SEM, "frames", False),
    ("semantic-project-map", [*SEM[:-2], "--map", "{map}"], "map", False),
    ("semantic-project-intrinsics", [*SEM, "--intrinsics", "{intrinsics}"], "intrinsics", False),
    ("semantic-project-transform", [*SEM, "--transform", "{transform}"], "transform", False),
    ("semantic-project-masks", [*SEM, "--masks", "{masks}"], "masks", False),
    ("semantic-project-poses", [*SEM, "--poses", "{traj}"], "traj", False),
    (
        "semantic-project-color-intrinsics",
        [*SEM, "--color-intrinsics", "{intrinsics}"],
        "intrinsics",
        False,
    ),
    (
        "semantic-project-color-from-depth",
        [*SEM, "--color-from-depth", "{transform}"],
        "transform",
        False,
    ),
    ("semantic-project-onnx", [*SEM, "--onnx", "{onnx}"], "onnx", False),
    (
        "demo-world",
        ["demo", "--world", "{world}", "--trials", "0", "--quiet", "--out", "{out}"],
        "world",
        False,
    ),
    ("serve-map", ["serve", "--map", "{map}", "--port", "{port}"], "map", True),
    ("serve-db", ["serve", "--db", "{db}", "--port", "{port}"], "db", True),
    ("replay", ["replay", "{log}", "--wait", "0", "--quiet"], "log", True),
]
CASES = [(rid, argv, slot, sub, v) for rid, argv, slot, sub in ROWS for v in KINDS[slot].bad]


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("good")
    return {name: k.make(d) for name, k in KINDS.items()}


@pytest.mark.parametrize(
    ("rid", "argv", "slot", "sub", "variant"),
    CASES,
    ids=[f"{rid}-{v}" for rid, _, _, _, v in CASES],
)
def test_bad_file_ends_in_one_error_line(
    rid: str,
    argv: list[str],
    slot: str,
    sub: bool,
    variant: str,
    good: dict[str, Path],
    tmp_path: Path,
) -> None:
    bad = KINDS[slot].bad[variant](good[slot], tmp_path)
    values = {k: str(v) for k, v in good.items()} | {slot: str(bad), "out": str(tmp_path / "o")}
    values["port"] = str(_free_port())
    args = [a.format(**values) for a in argv]
    if sub:
        r = subprocess.run(
            [sys.executable, "-m", "augmap.cli", *args],
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
            cwd=tmp_path,
        )
        code, err, out = r.returncode, r.stderr, r.stdout
    else:
        e = run_cli(args, cwd=tmp_path)
        code, err, out = e.code, e.stderr, e.stdout
    errors = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert code == 2 and len(errors) == 1 and "Traceback" not in err + out, (
        f"augmap {' '.join(args)}: exit {code}\nstderr: {err[-2000:]}\nstdout: {out[-500:]}"
    )
    assert (
        bad.name in errors[0]
        or bad.parent.name in errors[0]
        or any(p.name in errors[0] for p in bad.parent.iterdir())
    ), errors[0]


def test_valid_files_are_accepted(good: dict[str, Path], tmp_path: Path) -> None:
    """The table's valid files pass the readers (so a bad variant is what makes a row fail)."""
    e = run_cli(["map", "info", str(good["map"])])
    assert e.code == 0, e.describe()
    e = run_cli(["eval", "relations", str(good["traj"]), str(good["rel"]), "--json"])
    assert e.code in (0, 2) and "Traceback" not in e.stderr, e.describe()
    e = run_cli(
        [
            "hmd",
            "project",
            str(good["mesh"]),
            "--out",
            str(tmp_path / "h.yaml"),
            "--quiet",
            "--poses",
            str(good["poses"]),
            "--max-distance",
            "3",
            "--transform",
            str(good["transform"]),
        ]
    )
    assert e.code == 0, e.describe()
    e = run_cli(
        [
            *[
                a.replace("{map}", str(good["map"])).replace("{out}", str(tmp_path / "m"))
                for a in MERGE
            ],
            "--edits",
            str(good["edits"]),
            "--objects",
            str(good["objects"]),
        ]
    )
    assert e.code == 0, e.describe()
    e = run_cli(
        [
            "slam",
            str(good["log"]),
            "--out",
            str(tmp_path / "s"),
            "--quiet",
            "--config",
            str(good["config"]),
            "--max-scans",
            "5",
            "--no-loop-closure",
        ]
    )
    assert e.code == 0, e.describe()


#: text of a Python exception, a repr or an operator where a user expects a sentence
UNREADABLE = (
    "Traceback",
    "Error:",  # "ValueError: ..." or "[ONNXRuntimeError] : 7 : ..." passed through
    "Error -",  # zlib's "Error -3 while decompressing data"
    "codec can't",
    " != ",
    "field fields",
    "config: config",
    "<class ",
    "object at 0x",
    "(s) ",
)


#: an exception's class name ("[ONNXRuntimeError]"), "a" before a vowel ("a extrinsics file")
UNREADABLE_RE = re.compile(r"\w(Error|Exception)\b|\ba [aeio]\w")


def reads_as_a_sentence(msg: str) -> bool:
    """An ``error:`` line a user understands: no exception text, reprs or operators."""
    return (
        not any(u in msg for u in UNREADABLE)
        and UNREADABLE_RE.search(msg) is None
        and len(msg) < 500
    )


def test_table_messages_read_as_sentences(good: dict[str, Path], tmp_path: Path) -> None:
    """Every in-process row of the table, its message read once: no exception text passed on."""
    odd = []
    for i, (rid, argv, slot, sub, variant) in enumerate(CASES):
        if sub:
            continue
        d = tmp_path / str(i)
        d.mkdir()
        bad = KINDS[slot].bad[variant](good[slot], d)
        values = {k: str(v) for k, v in good.items()} | {slot: str(bad), "out": str(d / "o")}
        e = run_cli([a.format(**values) for a in argv], cwd=d)
        msg = e.error_lines[0] if e.error_lines else e.stderr
        if not reads_as_a_sentence(msg):
            odd.append(f"{rid}-{variant}: {msg}")
    assert not odd, "\n".join(odd)


def test_the_messages_that_read_oddly_now_read_as_sentences(tmp_path: Path) -> None:
    # a FLASER line whose reading count does not match its fields
    log = tmp_path / "log.clf"
    log.write_text("FLASER 188 1.0 2.0 3.0 0 0 0 0 0 0 1.000000 h 0\n")
    e = run_cli(["slam", str(log), "--out", str(tmp_path / "o"), "--quiet"])
    assert e.one_clear_error(), e.describe()
    assert "log.clf:1: the FLASER line ends after" in e.error_lines[0], e.error_lines[0]
    assert "its reading count says 188" in e.error_lines[0]
    # a SLAM config field of the wrong type
    cfg = tmp_path / "slam.yaml"
    cfg.write_text("resolution: fine\n")
    e = run_cli(["slam", str(log), "--out", str(tmp_path / "o"), "--config", str(cfg)])
    assert e.one_clear_error(), e.describe()
    assert e.error_lines[0] == f"error: {cfg}: SLAM setting resolution = 'fine' must be a number"
    # one malformed pose among good ones: a warning in the singular, naming the file
    zp = tmp_path / "poses.zip"
    with zipfile.ZipFile(zp, "w") as z:
        for i in range(3):
            z.writestr(f"frame-{i:06d}.pose.txt", POSE)
        z.writestr("frame-000003.pose.txt", b"1 0 0\n")
    mesh = _mesh(tmp_path)
    e = run_cli(
        [
            *["hmd", "project", str(mesh), "--out", str(tmp_path / "h.yaml"), "--quiet"],
            *["--poses", str(zp), "--max-distance", "3"],
        ]
    )
    assert e.code == 0, e.describe()
    warnings = [ln for ln in e.stderr.splitlines() if ln.startswith("warning:")]
    assert any(f"{zp}: skipped 1 malformed pose " in w for w in warnings), e.stderr
    for w in warnings:
        assert reads_as_a_sentence(w), w


def test_demo_refuses_a_negative_seed(tmp_path: Path) -> None:
    for seed in ("-1", str(2**63)):
        e = run_cli(["demo", "--seed", seed, "--out", str(tmp_path / "d"), "--quiet"])
        assert e.one_clear_error(), e.describe()
        assert "--seed" in e.error_lines[0] and seed in e.error_lines[0], e.error_lines[0]
    assert not (tmp_path / "d").exists()  # refused before anything was written


def _count_in(text: str, pattern: str) -> int:
    m = re.search(pattern, text)
    assert m is not None, (pattern, text)
    return int(m.group(1).replace(",", ""))


def _cut_bz2_log(tmp_path: Path, scans: int) -> tuple[Path, int]:
    """A CARMEN log of several bzip2 blocks cut inside its last block; (file, lines in full)."""
    text = _synthetic_log(scans)
    p = tmp_path / "t.clf.bz2"
    data = bz2.compress(text, compresslevel=1)  # 100 kB blocks: the early ones stay readable
    p.write_bytes(data[: int(len(data) * 0.8)])
    return p, text.count(b"\n")


def test_truncated_bz2_log_names_the_file_and_the_cause(tmp_path: Path) -> None:
    log, _ = _cut_bz2_log(tmp_path, 300)
    size = log.stat().st_size
    for extra in ([], ["--max-scans", "5"]):
        e = run_cli(["slam", str(log), "--out", str(tmp_path / "o"), "--quiet", *extra])
        assert e.one_clear_error(), e.describe()
        msg = e.error_lines[0]
        assert msg.startswith(f"error: {log}: corrupt or truncated .bz2 at byte {size:,}"), msg
        assert "ends before the end-of-stream marker" in msg and "complete lines" in msg, msg
    assert not (tmp_path / "o" / "map.yaml").exists()


def test_truncated_bz2_log_with_skip_bad_lines_uses_what_was_read(tmp_path: Path) -> None:
    log, full_lines = _cut_bz2_log(tmp_path, 300)
    out = tmp_path / "o"
    e = run_cli(["slam", str(log), "--out", str(out), "--quiet", "--skip-bad-lines"])
    assert e.code == 0 and not e.error_lines and "Traceback" not in e.stderr, e.describe()
    warnings = [ln for ln in e.stderr.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 1, e.stderr
    w = warnings[0]
    assert f"{log}: corrupt or truncated .bz2 at byte" in w and "reading stopped there" in w, w
    stats = json.loads((out / "stats.json").read_text())
    assert stats["stopped"] in w
    # where it stopped: a line count short of the whole log, and the scans before it mapped
    lines = _count_in(w, r"after ([\d,]+) complete lines")
    assert 0 < lines < full_lines
    used = _count_in(w, r"the ([\d,]+) scans before it")
    assert stats["scans"] == used and 0 < used < 300
    assert used in (lines // 2, (lines - 1) // 2)  # PARAM, then ODOM + FLASER per scan
    assert (out / "map.yaml").is_file() and (out / "trajectory.txt").is_file()
    assert len((out / "trajectory.txt").read_text().splitlines()) == used


@pytest.mark.skipif(
    dataset_path("slam", "aces", "aces.clf.bz2") is None, reason="../shared/datasets is absent"
)
def test_the_first_200_kb_of_aces(tmp_path: Path) -> None:
    """``head -c 200000 aces.clf.bz2 > t.clf.bz2``: one error line; with --skip-bad-lines the
    scans before the cut are mapped."""
    src = dataset_path("slam", "aces", "aces.clf.bz2")
    assert src is not None
    log = tmp_path / "t.clf.bz2"
    with open(src, "rb") as f:
        log.write_bytes(f.read(200_000))
    e = run_cli(["slam", str(log), "--out", str(tmp_path / "a"), "--quiet", "--max-scans", "20"])
    assert e.one_clear_error(), e.describe()
    assert f"{log}: corrupt or truncated .bz2 at byte 200,000" in e.error_lines[0]
    e = run_cli(
        [
            *["slam", str(log), "--out", str(tmp_path / "b"), "--quiet", "--max-scans", "20"],
            *["--skip-bad-lines", "--no-loop-closure"],
        ]
    )
    assert e.code == 0, e.describe()
    assert "reading stopped there and the 1,632 scans before it are used" in e.stderr
    assert json.loads((tmp_path / "b" / "stats.json").read_text())["scans"] == 20
