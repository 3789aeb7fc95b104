from __future__ import annotations

import time

from fastapi import APIRouter

from app import __version__
from app.api.deps import ServiceDep
from app.core import thread_priority
from app.teleop.service import TeleopService

router = APIRouter(prefix="/api", tags=["health"])


@router.get("/health")
def health(service: ServiceDep) -> dict:
    """Liveness and a one-look summary: model, operator, subscribers, safety."""
    return health_summary(service)


def health_summary(service: TeleopService) -> dict:
    """What `GET /api/health` answers (and `/ws/status` pushes)."""
    return {
        "status": "ok",
        "version": __version__,
        "robot": service.description.name,
        "model": service.active.id if service.active else None,
        "operator": service.live.source.public(),
        "subscribers": len(service.hub.subscribers),
        "estopped": service.safety.estopped,
        "holding": service.safety.holding,
        "counters": dict(service.counters),
        "uptime_s": round(time.time() - service.started, 1),
        "viser_port": service.console_port,  # the console's scene (None: not running)
        "scene_path": "/scene/" if service.console_port else None,  # the scene on this port
        # the scene's process: renders/s, render cost, lag behind the latest target (ms); None: not running
        "scene": service.scene_stats,
        "scene_sockets": service.scene_sockets,  # handed to the scene's process / proxied here, since the start
        "token_required": service.settings.api_token is not None,  # every route but this one needs it then
        # --realtime: the control path's scheduling policy ({"policy": "fifo" | "nice" | "normal", ...})
        "realtime": None if service.priority is None else {**service.priority.public(),
                                                            "threads": thread_priority.followers()},
        # the control path's scheduler slice (--control-slice-us; app/core/sched_slice.py): {"slice_us": what the
        # kernel reports, "custom": whether it is the one asked for, "detail"}; None: none asked for
        "control_slice": None if service.slice is None else service.slice.public(),
        # the control path's event loop: "uvloop" or "asyncio" (--event-loop)
        "event_loop": service.event_loop_name,
        # --busy-poll: None when off; else whether the loop spins now (frames within the last second) and the
        # rehearsals it ran while spinning (with the prewarm)
        "busy_poll": None if service.busy_poller is None else service.busy_poller.public(),
        # the hot path's rehearsals before each frame (--no-prewarm: None): counts, the stream's period, the lead
        "prewarm": None if service.prewarmer is None else {**service.prewarmer.public(),
                                                           "rehearsal_errors": service.rehearsal_errors},
    }
