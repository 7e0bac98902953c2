"""A web page of another origin, in a real chromium, tries to write into a running server."""

from __future__ import annotations

import http.server
import threading
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from .conftest import ServerProcess, free_port
from .test_browser import CHROMIUM, FLAGS, _browser_reason

REPRO_PAGE = Path("/work/shared/repro/server/csrf-page.html")

#: every way a page can reach the server without its consent; each reports what it saw
ATTACK = """<!doctype html><meta charset="utf-8"><title>attack</title>
<pre id="log"></pre>
<script>
const T = "http://%(target)s", W = "ws://%(target)s";
const out = [];
const note = (k, v) => { out.push(k + "=" + v); document.getElementById("log").textContent =
  out.join("\\n"); };
const body = JSON.stringify({edits: [{op: "circle", action: "keepout", center: [1, 1],
  radius: 0.5}]});
async function run() {
  try { await fetch(T + "/api/edits", {method: "POST", mode: "no-cors",
    headers: {"Content-Type": "text/plain"}, body}); note("plain", "sent"); }
  catch (e) { note("plain", "blocked"); }
  try { const r = await fetch(T + "/api/edits", {method: "POST",
    headers: {"Content-Type": "application/json"}, body}); note("json", r.status); }
  catch (e) { note("json", "blocked"); }
  try { await fetch(T + "/api/undo", {method: "POST", mode: "no-cors"}); note("undo", "sent"); }
  catch (e) { note("undo", "blocked"); }
  const form = new FormData(); form.append("yaml", new Blob(["resolution: 1"]), "m.yaml");
  try { await fetch(T + "/api/robot/map", {method: "POST", mode: "no-cors", body: form});
    note("form", "sent"); } catch (e) { note("form", "blocked"); }
  for (const [path, frame] of [
      ["/rosbridge", {op: "publish", topic: "/augmap/edits", msg: {data: JSON.stringify(
        {op: "circle", action: "occupy", center: [2, 1], radius: 0.3})}}],
      ["/", {op: "call_service", service: "/augmap/undo", id: "u"}],
      ["/ws", {type: "edits", id: 1, edits: [{op: "circle", action: "occupy", center: [2, 2],
        radius: 0.3}]}]]) {
    await new Promise((done) => {
      const ws = new WebSocket(W + path);
      ws.onopen = () => { ws.send(JSON.stringify(frame)); note("ws" + path, "open");
        setTimeout(done, 300); };
      ws.onerror = () => { note("ws" + path, "refused"); done(); };
    });
  }
  note("done", 1);
}
run();
</script>"""


class PageServer:
    """A plain HTTP server for one page, on its own port (so another origin)."""

    def __init__(self, pages: dict[str, str]) -> None:
        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                text = pages.get(self.path)
                if text is None:
                    self.send_error(404)
                    return
                data = text.encode()
                self.send_response(200)
                self.send_header("Content-Type", "text/html; charset=utf-8")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, *args: object) -> None:
                pass

        self.port = free_port()
        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", self.port), Handler)
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()
        self.origin = f"http://127.0.0.1:{self.port}"

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def pages(server: ServerProcess) -> Iterator[PageServer]:
    target = f"127.0.0.1:{server.port}"
    p = {"/attack.html": ATTACK % {"target": target}}
    if REPRO_PAGE.is_file():
        p["/repro.html"] = REPRO_PAGE.read_text().replace("127.0.0.1:8765", target)
    ps = PageServer(p)
    yield ps
    ps.close()


def open_pages(urls: list[str]) -> list[str]:
    """Load each page in headless chromium; what the attack page noted."""
    from playwright.sync_api import sync_playwright

    notes: list[str] = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS, headless=True)
        try:
            for url in urls:
                page = browser.new_page()
                page.goto(url)
                if url.endswith("attack.html"):
                    page.wait_for_function(
                        "document.getElementById('log').textContent.includes('done=1')",
                        timeout=20000,
                    )
                    notes += page.locator("#log").inner_text().splitlines()
                else:
                    page.wait_for_timeout(1500)
                page.close()
        finally:
            browser.close()
    return notes


@pytest.mark.slow
def test_page_of_another_origin_cannot_write(server: ServerProcess, pages: PageServer) -> None:
    reason = _browser_reason()
    if reason:
        pytest.skip(reason)
    before = httpx.get(server.url + "/api/edits").json()
    v0 = httpx.get(server.url + "/api/map").json()["version"]
    urls = [f"{pages.origin}/attack.html"]
    if REPRO_PAGE.is_file():
        urls.insert(0, f"{pages.origin}/repro.html")
    notes = open_pages(urls)
    # the browser saw every websocket refused and the CORS request blocked
    assert "ws/rosbridge=refused" in notes and "ws/=refused" in notes, notes
    assert "ws/ws=refused" in notes and "json=blocked" in notes, notes
    after = httpx.get(server.url + "/api/edits").json()
    assert after["edits"] == before["edits"]
    assert httpx.get(server.url + "/api/map").json()["version"] == v0
    assert httpx.get(server.url + "/healthz").json()["status"] == "ok"
    assert "refused" in server.log.read_text()


@pytest.mark.slow
def test_allowed_origin_may_write_with_json(tmp_path: Path, map_yaml: Path) -> None:
    reason = _browser_reason()
    if reason:
        pytest.skip(reason)
    content: dict[str, str] = {}
    ps = PageServer(content)  # the page's origin must be known before the server starts
    sp: ServerProcess | None = None
    try:
        sp = ServerProcess(["--map", str(map_yaml), "--allow-origin", ps.origin], tmp_path)
        content["/attack.html"] = ATTACK % {"target": f"127.0.0.1:{sp.port}"}
        notes = open_pages([f"{ps.origin}/attack.html"])
        edits = httpx.get(sp.url + "/api/edits").json()["edits"]
        # the CORS JSON POST and the websockets went through; text/plain did not (415)
        assert "json=200" in notes and "ws/rosbridge=open" in notes, notes
        ops = [(e["op"], e["action"], e.get("center")) for e in edits]
        assert ("circle", "keepout", [1.0, 1.0]) in ops, ops
        assert ("circle", "occupy", [2.0, 1.0]) in ops, ops  # rosbridge publish
        assert ("circle", "occupy", [2.0, 2.0]) in ops, ops  # /ws request
        assert sum(1 for o in ops if o[1] == "keepout") == 1  # only the JSON one
    finally:
        ps.close()
        if sp is not None:
            sp.stop()
