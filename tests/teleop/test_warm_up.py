"""The app builds at start-up what its first requests would otherwise build on the event loop's thread (the
control path's): after the lifespan's start-up, the first request of each kind (a route of each router, the
`/scene/` proxy, a sync route's thread pool, a 422) costs the loop only what any later one costs. Measured as
the calling thread's CPU time, so a loaded machine moves it little. And after `freeze_heap` a full collection of
the garbage collector walks only what came after start-up."""

from __future__ import annotations

import asyncio
import gc
import time

import httpx

from app.api.warm_up import UNMATCHED_PATH, VALIDATED_ROUTE, warm_up
from app.core.config import Settings
from app.core.heap import freeze_heap
from app.main import create_app

FIRST_REQUEST_CPU_MS = 6.0  # after the warm-up 1-2 ms; without it 10-16 ms for the first route of a router


def test_first_requests_after_start_up_cost_the_loop_little(tmp_path):
    app = create_app(Settings(viser=False, recordings_dir=tmp_path / "rec", models_dir=tmp_path / "models"))
    costs: dict[str, float] = {}

    async def main() -> None:
        async with app.router.lifespan_context(app):
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://127.0.0.1") as client:
                gc.disable()  # a full collection is not what this measures (see the last test)
                try:
                    for method, path, body in (("GET", "/api/training", None), ("GET", "/api/recordings", None),
                                               ("GET", "/scene/", None), ("POST", "/api/training", b"[")):
                        t0 = time.thread_time()
                        r = await client.request(method, path, content=body,
                                                 headers={"content-type": "application/json"} if body else None)
                        costs[f"{method} {path} {r.status_code}"] = (time.thread_time() - t0) * 1e3
                finally:
                    gc.enable()

    asyncio.run(main())
    assert set(costs) == {"GET /api/training 200", "GET /api/recordings 200", "GET /scene/ 503",
                          "POST /api/training 422"}, costs
    slow = {k: round(v, 1) for k, v in costs.items() if v > FIRST_REQUEST_CPU_MS}
    assert not slow, f"first requests after start-up used the loop's thread for over {FIRST_REQUEST_CPU_MS} ms: {slow}"


def test_warm_up_answers_and_passes_the_token_gate(tmp_path):
    app = create_app(Settings(viser=False, recordings_dir=tmp_path / "rec", models_dir=tmp_path / "models",
                              api_token="s3cret-token-for-tests"))
    statuses = asyncio.run(warm_up(app, "s3cret-token-for-tests"))
    assert statuses == {UNMATCHED_PATH: 404, "/api/health": 200, VALIDATED_ROUTE: 422}


def test_frozen_start_up_objects_leave_full_collections_short():
    """A full collection walks every tracked object; after `freeze_heap` it walks only what came later."""
    gc.collect()
    t0 = time.thread_time()
    gc.collect()
    before_ms = (time.thread_time() - t0) * 1e3
    try:
        frozen = freeze_heap()
        assert frozen > 50_000  # this process holds torch, numba, pydantic (threads left by earlier tests may
        # free a few frozen objects meanwhile: the count is not compared again)
        t0 = time.thread_time()
        gc.collect()
        after_ms = (time.thread_time() - t0) * 1e3
    finally:
        gc.unfreeze()  # the rest of the test session collects as before
    assert after_ms < before_ms / 5, (before_ms, after_ms)
