"""Shared fixtures: the public datasets (skipped with a reason when absent)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import settings

from augmap.datasets import dataset_path, datasets_dir

# Timing is for bench/, never for tests: no per-example deadline (the machine is shared, and the
# first example of a numba-backed property pays for loading compiled kernels).
settings.register_profile("augmap", deadline=None)
settings.load_profile("augmap")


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
