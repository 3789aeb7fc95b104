"""Wire the FastAPI app: the service, the routes, the sockets, the plain page at `/`, the Viser console (proxied
at `/scene/`), the token rule for reads and the control path's priority."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator

from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

from app import __version__
from app.api import ws
from app.api.openapi import document_messages
from app.api.origin_guard import OriginGuard, OriginRules
from app.api.routes import health, models, recordings, robot, scene, scene_proxy, status, training
from app.api.token_gate import TokenGate
from app.api.warm_up import warm_up
from app.console.host import start_console
from app.console.targets import TARGETS
from app.core import sched_slice, thread_priority
from app.core.config import Settings
from app.core.heap import freeze_heap
from app.core.paths import static_dir
from app.core.realtime import raise_priority
from app.recording.foxglove import target_boxes
from app.robots.driver import RobotDriver
from app.teleop.demo_feed import run_demo_operator
from app.teleop.service import TeleopService

log = logging.getLogger("embody")


def create_app(settings: Settings | None = None, driver: RobotDriver | None = None) -> FastAPI:
    settings = settings or Settings()
    service = TeleopService(settings, driver=driver, scene_targets=target_boxes(TARGETS))

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if settings.realtime:  # on the event loop's thread: the control path's
            service.priority = raise_priority()
            thread_priority.grant(service.priority.policy, service.priority.value)  # its process's other threads
            log.info("control path priority: %s", service.priority)
        if settings.control_slice_us:  # on the event loop's thread too; its followers' likewise
            service.slice = sched_slice.request(settings.control_slice_us * 1000)
            if service.slice.custom:
                thread_priority.grant_slice(settings.control_slice_us * 1000)
            log.debug("control path slice: %s", service.slice)
        await service.start()
        await warm_up(app, settings.api_token)  # what the first requests would build, before anyone streams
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
        if getattr(app.state, "freeze_heap", False):  # `embody serve`: its process is the service's alone
            log.debug("%d start-up objects frozen", freeze_heap())
        try:
            yield
        finally:
            if demo_task:
                demo_task.cancel()
            if console is not None:
                console.stop()
            for hook in getattr(app.state, "shutdown_hooks", []):
                hook()
            await service.stop()
            if settings.realtime:
                thread_priority.revoke()
            thread_priority.grant_slice(0)

    app = FastAPI(title="embody", version=__version__, lifespan=lifespan,
                  description="Teleoperate a redundant 7-DOF arm with a person's own arm. WebSockets: "
                  "`/ws/operator` (frames in), `/ws/robot` (targets and events out) and `/ws/status` (the page's "
                  "status, pushed); their messages' schemas are among the components (`OperatorFrame`, "
                  "`TargetMessage`, `StatusMessage`, ...).")
    document_messages(app)
    app.state.service = service
    app.state.shutdown_hooks = []
    for module in (health, robot, models, training, recordings, scene, status):
        app.include_router(module.router)
    app.include_router(ws.router)
    app.include_router(scene_proxy.router)
    app.add_middleware(TokenGate, expected=lambda: service.settings.api_token)
    app.add_middleware(scene_proxy.HandOffFirst)  # outside the gate: it applies the same rule itself
    app.add_middleware(OriginGuard, rules=OriginRules(settings))  # outermost: no other site's page gets in

    static = static_dir()
    if (static / "index.html").exists():
        app.mount("/static", StaticFiles(directory=static), name="static")

        @app.get("/", include_in_schema=False)
        def index() -> FileResponse:
            return FileResponse(static / "index.html")

    return app
