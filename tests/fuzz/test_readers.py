"""Every reader turns any mutation of its (real) seed files into a result or augmap's own error.

One hypothesis property per reader: a seed cut from the real data (synthetic when
../shared/datasets is absent), 1-4 mutations (bits, header integers, extreme numbers, lines
duplicated or dropped, compressed members re-packed) or junk, then the library entry point the
CLI calls. Nothing but :class:`~augmap.errors.AugmapError` may escape, and its message is one
line naming one of the input's files. ``bench/fuzz.py`` runs the same targets for 20,000 inputs
each in worker processes (timeouts, memory limits); these are the bounded in-suite version.
"""

from __future__ import annotations

import random
import tempfile
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.fuzz.targets import TARGETS, Case, classify, mutate

# examples per reader: a few seconds each on the 2-core machine
EXAMPLES = {
    "carmen": 60,
    "carmen_slam": 10,
    "bags": 25,
    "map": 150,
    "mesh": 100,
    "poses": 80,
    "relations": 80,
    "world": 60,
    "frames": 30,
    "config": 80,
    "transform": 80,
}


@pytest.mark.parametrize("name", list(EXAMPLES))
@pytest.mark.usefixtures("small_limits")
@pytest.mark.filterwarnings("error::RuntimeWarning")  # a warning printed to the user is noise
def test_reader_survives_mutated_inputs(name: str, fuzz_seeds: Callable[[str], list[Case]]) -> None:
    target = TARGETS[name]
    seeds = fuzz_seeds(name)
    scratch = Path(tempfile.mkdtemp(prefix=f"fuzz-{name}-"))

    @settings(
        max_examples=EXAMPLES[name],
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    )
    @given(st.integers(0, 2**32 - 1))
    def check(seed: int) -> None:
        rng = random.Random(seed)
        case = mutate(rng.choice(seeds), rng, target.weight_text)
        folder = scratch / str(seed)
        path = case.write(folder)
        out = classify(lambda: target.run(path))
        assert out.kind in ("ok", "refused"), f"{case.label}: {out.signature}: {out.message}"
        if out.kind == "refused":
            msg = out.message
            assert msg and "\n" not in msg.strip(), f"{case.label}: not one line: {msg!r}"
            assert any(n in msg for n in case.files) or str(folder) in msg, (
                f"{case.label}: the error names no input file: {msg!r}"
            )

    check()


def test_mutations_change_the_input_and_keep_the_seed() -> None:
    case = Case({"a.txt": b"FLASER 3 1.0 2.0 3.0\n"}, "a.txt", ("a.txt",), "s")
    rng = random.Random(0)
    outs = {mutate(case, rng).files["a.txt"] for _ in range(50)}
    assert len(outs) > 25 and case.files["a.txt"] == b"FLASER 3 1.0 2.0 3.0\n"
