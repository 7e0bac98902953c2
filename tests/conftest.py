"""Shared fixtures: the public datasets (skipped with a reason when absent)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from augmap.datasets import dataset_path, datasets_dir


@pytest.fixture(scope="session")
def datasets() -> Path:
    root = datasets_dir()
    if root is None:
        pytest.skip("../shared/datasets is absent on this machine (set AUGMAP_DATASETS)")
    return root


@pytest.fixture(scope="session")
def dataset() -> Callable[..., Path]:
    """dataset("maps", "willow_garage", "x.yaml") -> Path, or skip naming what is missing."""

    def get(*parts: str) -> Path:
        p = dataset_path(*parts)
        if p is None:
            pytest.skip(f"dataset file {'/'.join(parts)} is absent (../shared/datasets)")
        return p

    return get
