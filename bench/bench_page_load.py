"""The page at `/` in headless Chromium: how soon it, and the scene embedded in it, are interactive, and where the
time goes.

A served console (the service, the scene's process, the `/scene/` proxy) is opened in Debian's Chromium
(software WebGL: `--disable-gpu`, SwiftShader) once to warm the browser, then `runs` times in fresh pages. Per
load: the page's own E-STOP showing, the scene's E-STOP showing inside the page's iframe (the scene
interactive), the browser's CPU seconds over the load (its processes' user + system time, less sensitive to the
machine's other load than the wall clock), the bytes of the scene's page (as sent, compressed) and of the
scene's socket until the scene was interactive. Side by side, the floor: a bare Viser server with one button,
opened directly, the same way. The 1-minute load average is read before and after.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path

CHROMIUM = os.environ.get("EMBODY_CHROMIUM", "/usr/bin/chromium")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--use-angle=swiftshader"]
VIEWPORT = {"width": 1400, "height": 900}


def _browser_cpu_s() -> float:
    """User + system seconds of this process's descendants (the Playwright driver and Chromium's processes)."""
    procs: dict[int, tuple[int, float]] = {}
    tick = os.sysconf("SC_CLK_TCK")
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            fields = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        procs[int(entry)] = (int(fields[1]), (int(fields[11]) + int(fields[12])) / tick)
    mine = {os.getpid()}
    grew = True
    while grew:
        grew = False
        for pid, (parent, _) in procs.items():
            if parent in mine and pid not in mine:
                mine.add(pid)
                grew = True
    return sum(procs[pid][1] for pid in mine if pid != os.getpid())


def _load(browser, url: str, embedded: bool) -> dict[str, float]:
    page = browser.new_page(viewport=VIEWPORT)
    got = {"socket": 0, "scene_page": 0}
    t0 = time.perf_counter()
    done = {"scene": float("inf")}

    def on_socket(ws) -> None:
        def count(payload) -> None:
            if time.perf_counter() - t0 < done["scene"]:
                got["socket"] += len(payload)
        ws.on("framereceived", count)

    def on_response(response) -> None:
        if response.url.rstrip("/").endswith("/scene") or (not embedded and response.url == url):
            got["scene_page"] = int(response.headers.get("content-length", 0))

    page.on("websocket", on_socket)
    page.on("response", on_response)
    cpu0 = _browser_cpu_s()
    t0 = time.perf_counter()
    page.goto(url)
    if embedded:
        page.locator("#estop").wait_for(timeout=60_000)
        page_s = time.perf_counter() - t0
        page.frame_locator("#scene").get_by_text("E-STOP").first.wait_for(timeout=60_000)
    else:
        page.get_by_text("E-STOP").first.wait_for(timeout=60_000)
        page_s = time.perf_counter() - t0
    scene_s = time.perf_counter() - t0
    done["scene"] = scene_s
    cpu = _browser_cpu_s() - cpu0
    page.close()
    return {"page_s": page_s, "scene_s": scene_s, "cpu_s": cpu, "socket_mb": got["socket"] / 1e6,
            "scene_page_mb": got["scene_page"] / 1e6}


def _median(rows: list[dict[str, float]], key: str) -> float:
    return statistics.median(r[key] for r in rows)


def run(quick: bool = False, runs: int | None = None) -> str:
    import viser
    from playwright.sync_api import sync_playwright

    from tests.live import run_server, server_settings
    from tests.recording.bundles import ensure_bundle

    if not Path(CHROMIUM).exists():
        return f"## Page load in headless Chromium\n\nNot measured: no Chromium at {CHROMIUM} (apt-get install chromium)."
    runs = runs or (2 if quick else 5)
    load_before = os.getloadavg()[0]
    results: dict[str, list[dict[str, float]]] = {}
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as p:
        ensure_bundle(Path(tmp) / "models")
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            bare = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
            bare.gui.add_button("E-STOP")
            bare_url = f"http://127.0.0.1:{bare.get_port()}/"
            try:
                _load(browser, bare_url, embedded=False)  # warms the browser
                results["bare Viser, one button (the floor)"] = [_load(browser, bare_url, False) for _ in range(runs)]
            finally:
                bare.stop()
            for visual in ("mesh", "primitive"):
                settings = server_settings(Path(tmp), viser=True, viser_port=0, robot_visual=visual)
                with run_server(settings) as live:
                    assert live.app.state.console.wait_ready(90)
                    _load(browser, f"{live.http_url}/", embedded=True)  # the proxy's page cache, warm
                    results[f"the console at / ({visual} arm)"] = [_load(browser, f"{live.http_url}/", True)
                                                                  for _ in range(runs)]
        finally:
            browser.close()
    load_after = os.getloadavg()[0]
    lines = [
        "## Page load in headless Chromium",
        "",
        f"`python -m bench.bench_page_load` (or `python -m bench --only page_load`): {runs} loads each in fresh pages of one warm headless Chromium "
        f"(software WebGL), viewport {VIEWPORT['width']}x{VIEWPORT['height']}; medians. Load average "
        f"{load_before:.1f} before, {load_after:.1f} after, on this 2-core machine. Page: its own E-STOP shown; "
        "scene: the E-STOP of the scene embedded from `/scene/` shown (interactive); CPU: the browser's "
        "seconds over the load; bytes: the scene's page as sent (gzip) and its socket until interactive. "
        "Target: the scene interactive within 3 s.",
        "",
        "| what | page (s) | scene (s) | min scene (s) | browser CPU (s) | scene page (MB) | socket (MB) |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, rows in results.items():
        lines.append(f"| {label} | {_median(rows, 'page_s'):.2f} | {_median(rows, 'scene_s'):.2f} | "
                     f"{min(r['scene_s'] for r in rows):.2f} | {_median(rows, 'cpu_s'):.2f} | "
                     f"{_median(rows, 'scene_page_mb'):.2f} | {_median(rows, 'socket_mb'):.2f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(run())
