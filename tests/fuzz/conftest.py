"""Seeds for the fuzz tests: built once per session, per target, from ../shared/datasets."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest

from augmap import limits
from augmap.datasets import datasets_dir
from tests.fuzz.targets import TARGETS, Case

# In-process fuzzing: limits low enough that an input that slips past a check cannot take the
# test process down (the seeds are far below them).
TEST_LIMITS = {
    "max_image_pixels": 4_000_000,
    "max_grid_cells": 4_000_000,
    "max_world_cells": 1_000_000,
    "max_mesh_vertices": 200_000,
    "max_mesh_faces": 200_000,
    "max_log_bytes": 64 << 20,
    "max_zip_total_bytes": 64 << 20,
    "max_text_bytes": 16 << 20,
}


@pytest.fixture(scope="session")
def fuzz_seeds() -> Callable[[str], list[Case]]:
    cache: dict[str, list[Case]] = {}

    def get(name: str) -> list[Case]:
        if name not in cache:
            cache[name] = TARGETS[name].seeds(datasets_dir())
        if not cache[name]:
            pytest.skip(f"no seeds for {name}: ../shared/datasets is absent")
        return cache[name]

    return get


@pytest.fixture()
def small_limits() -> Iterator[None]:
    with limits.override(**TEST_LIMITS):
        yield
