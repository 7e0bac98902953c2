"""The web UI in a real browser: Playwright driving Debian's chromium against `augmap serve`."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import httpx
import pytest

from .conftest import ServerProcess

CHROMIUM = "/usr/bin/chromium"
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def _browser_reason() -> str | None:
    if not Path(CHROMIUM).is_file() and shutil.which("chromium") is None:
        return "chromium is not installed (apt-get install -y chromium)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed"
    return None


def server_cell(server: ServerProcess, layer: str, ix: int, iy: int) -> int:
    j = httpx.get(f"{server.url}/api/layers/{layer}.json").json()
    return int(j["data"][iy * j["spec"]["width"] + ix])


@pytest.mark.slow
def test_draw_polygon_undo_reload(server: ServerProcess) -> None:
    reason = _browser_reason()
    if reason:
        pytest.skip(reason)
    from playwright.sync_api import sync_playwright

    errors: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1200, "height": 800})
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(server.url + "/")
            page.wait_for_selector("body[data-ready='1']", timeout=15000)
            assert page.locator("#live").inner_text() == "live"

            # a triangle around (1.0, 1.0) m: its centre cell is free in the room map
            tri = [(0.7, 0.7), (1.4, 0.75), (1.0, 1.4)]
            centre = (1.03, 0.95)
            ix, iy = page.evaluate("([x, y]) => augmapUI.worldToCell(x, y)", list(centre))
            ui = "([n, x, y]) => augmapUI.cellAt(n, x, y)"
            assert page.evaluate(ui, ["augmented", ix, iy]) == 0
            assert server_cell(server, "augmented", ix, iy) == 0
            box: Any = page.locator("#map").bounding_box()
            csx, csy = page.evaluate("([x, y]) => augmapUI.worldToScreen(x, y)", list(centre))

            def pixel() -> list[int]:
                return list(
                    page.evaluate(
                        "([x, y]) => Array.from(document.getElementById('map').getContext('2d')"
                        ".getImageData(x, y, 1, 1).data)",
                        [round(csx), round(csy)],
                    )
                )

            free_px = pixel()
            assert min(free_px[:3]) > 200, free_px  # free space is white
            page.click("button[data-tool='polygon']")
            for x, y in tri:
                sx, sy = page.evaluate("([x, y]) => augmapUI.worldToScreen(x, y)", [x, y])
                page.mouse.click(box["x"] + sx, box["y"] + sy)
            page.keyboard.press("Enter")
            # the augmented map changes on the server and, through /ws, in the page
            page.wait_for_function(
                f"augmapUI.cellAt('augmented', {ix}, {iy}) === 100", timeout=10000
            )
            assert server_cell(server, "augmented", ix, iy) == 100
            assert server_cell(server, "edits", ix, iy) == 100
            edits = httpx.get(server.url + "/api/edits").json()["edits"]
            assert edits[-1]["op"] == "polygon" and edits[-1]["author"] == "web"
            # the canvas shows it: the human obstacle in the human source's colour (orange, as
            # in merged.png), drawn at alpha 220 over the black of the occupied augmented cell
            from augmap.merge.policy import SOURCE_COLOURS, Source

            px = pixel()
            want = [c * 220 / 255 for c in SOURCE_COLOURS[Source.HUMAN]]
            assert all(abs(p - w) <= 3 for p, w in zip(px[:3], want, strict=True)), px
            page.uncheck("#layers input[data-layer='edits']")
            assert max(pixel()[:3]) < 60  # underneath, the augmented map is black (occupied)
            page.check("#layers input[data-layer='edits']")
            assert "saved" in page.locator("#message").inner_text()

            page.click("#undo")
            page.wait_for_function(f"augmapUI.cellAt('augmented', {ix}, {iy}) === 0", timeout=10000)
            assert server_cell(server, "augmented", ix, iy) == 0
            page.wait_for_timeout(100)
            assert pixel() == free_px

            page.reload()
            page.wait_for_selector("body[data-ready='1']", timeout=15000)
            assert page.evaluate(ui, ["augmented", ix, iy]) == 0
            assert page.evaluate(ui, ["edits", ix, iy]) == -1
            page.wait_for_selector("#edit-list li.undone", timeout=5000)
            assert "polygon" in page.locator("#edit-list li.undone").first.inner_text()
            v = httpx.get(server.url + "/api/map").json()["version"]
            assert page.evaluate("augmapUI.state.version") == v

            # the other tools produce valid edits too: a wall line and a keep-out rectangle
            page.click("button[data-tool='line']")
            a = page.evaluate("([x, y]) => augmapUI.worldToScreen(x, y)", [0.2, 2.0])
            b = page.evaluate("([x, y]) => augmapUI.worldToScreen(x, y)", [1.8, 2.0])
            page.mouse.move(box["x"] + a[0], box["y"] + a[1])
            page.mouse.down()
            page.mouse.move(box["x"] + b[0], box["y"] + b[1])
            page.mouse.up()
            page.wait_for_function("augmapUI.state.edits.length >= 2", timeout=10000)
            ops = [e["op"] for e in httpx.get(server.url + "/api/edits").json()["edits"]]
            assert ops[-1] == "line"
        finally:
            browser.close()
    assert not errors, errors
