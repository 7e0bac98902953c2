"""Progress of long commands: stderr only; plain periodic lines off a terminal, a bar on one.

The command tests run the real console script in a subprocess with stdout and stderr as pipes
(as CI, a log file or ``| tee`` sees them), on real data, with the period shortened through
``AUGMAP_PROGRESS_PERIOD``; one runs with stderr on a pseudo-terminal.
"""

from __future__ import annotations

import io
import json
import os
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from augmap.errors import InputError
from augmap.progress import ENV_PERIOD, Progress, progress_period

AUGMAP = Path(sys.executable).with_name("augmap")
ESCAPES = re.compile(r"\x1b\[|\r")


class Clock:
    """A hand-moved monotonic clock."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_plain_lines_come_once_per_period_and_say_where_the_work_is() -> None:
    out, clock = io.StringIO(), Clock()
    with Progress("slam", total=400, unit="scans", stream=out, period=5.0, clock=clock) as p:
        for i in range(1, 401):
            clock.t += 0.125  # 8 scans per second (exact in binary), 50 s in all
            p.update(i)
    lines = out.getvalue().splitlines()
    assert lines[-1] == "slam: done, 400 scans in 50 s"
    periodic = lines[:-1]
    assert len(periodic) == 10  # one per 5 s of 50 s
    assert periodic[0] == "slam: 40/400 scans (10%), 8 scans/s, 5 s elapsed, about 45 s left"
    assert periodic[-1].startswith("slam: 400/400 scans (100%)")
    assert all(ln.startswith("slam: ") and not ESCAPES.search(ln) for ln in lines)


def test_phases_get_their_own_lines_and_a_failure_says_where_it_stopped() -> None:
    out, clock = io.StringIO(), Clock()
    with (
        pytest.raises(RuntimeError),
        Progress("demo", unit="s", stream=out, period=2.0, clock=clock) as p,
    ):
        for t in range(1, 6):
            clock.t += 1.0
            p.update(t, 5, "exploring", phase="mapping")
        for t in range(1, 4):
            clock.t += 1.0
            p.update(t, 10, "trial 1", phase="patrol")
        raise RuntimeError("boom")
    assert out.getvalue().splitlines() == [
        "demo mapping: 2/5 s (40%), 1 s/s, 2 s elapsed, about 3 s left; exploring",
        "demo mapping: 4/5 s (80%), 1 s/s, 4 s elapsed, about 1 s left; exploring",
        "demo mapping: done in 6 s",  # when the patrol began
        "demo patrol: 1/10 s (10%), 0 s elapsed; trial 1",
        "demo patrol: 3/10 s (30%), 1.5 s/s, 2 s elapsed, about 5 s left; trial 1",
        "demo patrol: stopped after 8 s, at 3/10 s (30%), 1.5 s/s, 2 s elapsed, about 5 s left; "
        "trial 1",
    ]


def test_work_done_within_a_period_writes_nothing() -> None:
    out, clock = io.StringIO(), Clock()
    with Progress("hmd project", total=20, unit="sweeps", stream=out, period=5, clock=clock) as p:
        for i in range(1, 21):
            clock.t += 0.2
            p.update(i)
    assert out.getvalue() == ""


def test_quiet_writes_nothing_and_the_period_comes_from_the_environment(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    out = io.StringIO()
    with Progress("x", total=3, stream=out, enabled=False) as p:
        p.update(3)
    assert out.getvalue() == ""
    monkeypatch.setenv(ENV_PERIOD, "0.25")
    assert progress_period() == 0.25
    for bad in ("soon", "0", "-1", "nan"):
        monkeypatch.setenv(ENV_PERIOD, bad)
        with pytest.raises(InputError, match=ENV_PERIOD):
            progress_period()


def test_a_terminal_gets_a_bar_not_lines() -> None:
    out = io.StringIO()
    with Progress("slam", total=10, unit="scans", stream=out, tty=True) as p:
        for i in range(1, 11):
            p.update(i)
    text = out.getvalue()
    assert "\x1b[" in text and "10/10" in text
    assert "slam: done" not in text


# -- the commands, as a pipe sees them ----------------------------------------------------------
def env(period: float) -> dict[str, str]:
    """The environment with a short progress period."""
    return dict(os.environ, **{ENV_PERIOD: str(period)}, COLUMNS="100")


def run(args: list[str], period: float = 0.3) -> subprocess.CompletedProcess[str]:
    """The console script with stdout and stderr piped and a short progress period."""
    return subprocess.run(
        [str(AUGMAP), *args],
        capture_output=True,
        text=True,
        env=env(period),
        timeout=600,
        check=False,
    )


def periodic(stderr: str, label: str) -> list[str]:
    """stderr's periodic progress lines of ``label`` (n/total, elapsed)."""
    return [
        ln
        for ln in stderr.splitlines()
        if ln.startswith(f"{label}: ") and re.search(r"\d+/\d+ .*\d+ s elapsed", ln)
    ]


def assert_clean(r: subprocess.CompletedProcess[str], label: str) -> list[str]:
    """stdout holds results only; stderr holds plain lines (no bar, no escapes) of ``label``."""
    assert r.returncode == 0, r.stderr[-2000:]
    assert not ESCAPES.search(r.stdout) and not ESCAPES.search(r.stderr)
    assert f"{label}:" not in r.stdout and "elapsed" not in r.stdout
    lines = r.stderr.splitlines()
    assert any(ln.startswith(f"{label}: done") for ln in lines)
    got = periodic(r.stderr, label)
    assert len(got) >= 2, r.stderr
    return got


def test_slam_progress_goes_to_stderr_as_plain_lines(
    dataset: Callable[..., Path], tmp_path: Path
) -> None:
    log = dataset("slam", "intel", "intel.clf.bz2")
    r = run(["slam", str(log), "--out", str(tmp_path / "o"), "--max-scans", "600"])
    lines = assert_clean(r, "slam")
    counts = [int(re.search(r"(\d+)/600 scans", ln).group(1)) for ln in lines]  # type: ignore[union-attr]
    assert counts == sorted(counts) and counts[-1] <= 600
    assert r.stdout.splitlines()[0].startswith("600 scans")  # the summary, as before
    assert (tmp_path / "o" / "map.yaml").exists()


def test_hmd_project_progress_goes_to_stderr_as_plain_lines(
    dataset: Callable[..., Path], tmp_path: Path
) -> None:
    mesh = dataset("meshes", "copyroom", "copyroom_c2000_opt.ply")
    poses = dataset("meshes", "copyroom", "copyroom_gt_poses.zip")
    r = run(
        [
            "hmd", "project", str(mesh), "--out", str(tmp_path / "h.yaml"), "--up", "auto",
            "--poses", str(poses), "--pose-frame", "optical", "--every", "40", "--json",
        ],
        period=0.2,
    )  # fmt: skip
    lines = assert_clean(r, "hmd project")
    assert all("/112 sweeps" in ln for ln in lines)
    out = r.stdout.strip().splitlines()
    assert len(out) == 1 and out[0].startswith("{")  # the JSON summary alone
    # the warning about the one malformed pose is on stderr too
    assert "malformed pose" in r.stderr


def test_semantic_project_progress_goes_to_stderr_as_plain_lines(
    dataset: Callable[..., Path], tmp_path: Path
) -> None:
    frames = dataset("rgbd", "7scenes-redkitchen", "frames")
    r = run(
        ["semantic", "project", "--frames", str(frames), "--out", str(tmp_path / "s"),
         "--every", "3", "--band", "0.1", "1.8"],
        period=0.2,
    )  # fmt: skip
    lines = assert_clean(r, "semantic project")
    assert all("/34 frames" in ln for ln in lines)


def test_quiet_commands_write_no_progress(dataset: Callable[..., Path], tmp_path: Path) -> None:
    log = dataset("slam", "intel", "intel.clf.bz2")
    r = run(["slam", str(log), "--out", str(tmp_path / "o"), "--max-scans", "200", "--quiet"])
    assert r.returncode == 0, r.stderr
    assert "slam:" not in r.stderr and "elapsed" not in r.stderr


def test_on_a_terminal_the_bar_is_on_stderr_and_stdout_stays_clean(
    dataset: Callable[..., Path], tmp_path: Path
) -> None:
    pty = pytest.importorskip("pty")
    log = dataset("slam", "intel", "intel.clf.bz2")
    primary, secondary = pty.openpty()
    proc = subprocess.Popen(
        [str(AUGMAP), "slam", str(log), "--out", str(tmp_path / "o"), "--max-scans", "400"],
        stdout=subprocess.PIPE,
        stderr=secondary,
        env=env(0.3),
    )
    os.close(secondary)
    chunks = []
    try:
        while True:  # read the terminal as the bar is drawn (its buffer is small)
            try:
                b = os.read(primary, 65536)
            except OSError:  # the terminal closed with the process
                break
            if not b:
                break
            chunks.append(b)
        stdout = proc.stdout.read().decode() if proc.stdout else ""
        assert proc.wait(timeout=600) == 0
    finally:
        os.close(primary)
        if proc.stdout:
            proc.stdout.close()
    tty = b"".join(chunks).decode(errors="replace")
    assert "\x1b[" in tty and "/400" in tty  # a drawn bar
    assert "slam: done" not in tty and "elapsed" not in tty  # not the plain lines
    assert not ESCAPES.search(stdout) and stdout.startswith("400 scans")


TINY_WORLD = """\
format: 1
name: tiny
room: {size: [3.0, 2.5], height: 2.5, wall_thickness: 0.15}
objects:
  - {id: table_1, class: table, shape: table, pose: [1.8, 1.3, 0.0], size: [0.8, 0.5, 0.75]}
  - {id: bin_1, class: bin, shape: cylinder, pose: [0.4, 2.1, 0], size: [0.3, 0.3, 0.5]}
robot:
  start: [0.5, 0.5, 0.0]
  radius: 0.2
  explore: [[2.5, 0.5], [2.5, 2.0], [0.5, 2.0], [0.5, 0.5]]
  patrol: [[2.5, 0.5], [0.6, 1.9]]
hmd: {path: [[0.4, 1.2], [2.6, 1.2]], speed: 0.7, start: 0.0}
"""


def test_demo_progress_goes_to_stderr_as_plain_lines_by_phase(tmp_path: Path) -> None:
    world = tmp_path / "tiny.yaml"
    world.write_text(TINY_WORLD)
    r = run(
        ["demo", "--world", str(world), "--trials", "0", "--out", str(tmp_path / "d")],
        period=0.5,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert not ESCAPES.search(r.stdout) and not ESCAPES.search(r.stderr)
    out = r.stdout.strip().splitlines()
    assert len(out) == 1 and set(json.loads(out[0])) == {"report", "metrics"}
    mapping = [ln for ln in r.stderr.splitlines() if ln.startswith("demo mapping: ")]
    assert any(re.match(r"demo mapping: [\d.]+/[\d.]+ s \(\d+%\)", ln) for ln in mapping)
    assert "demo mapping: done in" in r.stderr and "demo: done in" in r.stderr
    assert (tmp_path / "d" / "report.html").exists()
