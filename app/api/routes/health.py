from __future__ import annotations

import time

from fastapi import APIRouter

from app import __version__
from app.api.deps import ServiceDep
from app.teleop.service import TeleopService

router = APIRouter(prefix="/api", tags=["health"])


@router.get("/health")
def health(service: ServiceDep) -> dict:
    """Liveness and a one-look summary: model, operator, subscribers, safety."""
    return health_summary(service)


def health_summary(service: TeleopService) -> dict:
    """What `GET /api/health` answers (and `/ws/status` pushes)."""
    arm = service.arm
    return {
        "status": "ok",
        "version": __version__,
        "robot": service.description.name,
        "driver": service.settings.driver,
        "model": service.active.id if service.active else None,
        "operator": service.live.source.public(),
        "subscribers": len(service.hub.subscribers),
        "estopped": arm.estopped,
        "estop_reason": arm.estop_reason or None,
        "holding": arm.holding,
        "counters": dict(service.counters),
        "uptime_s": round(time.time() - service.started, 1),
        "viser_port": service.console_port,  # the console's scene (None: not running)
        "scene_path": "/scene/" if service.console_port else None,  # the scene on this port
        # the scene's process: renders/s, render cost, lag behind the latest target (ms); None: not running
        "scene": service.scene_stats,
        "scene_sockets": service.scene_sockets,  # browsers' scene sockets relayed to Viser: since the start, open now
        "token_required": service.settings.api_token is not None,  # every route but this one needs it then
        # the servo loop's priority: {"policy": "fifo" | "nice" | "normal", "value", "detail": why not fifo}
        "realtime": service.servo.ready.realtime if service.servo.ready else None,
        "servo": servo_summary(service),
        # a driver with a link to a real controller (the ros2 driver): connected, stale, following error, ...
        "link": arm.link,
        "event_loop": service.event_loop_name,  # the web process's event loop: "uvloop" or "asyncio"
    }


def servo_summary(service: TeleopService) -> dict:
    """The servo loop: alive, its rate (Hz), its driver, its tick, how late its ticks ran over the last 10 s (us:
    p50, p99, max), the ticks it skipped after a stall, the frames it used and those a newer one superseded, the
    workcell objects its collision guard checks (None: collision checking off)."""
    link, status = service.servo, service.arm.status
    out = {**link.public(), "rate_hz": link.ready.rate_hz if link.ready else None,
           "driver": link.ready.driver if link.ready else None}
    if status is not None:
        out.update(tick=status.tick, late_us=status.late_us, overruns=status.overruns, frames=status.frames,
                   ready=status.ready, armed=status.armed,
                   collision=None if status.collision is None else {"objects": status.collision["objects"]})
    return out
