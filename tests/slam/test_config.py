"""SLAM config: YAML round trip and bad-input errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from augmap.errors import InputError
from augmap.slam.config import SlamConfig


def test_yaml_roundtrip(tmp_path: Path) -> None:
    c = SlamConfig().replace(resolution=0.04, loop_enabled=False, submap_scans=50)
    p = tmp_path / "c.yaml"
    p.write_text(c.to_yaml())
    assert SlamConfig.from_yaml(p) == c
    assert "# submap and output map cell size" in p.read_text()


def test_partial_and_nested_yaml(tmp_path: Path) -> None:
    p = tmp_path / "c.yaml"
    p.write_text("slam:\n  max_range: 20\n")
    c = SlamConfig.from_yaml(p)
    assert c.max_range == 20.0 and c.resolution == SlamConfig().resolution
    p.write_text("")
    assert SlamConfig.from_yaml(p) == SlamConfig()


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("resolutoin: 0.05\n", "unknown SLAM setting 'resolutoin'"),
        ("resolution: fine\n", "SLAM setting resolution = 'fine' must be a number"),
        ("submap_scans: 9.5\n", "SLAM setting submap_scans = 9.5 must be a whole number"),
        ("loop_enabled: 1\n", "SLAM setting loop_enabled = 1 must be true or false"),
        ("resolution: -1\n", "SLAM setting resolution = -1.0 must be > 0"),
        ("p_hit: 1.5\n", "p_hit = 1.5 must be in"),
        ("p_hit: 0.45\n", "need p_min < p_miss < 0.5 < p_hit"),
        ("- a\n- b\n", "a SLAM config is a YAML mapping"),
        ("a: [\n", "not valid YAML"),
        ("max_range: .nan\n", "must be finite"),
        ("local_rotation_prior: odometry\n", "must be search, prediction or auto"),
        ("loop_distance_to: centre\n", "must be trajectory or origin"),
        ("odom_trust_rms: 0\n", "odom_trust_rms = 0.0 must be > 0"),
    ],
)
def test_bad_config(tmp_path: Path, text: str, match: str) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(InputError, match=match) as e:
        SlamConfig.from_yaml(p)
    assert "bad.yaml" in str(e.value)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such config file"):
        SlamConfig.from_yaml(tmp_path / "none.yaml")
