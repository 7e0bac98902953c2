"""The README's measured table is generated from benchmark and demo output, never typed."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "measured.py"


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args], capture_output=True, text=True, check=False
    )


def test_readme_table_is_what_the_measurements_give() -> None:
    r = _run("render")
    assert r.returncode == 0, r.stderr


def _project(tmp: Path) -> Path:
    (tmp / "docs").mkdir()
    shutil.copy(ROOT / "README.md", tmp / "README.md")
    shutil.copy(ROOT / "docs" / "measured.json", tmp / "docs" / "measured.json")
    shutil.copy(ROOT / "docs" / "measured.md", tmp / "docs" / "measured.md")
    return tmp


def test_a_hand_edited_figure_is_caught(tmp_path: Path) -> None:
    root = _project(tmp_path)
    readme = (root / "README.md").read_text(encoding="utf-8")
    table = readme.split("<!-- measured:begin", 1)[1].split("<!-- measured:end -->", 1)[0]
    row = next(line for line in table.splitlines() if line.startswith("| SLAM, Intel"))
    edited = row.replace("| SLAM, Intel relation error | 0", "| SLAM, Intel relation error | 9")
    assert edited != row
    (root / "README.md").write_text(readme.replace(row, edited), encoding="utf-8")
    r = _run("render", "--root", str(root))
    assert r.returncode == 1 and "README.md" in r.stderr


def test_collect_then_render_puts_new_figures_in_the_table(tmp_path: Path) -> None:
    root = _project(tmp_path)
    out = tmp_path / "bench-out"
    out.mkdir()
    line = {"bench": "merge_full_4000", "value": 12.345, "unit": "ms", "peer": "numpy"}
    (out / "merge.jsonl").write_text("warming up\n" + json.dumps(line) + "\n", encoding="utf-8")
    demo = tmp_path / "demo-0"
    demo.mkdir()
    metrics = {
        "seed": 0,
        "map_iou": {"robot_only": 0.5, "all": 0.75},
        "navigation": {"trials": 20, "reached_goal": 17, "collisions": 1,
                       "pedestrian_encounters": 9, "avoided": 8},
    }  # fmt: skip
    (demo / "metrics.json").write_text(json.dumps(metrics), encoding="utf-8")
    r = _run("collect", "--root", str(root), "--bench-out", str(out), "--demo", str(demo))
    assert r.returncode == 0, r.stderr
    assert _run("render", "--root", str(root)).returncode == 1  # the README is now stale
    assert _run("render", "--root", str(root), "--write").returncode == 0
    text = (root / "README.md").read_text(encoding="utf-8")
    assert "| full merge + inflation, 4000 x 4000 | 12.3 ms | numpy |" in text
    assert "17/20 reached, 1 collisions, 8/9 encounters avoided" in text
    assert "SLAM, Intel" not in text.split("<!-- measured:begin", 1)[1]  # not measured this time
    assert _run("render", "--root", str(root)).returncode == 0
    # --merge keeps what was not measured again; a plain collect replaces everything
    more = tmp_path / "more"
    more.mkdir()
    line2 = {"bench": "edit_1m2_latency", "value": 0.5, "unit": "ms", "peer": "full"}
    (more / "merge.jsonl").write_text(json.dumps(line2) + "\n", encoding="utf-8")
    args = ("collect", "--root", str(root), "--bench-out", str(more))
    assert _run(*args, "--merge").returncode == 0
    assert _run("render", "--root", str(root), "--write").returncode == 0
    text = (root / "README.md").read_text(encoding="utf-8")
    assert "| 12.3 ms |" in text and "| 1 m² edit, 4000 x 4000 session | 0.5 ms |" in text
    assert "17/20 reached" in text
    assert (
        _run(*args).returncode == 0
        and _run("render", "--root", str(root), "--write").returncode == 0
    )
    assert "12.3 ms" not in (root / "README.md").read_text(encoding="utf-8")
