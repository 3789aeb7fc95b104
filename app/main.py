"""Wire the FastAPI app: the service (and with it the servo loop's process), the routes, the sockets, the plain
page at `/`, the Viser console (proxied at `/scene/`), the Host and Origin rules and the token rule."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator

from fastapi import FastAPI, Request
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from app import __version__
from app.api.openapi import document_messages
from app.api.origin_guard import OriginGuard, OriginRules
from app.api.routers import ROUTERS
from app.api.token_gate import TokenGate
from app.console.host import start_console
from app.console.targets import TARGETS
from app.core.config import Settings
from app.core.paths import static_dir
from app.recording.foxglove import target_boxes
from app.teleop.build import build_service
from app.teleop.demo_feed import run_demo_operator
from app.teleop.servo_link import ServoDown

log = logging.getLogger("embody")


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    service = build_service(settings, scene_targets=target_boxes(TARGETS))

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await service.start()  # the servo loop's process, with the model
        console = None
        if settings.viser:
            try:
                console = start_console(service, settings.viser_port)  # the scene's own process
            except ModuleNotFoundError as exc:
                log.warning("console not available: %s", exc)
        demo_task = None
        if settings.demo:
            url = f"ws://127.0.0.1:{settings.port}/ws/operator"
            demo_task = asyncio.create_task(run_demo_operator(url, settings.api_token), name="embody-demo")
        app.state.console = console
        try:
            yield
        finally:
            if demo_task:
                demo_task.cancel()
            if console is not None:
                console.stop()
            await service.stop()

    app = FastAPI(title="embody", version=__version__, lifespan=lifespan,
                  description="Teleoperate a redundant 7-DOF arm with a person's own arm. WebSockets: "
                  "`/ws/operator` (frames in), `/ws/robot` (targets and events out) and `/ws/status` (the page's "
                  "status, pushed); their messages' schemas are among the components (`OperatorFrame`, "
                  "`TargetMessage`, `StatusMessage`, ...).")
    document_messages(app)

    @app.exception_handler(ServoDown)
    async def servo_down(request: Request, exc: ServoDown) -> JSONResponse:  # a command the loop could not take
        return JSONResponse({"detail": str(exc)}, status_code=503)

    app.state.service = service
    for router in ROUTERS:
        app.include_router(router)
    app.add_middleware(TokenGate, expected=lambda: service.settings.api_token)
    app.add_middleware(OriginGuard, rules=OriginRules(settings))  # outermost: no other site's page gets in

    static = static_dir()
    if (static / "index.html").exists():
        app.mount("/static", StaticFiles(directory=static), name="static")

        @app.get("/", include_in_schema=False)
        def index() -> FileResponse:
            return FileResponse(static / "index.html")

    return app
