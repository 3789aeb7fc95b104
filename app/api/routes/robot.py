from __future__ import annotations

from fastapi import APIRouter

from app.api.deps import ServiceDep, TokenDep
from app.api.errors import responses

router = APIRouter(prefix="/api/robot", tags=["robot"])


@router.get("/state")
def robot_state(service: ServiceDep) -> dict:
    """Measured joints, velocities, the accepted target, the tool pose and the safety state."""
    return service.robot_state()


@router.post("/estop", dependencies=[TokenDep], responses=responses(401))
def estop(service: ServiceDep) -> dict:
    """Latch the e-stop: every target is refused and the robot holds until `POST /api/robot/reset`."""
    service.estop("api")
    return {"estopped": True}


@router.post("/reset", dependencies=[TokenDep], responses=responses(401))
def reset(service: ServiceDep) -> dict:
    """Clear the e-stop (and a watchdog hold); the next target soft-starts from the current pose."""
    service.reset()
    return {"estopped": False}
