"""Headless Chromium pages on the scene, driven from a process of their own (Playwright's client never shares the
measuring client's interpreter): `python -m bench.scene_browsers PORT N [RELOAD_EVERY_S]` opens N pages of
Debian's Chromium (software WebGL) on `http://127.0.0.1:PORT/scene/`, waits for each one's E-STOP and 3 s more
(the meshes drawn), prints `ready`, and keeps them rendering until stdin closes; with RELOAD_EVERY_S > 0 the first
page reloads the scene that often (a browser reconnecting mid-stream). Then it prints one JSON line:
{"reloads": n, "error": null or what failed}; a failure before `ready` prints that line instead of `ready`."""

from __future__ import annotations

import json
import sys
import threading
import time

from bench.bench_page_load import ARGS, CHROMIUM


def main(port: int, n: int, reload_every: float) -> dict:
    from playwright.sync_api import sync_playwright

    stop = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
    reloads = 0
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            pages = []
            for _ in range(n):
                page = browser.new_page(viewport={"width": 1200, "height": 800})
                page.goto(f"http://127.0.0.1:{port}/scene/")
                page.get_by_text("E-STOP").first.wait_for(timeout=120_000)
                pages.append(page)
            time.sleep(3.0)  # the meshes drawn
            print("ready", flush=True)
            next_reload = time.monotonic() + reload_every
            while not stop.wait(0.1):
                if reload_every and time.monotonic() >= next_reload:
                    pages[0].reload()
                    reloads += 1
                    next_reload = time.monotonic() + reload_every
            browser.close()
    except Exception as exc:  # noqa: BLE001 - reported in the bench's row
        return {"reloads": reloads, "error": f"{type(exc).__name__}: {exc}"}
    return {"reloads": reloads, "error": None}


if __name__ == "__main__":
    result = main(int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]) if len(sys.argv) > 3 else 0.0)
    print(json.dumps(result), flush=True)
