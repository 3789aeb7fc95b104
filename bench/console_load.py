"""The console's load for the latency benchmarks: headless browsers rendering the scene and scene clients that
only read, each in a process of their own (bench/scene_browsers.py, bench/scene_readers.py), and the page's own
reads (bench/page_readers.py)."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time

import httpx


def _wait_scene(port: int, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with contextlib.suppress(httpx.HTTPError):
            if httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=5).json().get("scene_path"):
                return
        time.sleep(0.3)
    raise TimeoutError("the scene's process did not start")


class Browsers:
    """`n` headless Chromium pages on `/scene/`, driven by bench/scene_browsers.py in a process of its own;
    `reload_every` > 0: the first page reloads the scene that often (a browser reconnecting mid-stream)."""

    def __init__(self, port: int, n: int, reload_every: float = 0.0) -> None:
        self.args = [sys.executable, "-m", "bench.scene_browsers", str(port), str(n), str(reload_every)]
        self.error: str | None = None
        self.reloads = 0

    def __enter__(self) -> Browsers:
        self.proc = subprocess.Popen(self.args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        first = self.proc.stdout.readline().strip()  # type: ignore[union-attr]
        if first != "ready":  # what failed, as JSON (or nothing: the process died)
            self.proc.kill()
            self.proc.communicate()
            self.error = json.loads(first)["error"] if first.startswith("{") else "the browsers' process died"
        return self

    def __exit__(self, *exc: object) -> None:
        if self.error is not None:
            return
        try:
            out, _ = self.proc.communicate(timeout=60)  # closing stdin ends them
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        lines = out.strip().splitlines()
        result = json.loads(lines[-1]) if lines else {"reloads": 0, "error": "the browsers' process printed nothing"}
        self.reloads, self.error = result["reloads"], result["error"]


class Readers:
    """`n` scene clients that stay connected and read everything Viser sends (bench/scene_readers.py, in a process
    of their own), through the app's `/scene/`; entered once each has received the whole scene."""

    def __init__(self, port: int, n: int) -> None:
        self.url, self.n = f"ws://127.0.0.1:{port}/scene", n
        self.read: list[int] = []

    def __enter__(self) -> Readers:
        self.proc = subprocess.Popen([sys.executable, "-m", "bench.scene_readers", self.url, str(self.n)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        if self.proc.stdout.readline().strip() != "ready":  # type: ignore[union-attr]
            self.proc.kill()
            raise RuntimeError(f"the {self.n} scene clients did not receive the scene")
        return self

    def __exit__(self, *exc: object) -> None:
        out, _ = self.proc.communicate(timeout=30)  # closing stdin ends them
        lines = out.strip().splitlines()
        self.read = json.loads(lines[-1]) if lines else []


class PageReaders:
    """The page's status socket and `per_s` REST reads a second (bench/page_readers.py, a process of its own)."""

    def __init__(self, port: int, per_s: float = 20.0) -> None:
        self.args = [sys.executable, "-m", "bench.page_readers", str(port), str(per_s)]
        self.counts: dict = {}

    def __enter__(self) -> PageReaders:
        self.proc = subprocess.Popen(self.args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        if self.proc.stdout.readline().strip() != "ready":  # type: ignore[union-attr]
            self.proc.kill()
            raise RuntimeError("the page's readers did not start")
        return self

    def __exit__(self, *exc: object) -> None:
        out, _ = self.proc.communicate(timeout=30)
        lines = out.strip().splitlines()
        self.counts = json.loads(lines[-1]) if lines else {}
