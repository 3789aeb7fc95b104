"""A real browser (headless Chromium) opens the console and the plain page, and sees the robot move.

Skips when Chromium is not installed, unless EMBODY_REQUIRE_BROWSER=1 (CI), then it fails. Playwright never
downloads a browser here: it is pointed at the system's /usr/bin/chromium.
"""

from __future__ import annotations

import asyncio
import os
import shutil
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
import websockets

from tests.recording.bundles import ensure_bundle
from tests.teleop.helpers import NEUTRAL, frame

CHROMIUM = os.environ.get("EMBODY_CHROMIUM", "/usr/bin/chromium")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--use-angle=swiftshader"]


def _require_browser() -> None:
    if not Path(CHROMIUM).exists() or shutil.which(CHROMIUM) is None:
        if os.environ.get("EMBODY_REQUIRE_BROWSER") == "1":
            pytest.fail(f"EMBODY_REQUIRE_BROWSER=1 but {CHROMIUM} is missing (apt-get install -y chromium)")
        pytest.skip(f"{CHROMIUM} is not installed (apt-get install -y chromium)")
    pytest.importorskip("playwright.sync_api")



def _reach(seq: int, n: int) -> list[float]:
    """A big, slow arm motion: shoulder abduction and elbow flexion swing by tens of degrees."""
    a = list(NEUTRAL)
    phase = np.sin(np.pi * seq / n)
    a[3] += 60.0 * phase  # shoulder abduction
    a[5] -= 40.0 * phase  # shoulder flexion
    a[8] += 50.0 * phase  # elbow flexion
    return a


async def _stream(url: str, n: int, rate_hz: float = 60.0) -> None:
    async with websockets.connect(url) as op:
        await op.recv()
        t0 = time.perf_counter()
        for seq in range(n):
            delay = t0 + seq / rate_hz - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            await op.send(frame(seq, _reach(seq, 2 * n)))  # ends at the motion's peak


def _scene_pixels(page) -> np.ndarray:
    """The 3D view as an (H, W, 3) array, without the panel on the right and the notification corner."""
    from io import BytesIO

    from PIL import Image

    img = np.asarray(Image.open(BytesIO(page.screenshot())).convert("RGB")).astype(np.int16)
    h, w, _ = img.shape
    return img[int(0.35 * h):, : int(0.7 * w)]


def _changed(a: np.ndarray, b: np.ndarray) -> float:
    return float((np.abs(a - b).max(axis=2) > 24).mean())


@pytest.mark.slow
def test_console_scene_shows_the_robot_moving_when_frames_arrive(tmp_path):
    _require_browser()
    from playwright.sync_api import sync_playwright

    from tests.live import run_server, server_settings

    ensure_bundle(tmp_path / "models")
    with run_server(server_settings(tmp_path, viser=True, viser_port=0)) as live:  # the scene's port from the OS
        console = live.app.state.console  # the scene's process, as the service sees it
        assert console is not None and console.wait_ready(90) and console.port != 0
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            try:
                page = browser.new_page(viewport={"width": 1400, "height": 900})
                page.goto(live.http_url + "/scene/")  # through the app's port, as the page embeds it
                page.wait_for_selector("canvas", timeout=30_000)
                page.get_by_text("E-STOP").first.wait_for(timeout=30_000)  # the panel arrived: the scene is in
                # meshes uploaded and drawn: on a loaded machine that can take longer, so wait (up to 20 s)
                # until two views a second apart agree, and judge steadiness on that pair
                time.sleep(3.0)
                still_a = _scene_pixels(page)
                for _ in range(20):
                    time.sleep(1.0)
                    still_b = _scene_pixels(page)
                    if _changed(still_a, still_b) < 0.002:
                        break
                    still_a = still_b
                updates_before = console.last_stats.robot_updates
                # playwright's sync API owns this thread's event loop: stream from another thread
                # 4 s of frames at 60 Hz: a scene process starved to a third of its 30 Hz (a contended host)
                # still writes the arm's joints more than the 20 times checked below
                sender = threading.Thread(target=lambda: asyncio.run(_stream(live.operator_url, 240)))
                sender.start()
                sender.join(timeout=30)
                time.sleep(1.5)  # the last frames rendered, and the scene's once-a-second report in
                moved = _scene_pixels(page)
                page.screenshot(path=str(tmp_path / "console.png"))
                page.close()  # its scene keeps rendering in software: on a busy machine it starves the next page

                # The plain page: the scene embedded, the model and the recording lists filled.
                page2 = browser.new_page(viewport={"width": 1400, "height": 1000})
                page2.goto(live.http_url + "/")
                page2.wait_for_selector("#models tbody tr", timeout=60_000)
                iframe_src = page2.get_attribute("#scene", "src", timeout=60_000)
                page2.screenshot(path=str(tmp_path / "page.png"))
                requests_outside: list[str] = []
                page2.on("request", lambda r: requests_outside.append(r.url)
                         if not r.url.startswith(("http://127.0.0.1", "ws://127.0.0.1", "data:", "blob:")) else None)
                page2.reload(wait_until="domcontentloaded")  # the embedded scene keeps loading meshes
                page2.wait_for_selector("#models tbody tr", timeout=60_000)

                # The status comes pushed on /ws/status: once its socket is open the page polls no route, and a
                # recording started elsewhere shows up in its list.
                page2.wait_for_function("() => statusSocket !== null", timeout=30_000)
                polls: list[str] = []
                page2.on("request", lambda r: polls.append(r.url) if "/api/" in r.url else None)
                rec = httpx.post(live.http_url + "/api/recordings", json={"name": "seen-by-the-page"}).json()["id"]
                page2.wait_for_selector(f"#recordings tbody tr:has-text('{rec}')", timeout=30_000)
                time.sleep(4.5)  # two of the old polling's periods
                httpx.post(f"{live.http_url}/api/recordings/{rec}/stop")
            finally:
                browser.close()
        stats = console.stats()
        updates_after = console.last_stats.robot_updates

    still = _changed(still_a, still_b)
    motion = _changed(still_b, moved)
    assert still < 0.002, f"{still:.2%} of the view changed with no frames: the scene is not steady"
    assert motion > 0.01, f"only {motion:.2%} of the view changed while the arm moved"
    assert updates_after > updates_before + 20  # the joint nodes were written as targets came in
    assert iframe_src == "/scene/"  # the scene through the app's own port
    assert requests_outside == []  # nothing from a CDN or the internet
    assert polls == []  # the pushed status replaced the page's four polls every 2 s
    assert stats["cpu_ms"] > 0.0, stats  # a render's own CPU time, reported (its cost: bench/bench_console.py)
