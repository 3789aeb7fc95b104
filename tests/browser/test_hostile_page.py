"""A real page of another origin, in a real browser, against the running service (app/api/origin_guard.py and
app/console/scene_secret.py): headless Chromium loads a page from a second HTTP server on another loopback port,
and that page runs `fetch` and `new WebSocket` against every door of the service and of Viser's own port. It can
drive nothing, reset nothing and read nothing. A rebinding name (evil.example resolved to 127.0.0.1 by the
browser) reads nothing either."""

from __future__ import annotations

import asyncio
import http.server
import json
import threading

import httpx
import pytest
import websockets

from tests.browser.test_console_browser import ARGS, CHROMIUM, _require_browser
from tests.live import fresh_status, run_server, server_settings
from tests.recording.bundles import ensure_bundle
from tests.teleop.helpers import NEUTRAL, frame

PAGE = """<!doctype html><html><body><script>
const S = "http://127.0.0.1:%(port)d", W = "ws://127.0.0.1:%(port)d", V = "ws://127.0.0.1:%(viser)d";
const results = {};
async function tryFetch(name, url, init) {
  try { const r = await fetch(url, init); results[name] = {status: r.status, type: r.type, body: await r.text()}; }
  catch (e) { results[name] = {error: String(e)}; }
}
function trySocket(name, url, send, protocols) {
  return new Promise(done => {
    const events = [];
    let ws;
    try { ws = protocols ? new WebSocket(url, protocols) : new WebSocket(url); }
    catch (e) { results[name] = {error: String(e)}; return done(); }
    ws.onopen = () => { events.push("open"); for (const m of send || []) ws.send(m); };
    ws.onmessage = e => events.push(typeof e.data === "string" ? e.data.slice(0, 200) : "binary");
    ws.onerror = () => events.push("error");
    ws.onclose = e => { results[name] = {events, code: e.code}; done(); };
    setTimeout(() => { try { ws.close(); } catch (e) {} }, 3000);
  });
}
async function attack() {
  const frame = JSON.stringify({type: "frame", seq: 1, angles: %(angles)s});
  await tryFetch("reset", S + "/api/robot/reset", {method: "POST", mode: "no-cors"});
  await tryFetch("reset_text", S + "/api/robot/reset",
                 {method: "POST", mode: "no-cors", headers: {"Content-Type": "text/plain"}, body: "{}"});
  await tryFetch("activate", S + "/api/models/%(model)s/activate", {method: "POST", mode: "no-cors"});
  await tryFetch("record", S + "/api/recordings",
                 {method: "POST", mode: "no-cors", headers: {"Content-Type": "text/plain"}, body: "{}"});
  await tryFetch("train", S + "/api/training",
                 {method: "POST", mode: "no-cors", headers: {"Content-Type": "text/plain"}, body: "{}"});
  await tryFetch("read", S + "/api/recordings");
  await tryFetch("download", S + "/api/models/%(model)s/download");
  await trySocket("operator", W + "/ws/operator", [JSON.stringify({type: "hello", takeover: true}), frame]);
  await trySocket("robot", W + "/ws/robot");
  await trySocket("status", W + "/ws/status");
  await trySocket("scene", W + "/scene", [], ["%(subprotocol)s"]);
  await trySocket("viser", V + "/", [], ["%(subprotocol)s"]);
  window.__results = results;
}
attack();
</script></body></html>"""


def _serve_page(html: str) -> tuple[http.server.ThreadingHTTPServer, int]:
    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 (http.server's name)
            body = html.encode()
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args) -> None:
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, server.server_address[1]


async def _hold_the_operator_slot(url: str, stop: threading.Event) -> list[str]:
    """A real bridge driving (no Origin): what it was told while the page attacked."""
    told = []
    async with websockets.connect(url) as ws:
        told.append(await ws.recv())
        seq = 0
        while not stop.is_set():
            await ws.send(frame(seq, NEUTRAL))
            seq += 1
            try:
                while True:
                    told.append(await asyncio.wait_for(ws.recv(), 0.02))
            except TimeoutError:
                pass
    return told


@pytest.mark.slow
def test_a_page_of_another_origin_can_drive_reset_and_read_nothing(tmp_path):
    _require_browser()
    import viser
    from playwright.sync_api import sync_playwright

    ensure_bundle(tmp_path / "models")
    with run_server(server_settings(tmp_path, viser=True, viser_port=0)) as live:
        console = live.app.state.console
        assert console is not None and console.wait_ready(90)
        service = live.service
        model = service.active.id
        assert httpx.post(live.http_url + "/api/robot/estop").status_code == 200  # latched: may it be cleared?
        stop = threading.Event()
        told: list[str] = []
        bridge = threading.Thread(target=lambda: told.extend(
            asyncio.run(_hold_the_operator_slot(live.operator_url, stop))))
        bridge.start()
        page_server, page_port = _serve_page(PAGE % {
            "port": live.port, "viser": console.port, "model": model, "angles": json.dumps(list(NEUTRAL)),
            "subprotocol": f"viser-v{viser.__version__}"})
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM,
                                            args=[*ARGS, "--host-resolver-rules=MAP evil.example 127.0.0.1"])
                try:
                    page = browser.new_page()
                    page.goto(f"http://127.0.0.1:{page_port}/")
                    page.wait_for_function("() => window.__results !== undefined", timeout=60_000)
                    results = page.evaluate("() => window.__results")
                    rebound = browser.new_page()  # DNS rebinding: the attacker's name now resolves here
                    rebound_status = {path: rebound.goto(f"http://evil.example:{live.port}{path}").status
                                      for path in ("/", "/api/recordings", f"/api/models/{model}/download")}
                finally:
                    browser.close()
        finally:
            page_server.shutdown()
            stop.set()
            bridge.join(10)
        recordings = httpx.get(live.http_url + "/api/recordings").json()
        jobs = httpx.get(live.http_url + "/api/training").json()
        estopped, active, operator = fresh_status(service).estopped, service.active.id, service.operator.current

    # drove nothing, reset nothing: the latch holds, the model, the recordings, the jobs and the operator are as
    # they were
    assert estopped and active == model and recordings == [] and jobs == []
    assert operator is None or "127.0.0.1" in operator.name
    assert not any('"kind":"operator"' in t.replace(" ", "") for t in told), told  # the bridge was never taken over
    for name in ("reset", "reset_text", "activate", "record", "train"):
        assert results[name].get("type") == "opaque" or "error" in results[name], (name, results[name])
    # read nothing: a cross-origin read fails, and no socket ever opened
    for name in ("read", "download"):
        assert "error" in results[name], (name, results[name])
    for name in ("operator", "robot", "status", "scene", "viser"):
        assert "open" not in results[name]["events"], (name, results[name])
    assert all(status == 403 for status in rebound_status.values()), rebound_status
