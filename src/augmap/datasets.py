"""Where the public test/benchmark data lives (never copied into the repository).

The data sits in ``../shared/datasets`` beside the project root; ``AUGMAP_DATASETS`` overrides it.
"""

from __future__ import annotations

import os
from pathlib import Path


def datasets_dir() -> Path | None:
    """The datasets folder, or None when it is absent on this machine."""
    env = os.environ.get("AUGMAP_DATASETS")
    candidates = [Path(env)] if env else []
    here = Path(__file__).resolve()
    candidates += [
        Path.cwd() / ".." / "shared" / "datasets",
        here.parents[3] / "shared" / "datasets",
    ]
    for c in candidates:
        if c.is_dir():
            return c.resolve()
    return None


def dataset_path(*parts: str) -> Path | None:
    """A file or folder inside the datasets folder, or None when it is not there."""
    root = datasets_dir()
    if root is None:
        return None
    p = root.joinpath(*parts)
    return p if p.exists() else None
