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
    assert c.range.max_range == 20.0 and c.local.resolution == 0.05
    p.write_text("")
    assert SlamConfig.from_yaml(p) == SlamConfig()


def test_sections_and_flat_names_read_the_same(tmp_path: Path) -> None:
    """The YAML of earlier versions (flat names) and the sectioned one give the same config."""
    flat = tmp_path / "flat.yaml"
    flat.write_text("loop_min_score: 0.6\nmotion_max_distance: 0.1\nintra_sigma_xy: 0.03\n")
    nested = tmp_path / "nested.yaml"
    nested.write_text(
        "loop:\n  min_score: 0.6\nmotion:\n  max_distance: 0.1\ngraph:\n  intra_sigma_xy: 0.03\n"
    )
    a, b = SlamConfig.from_yaml(flat), SlamConfig.from_yaml(nested)
    assert a == b and a != SlamConfig()
    assert a.loop.min_score == 0.6 and a.motion.max_distance == 0.1
    assert a.graph.intra_sigma_xy == 0.03 and a.loop_min_score == 0.6
    dotted = SlamConfig().replace(**{"loop.min_score": 0.6, "motion.max_distance": 0.1})
    assert dotted.replace(intra_sigma_xy=0.03) == a
    # every flat name of the old format maps to one field, and back
    flat_all = SlamConfig().to_flat()
    assert len(flat_all) == sum(len(v) for v in SlamConfig().to_dict().values())
    assert SlamConfig.from_dict(flat_all) == SlamConfig()
    # the written file is sectioned and reads back
    out = tmp_path / "out.yaml"
    out.write_text(a.to_yaml())
    assert "\nloop:  # " in out.read_text() and "  min_score: 0.6  # " in out.read_text()
    assert SlamConfig.from_yaml(out) == a


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("resolutoin: 0.05\n", "unknown SLAM setting 'resolutoin'"),
        ("resolution: fine\n", "SLAM setting resolution = 'fine' must be a number"),
        ("submap_scans: 9.5\n", "SLAM setting submap_scans = 9.5 must be a whole number"),
        ("loop_enabled: 1\n", "SLAM setting loop_enabled = 1 must be true or false"),
        ("resolution: -1\n", "SLAM setting local.resolution = -1.0 must be > 0"),
        ("p_hit: 1.5\n", "p_hit = 1.5 must be in"),
        ("p_hit: 0.45\n", "need p_min < p_miss < 0.5 < p_hit"),
        ("- a\n- b\n", "a SLAM config is a YAML mapping"),
        ("a: [\n", "not valid YAML"),
        ("max_range: .nan\n", "must be finite"),
        ("local_rotation_prior: odometry\n", "must be search, prediction or auto"),
        ("motion:\n  rotation_prior: odometry\n", "motion.rotation_prior = 'odometry'"),
        ("loop:\n  min_scroe: 0.5\n", "unknown SLAM setting 'loop.min_scroe'"),
        ("loop: 3\n", "section loop = 3 must be a mapping"),
        ("lop.min_score: 0.5\n", "unknown SLAM settings section 'lop'"),
        ("loop:\n  distance_to: 3\n", "loop.distance_to = 3 must be text"),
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
