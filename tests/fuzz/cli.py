"""Run the ``augmap`` console entry point in-process and check how it ends."""

from __future__ import annotations

import contextlib
import io
import os
import sys
from dataclasses import dataclass
from pathlib import Path

from augmap import limits


@dataclass(frozen=True)
class Ended:
    code: int
    stdout: str
    stderr: str

    @property
    def error_lines(self) -> list[str]:
        return [ln for ln in self.stderr.splitlines() if ln.startswith("error:")]

    def one_clear_error(self) -> bool:
        """Exit 2, exactly one ``error:`` line, no traceback."""
        return (
            self.code == 2
            and len(self.error_lines) == 1
            and "Traceback" not in self.stderr + self.stdout
        )

    def describe(self) -> str:
        return f"exit {self.code}; stderr: {self.stderr[-1500:]!r}; stdout: {self.stdout[-300:]!r}"


def run_cli(argv: list[str], cwd: Path | None = None) -> Ended:
    """``augmap ARGV`` through :func:`augmap.cli.main` (the console script), in ``cwd``."""
    from augmap.cli import main

    out, err = io.StringIO(), io.StringIO()
    old_argv, old_cwd = sys.argv, Path.cwd()
    saved = dict(limits._overrides)
    code = 0
    try:
        sys.argv = ["augmap", *argv]
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                main()
            except SystemExit as e:
                code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    finally:
        sys.argv = old_argv
        os.chdir(old_cwd)
        limits._overrides.clear()
        limits._overrides.update(saved)
    return Ended(code, out.getvalue(), err.getvalue())
