"""Input limits: defaults, the environment, --limit and override(), and the refusal messages."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from augmap import limits
from augmap.errors import InputError, LimitError
from augmap.grid.mapio import read_map, write_map
from augmap.grid.spec import GridSpec
from tests.fuzz.cli import run_cli


def test_defaults_environment_and_override(monkeypatch: pytest.MonkeyPatch) -> None:
    assert limits.current() == limits.DEFAULTS
    monkeypatch.setenv("AUGMAP_MAX_IMAGE_PIXELS", "4e8")
    assert limits.current().max_image_pixels == 400_000_000
    with limits.override(max_image_pixels=10, max_coordinate_m=5.5) as lim:
        assert lim.max_image_pixels == 10 and limits.current().max_coordinate_m == 5.5
    assert limits.current().max_image_pixels == 400_000_000  # the environment again
    monkeypatch.setenv("AUGMAP_MAX_GRID_CELLS", "many")
    with pytest.raises(LimitError, match=r"AUGMAP_MAX_GRID_CELLS.*must be a number"):
        limits.current()


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("max_grid_cells", "NAME=VALUE"),
        ("max_grid_cells=", "NAME=VALUE"),
        ("nope=3", "unknown limit 'nope'"),
        ("max_grid_cells=-1", "positive"),
        ("max_grid_cells=inf", "positive"),
        ("max_grid_cells=2.5", "whole number"),
    ],
)
def test_bad_assignments(text: str, match: str) -> None:
    with pytest.raises(LimitError, match=match):
        limits.parse_assignment(text)


def test_refusal_names_the_limit_and_how_to_raise_it() -> None:
    with pytest.raises(LimitError) as e:
        limits.check_grid("a grid covering the world", 2e5, 2e5)
    msg = str(e.value)
    assert "40,000,000,000 cells" in msg and "max_grid_cells" in msg
    assert "--limit max_grid_cells=N" in msg and "AUGMAP_MAX_GRID_CELLS" in msg
    with pytest.raises(LimitError, match="not finite"):
        limits.check_coordinates("pose", 0.0, float("nan"))
    limits.check("small", 10, "max_zip_entries")  # under the limit: nothing


def test_grid_covering_is_refused_before_allocation() -> None:
    with pytest.raises(LimitError, match="max_grid_cells"):
        GridSpec.covering((0.0, 0.0, 1e5, 1e5), 0.05)  # 4e12 cells
    with pytest.raises(InputError, match="non-finite"):
        GridSpec.covering((0.0, 0.0, float("inf"), 1.0), 0.05)
    with limits.override(max_grid_cells=100):
        assert GridSpec.covering((0, 0, 0.5, 0.5), 0.05).shape == (10, 10)
        with pytest.raises(LimitError):
            GridSpec.covering((0, 0, 0.55, 0.5), 0.05)


def test_cli_limit_option_raises_and_lowers(tmp_path: Path) -> None:
    y = write_map(tmp_path / "m.yaml", np.zeros((20, 30), np.int8), GridSpec(0.05, 30, 20))
    e = run_cli(["--limit", "max_image_pixels=100", "map", "info", str(y)])
    assert e.one_clear_error() and "max_image_pixels" in e.error_lines[0], e.describe()
    assert limits.current() == limits.DEFAULTS  # the option does not outlive the command
    e = run_cli(["--limit", "max_image_pixels=600", "map", "info", str(y), "--json"])
    assert e.code == 0, e.describe()
    e = run_cli(["--limit", "bogus=1", "map", "info", str(y)])
    assert e.one_clear_error() and "unknown limit 'bogus'" in e.error_lines[0]
    with (
        limits.override(max_image_pixels=599),
        pytest.raises(LimitError, match="600 pixels exceeds the limit of 599"),
    ):
        read_map(y)
