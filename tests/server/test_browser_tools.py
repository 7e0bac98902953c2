"""The editor's tools in a real browser (Playwright driving Debian's chromium): the Wall tool by
two clicks, the Start and Robot tools with the Goal tool around keep-out zones, the scale bar,
metre grid, coordinate readout and legend, the Measure and Inspect tools, and /docs offline."""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest

from .conftest import SPEC, ServerProcess
from .test_browser import CHROMIUM, FLAGS, _browser_reason, server_cell

pytestmark = pytest.mark.slow

# a keep-out wall across the room, open at the top: x 0.8..1.2 m, y from the bottom wall to 1.6
ZONE = {"op": "rectangle", "action": "keepout", "points": [[0.8, -0.5], [1.2, 1.6]]}


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    reason = _browser_reason()
    if reason:
        pytest.skip(reason)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS, headless=True)
        try:
            yield b
        finally:
            b.close()


class Editor:
    """The editor page of one server, with helpers to act at map-frame points."""

    def __init__(self, browser: Any, server: ServerProcess) -> None:
        self.server = server
        self.errors: list[str] = []
        self.ctx = browser.new_context(viewport={"width": 1200, "height": 800})
        self.page = self.ctx.new_page()
        self.page.on("console", self._console)
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.goto(server.url + "/")
        self.page.wait_for_selector("body[data-ready='1']", timeout=15000)
        self.box: Any = self.page.locator("#map").bounding_box()

    def _console(self, m: Any) -> None:
        # a refused request (a 409 plan) is the browser's own log line; the page shows the reason
        if m.type == "error" and "the server responded with a status of 4" not in m.text:
            self.errors.append(m.text)

    def screen(self, x: float, y: float) -> tuple[float, float]:
        """Page coordinates of map-frame point (x, y) m."""
        sx, sy = self.page.evaluate("([x, y]) => augmapUI.worldToScreen(x, y)", [x, y])
        return self.box["x"] + sx, self.box["y"] + sy

    def canvas_xy(self, x: float, y: float) -> tuple[int, int]:
        sx, sy = self.page.evaluate("([x, y]) => augmapUI.worldToScreen(x, y)", [x, y])
        return round(sx), round(sy)

    def click(self, x: float, y: float) -> None:
        self.page.mouse.click(*self.screen(x, y))

    def tool(self, name: str) -> None:
        self.page.click(f"button[data-tool='{name}']")

    def pixel(self, cx: int, cy: int) -> list[int]:
        return list(
            self.page.evaluate(
                "([x, y]) => Array.from(document.getElementById('map').getContext('2d')"
                ".getImageData(x, y, 1, 1).data)",
                [cx, cy],
            )
        )

    def message(self) -> str:
        return str(self.page.locator("#message").inner_text())

    def wait_message(self, pattern: str) -> str:
        self.page.wait_for_function(
            "(p) => new RegExp(p).test(document.getElementById('message').textContent)",
            arg=pattern,
            timeout=10000,
        )
        return self.message()

    def close(self) -> None:
        self.ctx.close()


@pytest.fixture
def editor(browser: Any, server: ServerProcess) -> Iterator[Editor]:
    e = Editor(browser, server)
    try:
        yield e
    finally:
        e.close()
    assert not e.errors, e.errors


def edits(server: ServerProcess) -> list[dict[str, Any]]:
    return list(httpx.get(server.url + "/api/edits").json()["edits"])


def test_wall_tool_click_then_click_draws_one_line(editor: Editor) -> None:
    sv = editor.server
    editor.tool("line")
    editor.click(0.0, 2.0)
    assert edits(sv) == []  # the first click only starts the wall
    assert "click the end point" in editor.message()
    editor.click(1.5, 2.0)
    editor.page.wait_for_function("augmapUI.state.edits.length === 1", timeout=10000)
    (e,) = edits(sv)
    assert e["op"] == "line"
    (x0, y0), (x1, y1) = e["points"]
    # the ends where clicked (to a screen pixel)
    assert math.hypot(x0 - 0.0, y0 - 2.0) < 0.03 and math.hypot(x1 - 1.5, y1 - 2.0) < 0.03
    ix, iy = (int(v) for v in SPEC.world_to_cell(np.array([[0.75, 2.0]]))[0])
    assert server_cell(sv, "edits", ix, iy) == 100  # a wall, not a dot
    # a drag still draws a wall, and a rectangle takes two clicks as well
    editor.page.mouse.move(*editor.screen(0.0, 0.3))
    editor.page.mouse.down()
    editor.page.mouse.move(*editor.screen(0.5, 0.3), steps=4)
    editor.page.mouse.up()
    editor.page.wait_for_function("augmapUI.state.edits.length === 2", timeout=10000)
    editor.tool("rectangle")
    editor.click(2.0, 0.5)
    editor.click(2.4, 1.0)
    editor.page.wait_for_function("augmapUI.state.edits.length === 3", timeout=10000)
    ops = [(e["op"], e["points"]) for e in edits(sv)]
    assert [o for o, _ in ops] == ["line", "line", "rectangle"]
    (a, b) = ops[2][1]
    assert abs(b[0] - a[0]) > 0.3 and abs(b[1] - a[1]) > 0.4
    # the library refuses a zero-length line whoever sends it
    r = httpx.post(
        sv.url + "/api/edits",
        json={"edits": [{"op": "line", "action": "occupy", "points": [[1, 1], [1, 1]]}]},
    )
    assert r.status_code == 422 and "zero length" in r.json()["error"], r.text


def test_goal_tool_plans_from_a_start_set_in_the_ui_around_keepout(editor: Editor) -> None:
    sv = editor.server
    editor.tool("goal")
    editor.click(2.0, 0.5)
    msg = editor.wait_message("no path")
    assert "no robot pose yet" in msg and "Start tool" in msg, msg

    editor.tool("start")
    editor.click(0.0, 0.5)
    assert "start set at" in editor.message()
    editor.tool("goal")
    editor.click(2.0, 0.5)
    msg = editor.wait_message("^path: ")
    length = float(re.search(r"path: ([0-9.]+) m", msg).group(1))  # type: ignore[union-attr]
    assert length == pytest.approx(2.0, abs=0.1) and "from the start you set" in msg
    path = editor.page.evaluate("augmapUI.state.path")
    assert math.hypot(path[0][0] - 0.0, path[0][1] - 0.5) < 0.06

    # a keep-out zone drawn by someone else: the next goal goes around it
    zid = httpx.post(sv.url + "/api/edits", json={"edits": [ZONE], "author": "dora"}).json()["ids"]
    ix, iy = (int(v) for v in SPEC.world_to_cell(np.array([[1.0, 0.5]]))[0])
    editor.page.wait_for_function(f"augmapUI.cellAt('keepout', {ix}, {iy}) > 0", timeout=10000)
    editor.click(2.0, 0.5)
    editor.page.wait_for_function("augmapUI.state.path && augmapUI.state.path.length > 2")
    path = np.array(editor.page.evaluate("augmapUI.state.path"))
    assert path[:, 1].max() > 1.6  # over the zone's open end
    assert float(np.sum(np.hypot(*np.diff(path, axis=0).T))) > 3.0
    keep = httpx.get(sv.url + "/api/layers/keepout.json").json()["data"]
    dense = np.concatenate([np.linspace(a, b, 40) for a, b in itertools.pairwise(path)])
    cells = SPEC.world_to_cell(dense)
    assert not any(keep[int(cy) * SPEC.width + int(cx)] for cx, cy in cells)

    # a goal inside the zone: refused, the zone, its edit and its author named, no path drawn
    editor.click(1.0, 0.5)
    msg = editor.wait_message("no path")
    assert f"keep-out zone edit #{zid[0]}" in msg and "dora" in msg, msg
    assert editor.page.evaluate("augmapUI.state.path") is None
    assert editor.page.evaluate("augmapUI.state.goal.ok") is False

    # Esc in the Start tool forgets the start; the Robot tool sets the robot's pose instead
    editor.tool("start")
    editor.page.keyboard.press("Escape")
    assert editor.page.evaluate("augmapUI.state.start") is None
    editor.tool("robot")
    editor.page.mouse.move(*editor.screen(0.0, 2.0))
    editor.page.mouse.down()
    editor.page.mouse.move(*editor.screen(0.0, 2.5), steps=4)  # heading +y
    editor.page.mouse.up()
    editor.wait_message("robot pose set")
    pose = httpx.get(sv.url + "/api/map").json()["robot_pose"]
    assert math.hypot(pose["x"] - 0.0, pose["y"] - 2.0) < 0.03
    assert pose["yaw"] == pytest.approx(math.pi / 2, abs=0.05)
    editor.tool("goal")
    editor.click(2.0, 2.0)
    msg = editor.wait_message("^path: ")
    assert "from the start you set" not in msg
    path = editor.page.evaluate("augmapUI.state.path")
    assert math.hypot(path[0][0] - 0.0, path[0][1] - 2.0) < 0.06


def test_scale_bar_grid_readout_and_legend(editor: Editor) -> None:
    page = editor.page
    res = SPEC.resolution

    def overlay() -> dict[str, Any]:
        return dict(page.evaluate("augmapUI.state.overlay"))

    def check_bar() -> dict[str, Any]:
        bar = overlay()["scaleBar"]
        px_per_m = page.evaluate("augmapUI.state.view.scale") / res
        assert bar["px"] == pytest.approx(bar["metres"] * px_per_m, rel=1e-6)
        mant = bar["metres"] / 10 ** math.floor(math.log10(bar["metres"]))
        assert min(abs(mant - m) for m in (1, 2, 5)) < 1e-9  # a round length
        assert 40 <= bar["px"] <= 250
        return bar

    bar = check_bar()
    h = page.evaluate("document.getElementById('map').height")
    # the bar is drawn: dark at its left half, bottom left
    dark = editor.pixel(12 + round(bar["px"] / 4), h - 17)
    assert max(dark[:3]) < 60, dark
    # the readout follows the cursor in metres and cells
    page.mouse.move(*editor.screen(1.0, 0.5))
    page.wait_for_timeout(100)
    text = overlay()["readout"]
    m = re.match(r"x (-?[0-9.]+) m  y (-?[0-9.]+) m  cell \((\d+), (\d+)\)", text)
    assert m, text
    assert float(m.group(1)) == pytest.approx(1.0, abs=0.02)
    assert float(m.group(2)) == pytest.approx(0.5, abs=0.02)
    assert (int(m.group(3)), int(m.group(4))) == (40, 20)
    # zoom in: the bar stands for a shorter length
    page.mouse.wheel(0, -400)
    page.wait_for_timeout(200)
    bar2 = check_bar()
    # closer in: the bar stands for a shorter length, or the same one drawn longer
    assert bar2["metres"] < bar["metres"] or bar2["px"] > bar["px"], (bar, bar2)
    page.mouse.wheel(0, 400)
    page.wait_for_timeout(200)

    # the metre grid: lines on whole steps, x = 0 (the origin) drawn across the map; off hides it
    grid = overlay()["grid"]
    assert grid["lines"] >= 4 and grid["step"] <= 1.0
    cx, cy = editor.canvas_xy(0.0, 1.3)
    on = editor.pixel(cx, cy)
    page.uncheck("#layers input[data-layer='grid']")
    page.wait_for_timeout(100)
    off = editor.pixel(cx, cy)
    assert overlay()["grid"] is None and on != off
    assert on[0] < off[0] and on[2] > on[0]  # the origin line: blue over the white free space

    # the legend: the layers' colours, the same as the pictures' (merge.policy.SOURCE_COLOURS)
    from augmap.merge.policy import SOURCE_COLOURS, Source

    rows = page.evaluate(
        "Array.from(document.querySelectorAll('#legend-items .legend-row')).map(r => "
        "[r.textContent.trim(), r.dataset.group, getComputedStyle(r.querySelector('.swatch'))"
        ".backgroundColor])"
    )
    by_label = {label: (group, colour) for label, group, colour in rows}
    for label in ("free", "occupied", "unknown", "keep-out zone", "human edit: occupied"):
        assert label in by_label, by_label
    r, g, b = SOURCE_COLOURS[Source.HUMAN]
    assert by_label["human edit: occupied"][1] == f"rgb({r}, {g}, {b})"
    # an edit on the canvas is drawn in that colour (over the black it makes in the map)
    e = {"op": "rectangle", "action": "occupy", "points": [[1.5, 1.5], [2.0, 2.0]]}
    httpx.post(editor.server.url + "/api/edits", json={"edits": [e]})
    ix, iy = (int(v) for v in SPEC.world_to_cell(np.array([[1.75, 1.75]]))[0])
    page.wait_for_function(f"augmapUI.cellAt('edits', {ix}, {iy}) === 100", timeout=10000)
    page.wait_for_timeout(100)
    px = editor.pixel(*editor.canvas_xy(1.75, 1.75))
    a = 220 / 255
    assert all(abs(px[k] - c * a) <= 3 for k, c in enumerate((r, g, b))), px

    # hiding a layer greys its legend rows (the costmap, off at the start, is grey already)
    def greyed() -> set[str]:
        return set(
            page.evaluate(
                "Array.from(document.querySelectorAll('#legend-items .legend-row.hidden-layer'))"
                ".map(r => r.dataset.group)"
            )
        )

    before = greyed()
    assert "costmap" in before and "edits" not in before
    page.uncheck("#layers input[data-layer='edits']")
    assert greyed() - before == {"edits"}


def test_measure_and_inspect_tools(editor: Editor) -> None:
    sv = editor.server
    page = editor.page
    editor.tool("measure")
    editor.click(0.0, 0.5)
    editor.click(2.4, 1.5)
    text = page.locator("#measured").inner_text()
    d = float(text.split()[0])
    assert d == pytest.approx(math.hypot(2.4, 1.0), abs=0.03), text
    assert "distance" in editor.message()
    # the line and its length are drawn between the two points
    cx, cy = editor.canvas_xy(1.2, 1.0)
    near = [editor.pixel(cx + i, cy + j) for i in (-1, 0, 1) for j in (-1, 0, 1)]
    assert any(p[0] < 140 and p[1] < 60 and p[2] > 100 for p in near), near  # measure purple

    tri = {"op": "polygon", "action": "occupy", "points": [[0, 0], [0.6, 0], [0.6, 0.6]]}
    eid = httpx.post(sv.url + "/api/edits", json={"edits": [tri], "author": "erin"}).json()["ids"]
    ix, iy = (int(v) for v in SPEC.world_to_cell(np.array([[0.45, 0.15]]))[0])
    page.wait_for_function(f"augmapUI.cellAt('augmented', {ix}, {iy}) === 100", timeout=10000)
    editor.tool("inspect")
    editor.click(0.45, 0.15)
    page.wait_for_function("augmapUI.state.inspected !== null", timeout=10000)
    box = page.locator("#inspector").inner_text()
    assert f"cell ({ix}, {iy})" in box, box
    assert "source: human edit" in box and f"edit #{eid[0]}" in box and "by erin" in box, box
    assert "polygon occupy" in box and "costmap: 254" in box, box
    # a wall of the SLAM map: its source, no edit
    editor.click(-0.98, 1.0)
    page.wait_for_function("augmapUI.state.inspected.cell[0] === 0", timeout=10000)
    box = page.locator("#inspector").inner_text()
    assert "source: robot (SLAM)" in box and "edit #" not in box, box


def test_docs_work_without_internet(browser: Any, server: ServerProcess) -> None:
    ctx = browser.new_context()
    outside: list[str] = []

    def only_local(route: Any) -> None:
        if route.request.url.startswith(server.url):
            route.continue_()
        else:
            outside.append(route.request.url)
            route.abort()

    ctx.route("**/*", only_local)
    try:
        page = ctx.new_page()
        page.goto(server.url + "/docs")
        page.wait_for_selector(".swagger-ui .opblock", timeout=20000)
        assert page.locator(".swagger-ui .opblock").count() > 10
        assert "/api/plan" in page.locator(".swagger-ui").inner_text()
        assert outside == [], outside
        page.goto(server.url + "/redoc")
        page.wait_for_function("document.body.innerText.includes('/api/cell')", timeout=30000)
    finally:
        ctx.close()
    # ReDoc's only request outside is its decorative "Redocly" logo
    assert all(u.startswith("https://cdn.redoc.ly/") for u in outside), outside
