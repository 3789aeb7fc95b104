from __future__ import annotations

from fastapi import APIRouter, HTTPException, status

from app.api.deps import ServiceDep, TokenDep
from app.api.errors import responses
from app.teleop.servo_link import CommandFailed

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


@router.post("/reset", dependencies=[TokenDep], responses=responses(401, 409, 503))
async def reset(service: ServiceDep) -> dict:
    """Clear the e-stop (and a watchdog hold); the next target soft-starts from the measured pose. 409 when the
    arm's state is not known (a stale link), 503 while the servo loop restarts: the e-stop stays latched."""
    try:
        await service.reset()
    except CommandFailed as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
    return {"estopped": False}
