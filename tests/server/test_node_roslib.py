"""The real roslib 2.x npm client under node, against a real `augmap serve` process.

Runs tests/node/rosbridge.test.mjs with ``node --test``; skipped with the reason when node or
the npm packages (``npm install`` in tests/node) are absent.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from .conftest import ROOT, SPEC, ServerProcess

NODE_DIR = ROOT / "tests" / "node"


def _node_ready() -> str | None:
    if shutil.which("node") is None:
        return "node is not installed (apt-get install nodejs npm)"
    if not (NODE_DIR / "node_modules" / "roslib" / "package.json").is_file():
        return "roslib is not installed: run `npm install` in tests/node"
    return None


@pytest.mark.slow
def test_roslib_client_against_the_server(server: ServerProcess, tmp_path: Path) -> None:
    reason = _node_ready()
    if reason:
        pytest.skip(reason)
    x, y = 1.025, 1.025  # the centre of cell (40, 30), free in the room map
    ix, iy = (int(v) for v in SPEC.world_to_cell([[x, y]])[0])
    edit = json.dumps({"op": "cells", "action": "occupy", "points": [[x, y]]})
    env = {
        **os.environ,
        "ROSBRIDGE_URL": server.ws_url + "/rosbridge",
        "AUGMAP_EDIT_JSON": edit,
        "AUGMAP_EDIT_CELL": f"{ix},{iy}",
    }
    r = subprocess.run(
        ["node", "--test", "--test-reporter=spec", "--test-timeout=30000", "rosbridge.test.mjs"],
        check=False,
        cwd=NODE_DIR,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    out = r.stdout + r.stderr
    assert r.returncode == 0, (
        out[-6000:] + "\n--- server log ---\n" + server.log.read_text()[-3000:]
    )
    assert "# fail 0" in out or "ℹ fail 0" in out, out[-3000:]
