"""``augmap slam`` and ``augmap eval relations`` end to end on written files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from augmap.cli import app
from augmap.grid.mapio import read_map
from augmap.slam.evaluate import read_tum
from tests.slam.synthetic import loop_path, make_scans


def _write_log(path: Path, n: int = 120) -> list:  # type: ignore[no-untyped-def]
    scans = make_scans(loop_path(laps=0.15)[:n], seed=4)
    lines = ["# synthetic CARMEN log", "PARAM robot_frontlaser_offset 0.0 nohost 0"]
    for s in scans:
        r = " ".join(f"{v:.3f}" for v in s.ranges)
        o = s.odom
        lines.append(
            f"FLASER {s.n_beams} {r} {o.x:.6f} {o.y:.6f} {o.yaw:.6f} {o.x:.6f} {o.y:.6f} "
            f"{o.yaw:.6f} {s.timestamp_text} nohost 0.0"
        )
    path.write_text("\n".join(lines) + "\n")
    return scans


def test_slam_cli_outputs(tmp_path: Path) -> None:
    log = tmp_path / "loop.clf"
    scans = _write_log(log)
    out = tmp_path / "out"
    r = CliRunner().invoke(app, ["slam", str(log), "--out", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    for name in (
        "map.yaml",
        "map.pgm",
        "map.png",
        "trajectory.txt",
        "posegraph.json",
        "stats.json",
        "config.yaml",
    ):
        assert (out / name).is_file(), name
    traj = read_tum(out / "trajectory.txt")
    assert [t for t, _ in traj] == [s.timestamp_text for s in scans]
    assert all(len(t.split(".")[1]) == 6 for t, _ in traj)
    stats = json.loads((out / "stats.json").read_text())
    assert stats["scans"] == len(scans) and stats["realtime_factor"] > 0
    pg = json.loads((out / "posegraph.json").read_text())
    assert len(pg["nodes"]) == stats["inserted"] and pg["edges"]
    m = read_map(out / "map.yaml")
    counts = m.counts()
    assert counts["occupied"] > 100 and counts["free"] > 1000
    # the trajectory follows the truth up to the start alignment
    g = loop_path()[0]
    err = [g.between(p) for _, p in traj[:1]]
    assert err[0].translation_norm() < 0.005  # the map frame is the odometry frame at start
    # relations from the truth: evaluate through the CLI
    truth = loop_path(laps=0.15)[: len(scans)]
    rel = tmp_path / "t.relations"
    rel.write_text(
        "\n".join(
            f"{scans[i].timestamp_text} {scans[i + 5].timestamp_text} "
            f"{d.x:.6f} {d.y:.6f} 0 0 0 {d.yaw:.6f}"
            for i in range(0, len(scans) - 5, 5)
            for d in [truth[i].between(truth[i + 5])]
        )
        + "\n"
    )
    r2 = CliRunner().invoke(
        app, ["eval", "relations", str(out / "trajectory.txt"), str(rel), "--json"]
    )
    assert r2.exit_code == 0, r2.output
    res = json.loads(r2.output)
    assert set(res) >= {
        "n",
        "missing",
        "trans_mean",
        "trans_std",
        "rot_mean",
        "rot_std",
        "trans2_mean",
        "rot2_mean",
    }
    assert res["missing"] == 0 and res["n"] == len(range(0, len(scans) - 5, 5))
    assert res["trans_mean"] < 0.03
    r3 = CliRunner().invoke(app, ["eval", "relations", str(out / "trajectory.txt"), str(rel)])
    assert "translation:" in r3.output


def test_laser_frame_and_max_scans(tmp_path: Path) -> None:
    log = tmp_path / "loop.clf"
    _write_log(log, n=60)
    out = tmp_path / "o"
    r = CliRunner().invoke(
        app,
        [
            "slam",
            str(log),
            "--out",
            str(out),
            "--quiet",
            "--frame",
            "laser",
            "--max-scans",
            "30",
            "--no-loop-closure",
            "--resolution",
            "0.1",
        ],
    )
    assert r.exit_code == 0, r.output
    assert len((out / "trajectory.txt").read_text().splitlines()) == 30
    assert read_map(out / "map.yaml").spec.resolution == 0.1


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "augmap.cli", *args], capture_output=True, text=True, check=False
    )


def test_bad_inputs_exit_2_with_message(tmp_path: Path) -> None:
    r = _cli("slam", str(tmp_path / "none.clf"), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "error:" in r.stderr and "none.clf" in r.stderr
    bad = tmp_path / "bad.clf"
    bad.write_text("FLASER 3 1.0 oops 1.0 0 0 0 0 0 0 1.000000 h 0\n")
    r = _cli("slam", str(bad), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "bad.clf:1" in r.stderr and "range reading 1" in r.stderr
    r = _cli("slam", str(bad), "--out", str(tmp_path / "o"), "--frame", "base")
    assert r.returncode == 2 and "--frame" in r.stderr
    cfg = tmp_path / "c.yaml"
    cfg.write_text("no_such_option: 1\n")
    log = tmp_path / "ok.clf"
    _write_log(log, n=10)
    r = _cli("slam", str(log), "--out", str(tmp_path / "o"), "--config", str(cfg))
    assert r.returncode == 2 and "no_such_option" in r.stderr
    traj = tmp_path / "t.txt"
    traj.write_text("1.0 0 0 0 0 0 0 1\n")
    rel = tmp_path / "r.rel"
    rel.write_text("1.0 2.0 x 0 0 0 0 0\n")
    r = _cli("eval", "relations", str(traj), str(rel))
    assert r.returncode == 2 and "r.rel:1: field x is 'x', not a number" in r.stderr


def test_skip_bad_lines(tmp_path: Path) -> None:
    log = tmp_path / "l.clf"
    _write_log(log, n=20)
    text = log.read_text().splitlines()
    text.insert(5, "FLASER 180 broken")
    log.write_text("\n".join(text) + "\n")
    out = tmp_path / "o"
    r = CliRunner().invoke(
        app, ["slam", str(log), "--out", str(out), "--quiet", "--skip-bad-lines"]
    )
    assert r.exit_code == 0, r.output
    assert json.loads((out / "stats.json").read_text())["bad_lines"] == 1
    assert np.isfinite(len((out / "trajectory.txt").read_text().splitlines()))


def _relations_for(scans: list, path: Path, every: int = 5) -> Path:  # type: ignore[type-arg]
    truth = loop_path(laps=0.15)[: len(scans)]
    path.write_text(
        "\n".join(
            f"{scans[i].timestamp_text} {scans[i + every].timestamp_text} "
            f"{d.x:.6f} {d.y:.6f} 0 0 0 {d.yaw:.6f}"
            for i in range(0, len(scans) - every, every)
            for d in [truth[i].between(truth[i + every])]
        )
        + "\n"
    )
    return path


def test_eval_relations_refuses_to_score_nothing(tmp_path: Path) -> None:
    """No matched relation, swapped arguments or many missing relations: exit 2 with the cause."""
    log = tmp_path / "loop.clf"
    scans = _write_log(log, n=60)
    out = tmp_path / "o"
    r = CliRunner().invoke(app, ["slam", str(log), "--out", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    traj = out / "trajectory.txt"
    rel = _relations_for(scans, tmp_path / "t.relations")
    # relations of another log (timestamps an hour later)
    other = tmp_path / "other.relations"
    other.write_text(
        "\n".join(
            f"{float(a) + 3600:.6f} {float(b) + 3600:.6f} " + " ".join(rest)
            for a, b, *rest in (ln.split() for ln in rel.read_text().splitlines())
        )
        + "\n"
    )
    r = _cli("eval", "relations", str(traj), str(other), "--json")
    assert r.returncode == 2 and r.stdout == "", r.stdout
    assert r.stderr.count("error:") == 1 and "0 of 11 relations" in r.stderr
    assert "do not overlap" in r.stderr and "--stamps-from" in r.stderr
    # swapped arguments
    r = _cli("eval", "relations", str(rel), str(traj))
    assert r.returncode == 2 and "swapped" in r.stderr, r.stderr
    # a trajectory over part of the log: most relations missing
    short = tmp_path / "short.txt"
    short.write_text("\n".join(traj.read_text().splitlines()[:20]) + "\n")
    r = _cli("eval", "relations", str(short), str(rel))
    assert r.returncode == 2 and "part of the log" in r.stderr, r.stderr
    r = _cli("eval", "relations", str(short), str(rel), "--max-missing", "1", "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["n"] == 3
    r = _cli("eval", "relations", str(traj), str(rel), "--max-missing", "2")
    assert r.returncode == 2 and "--max-missing" in r.stderr


def test_eval_relations_stamps_from_a_log(tmp_path: Path) -> None:
    """A trajectory with rewritten stamps (t0 + i / rate) scores by scan index."""
    log = tmp_path / "loop.clf"
    scans = _write_log(log, n=60)
    out = tmp_path / "o"
    r = CliRunner().invoke(app, ["slam", str(log), "--out", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    rel = _relations_for(scans, tmp_path / "t.relations")
    lines = (out / "trajectory.txt").read_text().splitlines()
    rewritten = tmp_path / "rewritten.txt"
    rewritten.write_text(
        "\n".join(f"{5e8 + i / 10:.6f} {ln.split(' ', 1)[1]}" for i, ln in enumerate(lines)) + "\n"
    )
    r = _cli("eval", "relations", str(rewritten), str(rel), "--json")
    assert r.returncode == 2 and "--stamps-from" in r.stderr
    want = _cli("eval", "relations", str(out / "trajectory.txt"), str(rel), "--json")
    got = _cli("eval", "relations", str(rewritten), str(rel), "--json", "--stamps-from", str(log))
    assert got.returncode == 0, got.stderr
    assert json.loads(got.stdout) == json.loads(want.stdout)
    # a trajectory longer than the log cannot come from it
    longer = tmp_path / "longer.txt"
    longer.write_text(rewritten.read_text() + lines[-1] + "\n")
    r = _cli("eval", "relations", str(longer), str(rel), "--stamps-from", str(log))
    assert r.returncode == 2 and "has 60 scans but the trajectory has 61 poses" in r.stderr


def test_slam_reports_loop_closures(tmp_path: Path) -> None:
    """A run that closes a loop says so: closures kept and removed, the largest correction, weak
    matches and rejected odometry on the console and in stats.json; the picture marks the kept
    loop-closure edges (green)."""
    from PIL import Image

    truth = loop_path(laps=1.1)
    scans = make_scans(truth, seed=0)
    log = tmp_path / "loop.clf"
    lines = ["PARAM robot_frontlaser_offset 0.0 nohost 0"]
    for s in scans:
        r = " ".join(f"{v:.3f}" for v in s.ranges)
        o = s.odom
        lines.append(
            f"FLASER {s.n_beams} {r} {o.x:.6f} {o.y:.6f} {o.yaw:.6f} {o.x:.6f} {o.y:.6f} "
            f"{o.yaw:.6f} {s.timestamp_text} nohost 0.0"
        )
    log.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    r = CliRunner().invoke(app, ["slam", str(log), "--out", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    rep = json.loads((out / "stats.json").read_text())["report"]
    assert rep["loop_closures_accepted"] >= 5
    assert {"loop_closures_removed", "largest_correction", "weak_matches", "odometry_rejected"} <= (
        set(rep)
    )
    assert rep["largest_correction"]["m"] > 0 and rep["largest_correction"]["scan"] is not None
    line = next(ln for ln in r.output.splitlines() if ln.startswith("loop closures:"))
    assert f"{rep['loop_closures_accepted']} kept" in line and "largest correction" in line
    assert any(ln.startswith("weak matches:") for ln in r.output.splitlines())
    img = np.asarray(Image.open(out / "map.png").convert("RGB"))
    green = int(np.all(img == (0, 170, 60), axis=2).sum())
    assert green > 200, green  # the legend swatch alone is 24 pixels
