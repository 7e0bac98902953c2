"""Fuzz every reader the command line reaches: N mutated inputs each, in worker processes with a
per-input timeout and an address-space limit.

Seeds are cut from the real files in ``../shared/datasets`` (written synthetically when it is
absent); each input is a seed with 1-4 mutations (bits, header integers, extreme numbers, lines
duplicated or cut, compressed members re-packed) or generated junk. An input ends as

* ``ok`` (read), ``refused`` (augmap's own error: the wanted outcome for bad input);
* ``crash``: any other exception (its signature: type and the deepest augmap frame);
* ``memory``: MemoryError under the address-space limit, or the worker killed while growing;
* ``hang``: more than ``--timeout`` seconds of CPU time on one input twice (the second time in
  a fresh worker with 3x the time), or no answer in ``--wall-factor`` times that wall time (an
  input that blocks). CPU time, not wall time, is the input's cost: on a shared machine the
  wall time of the same work grows with the load;
* ``died``: the worker process died (a signal, e.g. SIGSEGV in a native kernel).

One JSON line per reader on stdout (inputs, outcomes, distinct signatures with counts and an
example each); progress on stderr. ``--save DIR`` keeps one input per failure signature.

    python bench/fuzz.py                      # 20,000 inputs per reader
    python bench/fuzz.py --n 500 --targets map,mesh --save /tmp/fuzz-found
    python bench/fuzz.py --max-seconds 600 --jobs 2  # at most 10 minutes per reader
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing as mp
import os
import random
import resource
import shutil
import signal
import sys
import tempfile
import time
import traceback
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.fuzz.targets import TARGETS, Case, Tally, build_seeds, classify, mutate  # noqa: E402


def _worker(conn: Any, target: str, mem_bytes: int, warm: Case | None, scratch: str) -> None:
    """Run inputs of one target until told to stop; answers (kind, signature, message)."""
    os.nice(5)
    import warnings

    warnings.simplefilter("error", RuntimeWarning)  # printed to a user, a warning is a defect
    t = TARGETS[target]
    folder = Path(scratch) / f"w{os.getpid()}"
    if warm is not None:  # imports and compiled kernels before the clock starts
        p = warm.write(folder / "warm")
        classify(lambda: t.run(p))
        shutil.rmtree(folder / "warm", ignore_errors=True)
    _soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    used = _vm_size()
    limit = used + mem_bytes
    if hard != resource.RLIM_INFINITY:
        limit = min(limit, hard)
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    conn.send(("ready", "", ""))
    while True:
        msg = conn.recv()
        if msg is None:
            return
        case: Case = msg
        d = folder / "in"
        shutil.rmtree(d, ignore_errors=True)
        try:
            p = case.write(d)
        except OSError as e:
            conn.send(("ok", "", f"could not write the input: {e}"))
            continue
        o = classify(lambda p=p: t.run(p))
        conn.send((o.kind, o.signature, o.message))


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (all its threads), 0 when it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _vm_size() -> int:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


class Worker:
    def __init__(self, target: str, mem_bytes: int, warm: Case | None, scratch: str) -> None:
        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(
            target=_worker, args=(child, target, mem_bytes, warm, scratch), daemon=True
        )
        self.proc.start()
        child.close()
        if not self.conn.poll(600):
            raise RuntimeError(f"{target} worker did not start")
        self.conn.recv()

    def run(self, case: Case, timeout: float, wall_factor: float = 10.0) -> tuple[str, str, str]:
        pid = self.proc.pid or 0
        cpu0 = _cpu_seconds(pid)
        t0 = time.monotonic()
        try:
            self.conn.send(case)
        except (BrokenPipeError, OSError):
            return ("died", "died (worker gone)", "")
        while not self.conn.poll(0.2):
            cpu = _cpu_seconds(pid) - cpu0
            wall = time.monotonic() - t0
            if cpu > timeout or wall > wall_factor * timeout:
                self.kill()
                if cpu > timeout:
                    return ("hang", f"hang (more than {timeout:g} s of CPU)", "")
                return ("hang", f"hang (no answer in {wall:.0f} s, {cpu:.1f} s of CPU)", "")
        try:
            return self.conn.recv()  # type: ignore[no-any-return]
        except (EOFError, OSError):
            self.proc.join(5)
            code = self.proc.exitcode
            if code is not None and code < 0:
                name = signal.Signals(-code).name
                kind = "memory" if name == "SIGKILL" else "died"
                return (kind, f"died ({name})", "")
            return ("died", f"died (exit {code})", "")

    def kill(self) -> None:
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join(5)

    def stop(self) -> None:
        with contextlib.suppress(BrokenPipeError, OSError):
            self.conn.send(None)
        self.proc.join(5)
        self.kill()


def fuzz_target(
    name: str,
    seeds: list[Case],
    n: int,
    seed: int,
    timeout: float,
    mem_bytes: int,
    save: Path | None,
    scratch: str,
    max_seconds: float | None = None,
    wall_factor: float = 10.0,
) -> dict[str, Any]:
    t = TARGETS[name]
    rng = random.Random(f"{seed}:{name}")
    tally = Tally()
    warm = seeds[0] if seeds else None
    w = Worker(name, mem_bytes, warm, scratch)
    t0 = time.perf_counter()
    last = t0
    stopped = ""
    try:
        for i in range(n):
            if max_seconds is not None and time.perf_counter() - t0 > max_seconds:
                stopped = f"time budget of {max_seconds:g} s reached after {i} of {n} inputs"
                break
            case = mutate(rng.choice(seeds), rng, t.weight_text)
            kind, sig, message = w.run(case, timeout, wall_factor)
            if kind in ("hang", "died", "memory") and not w.proc.is_alive():
                w = Worker(name, mem_bytes, warm, scratch)
            if kind == "hang":  # confirm in a fresh worker with more time
                kind, sig2, message = w.run(case, 3 * timeout, wall_factor)
                if kind == "hang":
                    w = Worker(name, mem_bytes, warm, scratch)
                    sig = f"hang (more than {timeout:g} s of CPU, then {3 * timeout:g} s)"
                else:
                    sig = sig2
                    if not w.proc.is_alive():
                        w = Worker(name, mem_bytes, warm, scratch)
            tally.add(kind, sig, f"{case.label}: {message[:200]}")
            if kind not in ("ok", "refused") and save is not None:
                _save(save / name, sig, case, tally.signatures[sig or kind])
            now = time.perf_counter()
            if now - last > 30 or i + 1 == n:
                last = now
                print(
                    f"fuzz {name}: {i + 1}/{n} in {now - t0:.0f} s, {tally.crashes} crashes, "
                    f"{tally.hangs} hangs, {tally.memory} memory, {tally.died} died",
                    file=sys.stderr,
                    flush=True,
                )
    finally:
        w.stop()
    wall = time.perf_counter() - t0
    sigs = sorted(tally.signatures.items(), key=lambda kv: -kv[1])
    return {
        "bench": "fuzz",
        "reader": name,
        "entry": t.note,
        "inputs": tally.inputs,
        "inputs_asked": n,
        **({"stopped": stopped} if stopped else {}),
        "ok": tally.ok,
        "refused": tally.refused,
        "crashes": tally.crashes,
        "hangs": tally.hangs,
        "memory_blowups": tally.memory,
        "died": tally.died,
        "distinct_signatures": len(sigs),
        "signatures": [{"signature": s, "count": c, "example": tally.examples[s]} for s, c in sigs],
        "seeds": len(seeds),
        "timeout_s": timeout,
        "timeout_of": "CPU time",
        "wall_factor": wall_factor,
        "memory_limit_mb": mem_bytes // 2**20,
        "wall_s": round(wall, 1),
        "inputs_per_s": round(tally.inputs / wall, 2) if wall > 0 else None,
    }


def _save(folder: Path, sig: str, case: Case, count: int) -> None:
    if count > 1:
        return
    import hashlib

    h = hashlib.sha1(sig.encode()).hexdigest()[:12]
    d = folder / h
    case.write(d)
    (d / "SIGNATURE.txt").write_text(f"signature: {sig}\nlabel: {case.label}\nmain: {case.main}\n")


def _run_job(job: tuple[Any, ...]) -> dict[str, Any]:
    name, seeds = job[0], job[1]
    if not seeds:
        return {"bench": "fuzz", "reader": name, "skipped": "no seeds"}
    try:
        return fuzz_target(*job)
    except Exception:
        return {"bench": "fuzz", "reader": name, "error": traceback.format_exc()[-500:]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=20_000, help="inputs per reader [20000]")
    ap.add_argument("--targets", default=",".join(TARGETS), help="comma-separated readers")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--timeout", type=float, default=10.0, help="CPU seconds per input before a hang [10]"
    )
    ap.add_argument(
        "--wall-factor",
        type=float,
        default=10.0,
        help="an input with no answer in this many times --timeout of wall time hangs [10]",
    )
    ap.add_argument("--mem-mb", type=int, default=3072, help="address space per worker [3072]")
    ap.add_argument("--save", type=Path, default=None, help="keep one input per signature here")
    ap.add_argument("--jobs", type=int, default=1, help="readers fuzzed at the same time [1]")
    ap.add_argument(
        "--max-seconds",
        type=float,
        default=None,
        help="stop a reader after this many seconds even if --n is not reached (the JSON line "
        "says how many inputs ran)",
    )
    args = ap.parse_args()
    names = [s.strip() for s in args.targets.split(",") if s.strip()]
    unknown = [s for s in names if s not in TARGETS]
    if unknown:
        ap.error(f"unknown targets {unknown}; known: {', '.join(TARGETS)}")
    t0 = time.perf_counter()
    seeds = build_seeds()
    print(f"fuzz: seeds built in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    scratch = tempfile.mkdtemp(prefix="augmap-fuzz-run-")
    jobs = [
        (
            name,
            seeds[name],
            args.n,
            args.seed,
            args.timeout,
            args.mem_mb * 2**20,
            args.save,
            scratch,
            args.max_seconds,
            args.wall_factor,
        )
        for name in names
    ]
    try:
        if args.jobs <= 1:
            for job in jobs:
                print(json.dumps(_run_job(job)), flush=True)
        else:
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(args.jobs) as pool:  # each job drives its own process
                for row in pool.map(_run_job, jobs):
                    print(json.dumps(row), flush=True)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    print(f"fuzz: {time.perf_counter() - t0:.0f} s in all", file=sys.stderr)


if __name__ == "__main__":
    main()
