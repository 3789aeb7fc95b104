"""What the app builds on its first requests, built at start-up instead, before any client streams.

FastAPI builds each included router's routes (their pydantic models and validators) the first time a request is
matched against them, and the first request of each kind pays for its machinery (the worker threads of sync
routes, the validation-error response), all on the event loop's thread, which is the control path's: a stall of
the robot's stream at the first retrain, the first `/scene/` page or socket, the first bad request. `warm_up(app)`
sends three requests through the app in process during the lifespan's start-up: one that matches no route (every
router builds its routes), the health check (a sync route: the thread pool), and a request with a body that is
not JSON to a mutating route (the 422 path; nothing runs).
"""

from __future__ import annotations

import logging
import time
from typing import Any

import httpx

log = logging.getLogger("embody")

UNMATCHED_PATH = "/__embody_warm_up__"
#: A mutating route whose body is validated before it runs: a body that is not JSON answers 422 and does nothing.
VALIDATED_ROUTE = "/api/training"


async def warm_up(app: Any, token: str | None = None) -> dict[str, int]:
    """Send the warm-up requests through `app` (ASGI, in process); their status codes by path. Never raises:
    a failed warm-up only leaves the first requests slower."""
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    statuses: dict[str, int] = {}
    t0 = time.perf_counter()
    try:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://127.0.0.1", headers=headers) as client:
            statuses[UNMATCHED_PATH] = (await client.get(UNMATCHED_PATH)).status_code
            statuses["/api/health"] = (await client.get("/api/health")).status_code
            statuses[VALIDATED_ROUTE] = (await client.post(
                VALIDATED_ROUTE, content=b"not json", headers={"content-type": "application/json"})).status_code
    except Exception:  # noqa: BLE001 - the service runs without it
        log.exception("warm-up failed: the first requests will be slower")
    log.debug("routes warmed in %.0f ms: %s", (time.perf_counter() - t0) * 1e3, statuses)
    return statuses

