"""The workcell the safety filter keeps the arm away from: `GET /api/scene`, `PUT /api/scene`.

`PUT` takes the whole scene (app/robots/workcell.py's format), validates all of it, and swaps it in between two
commands (the safety filter's scene and, with the physics driver, the simulation's contact geometry), or refuses
it (401 token, 413 larger than `MAX_SCENE_BYTES`, 422 invalid: every problem listed, or one the physics cannot be
built on) with both unchanged.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Request
from pydantic import ValidationError

from app.api.deps import ServiceDep, TokenDep
from app.api.errors import responses
from app.robots.driver import SceneModelError
from app.robots.workcell import MAX_OBJECTS, SCENE_ADAPTER

router = APIRouter(prefix="/api/scene", tags=["scene"])

#: bytes; a scene of MAX_OBJECTS objects with long names fits several times over
MAX_SCENE_BYTES = 256 * 1024


def _problems(err: ValidationError) -> str:
    lines = [f"{'.'.join(str(p) for p in e['loc']) or 'body'}: {e['msg']}" for e in err.errors()[:20]]
    more = err.error_count() - len(lines)
    return "invalid scene: " + "; ".join(lines) + (f"; and {more} more" if more > 0 else "")


@router.get("")
def get_scene(service: ServiceDep) -> dict[str, Any]:
    """The workcell in use (objects with name, shape, size, pose, enabled)."""
    return service.scene.model_dump(mode="json")


@router.put("", dependencies=[TokenDep], responses=responses(401, 413, 422, 503))
async def put_scene(request: Request, service: ServiceDep) -> dict[str, Any]:
    """Replace the workcell: validated in full, then swapped in whole; on any error nothing changes."""
    body = await request.body()
    if len(body) > MAX_SCENE_BYTES:
        raise HTTPException(413,
                            f"scene larger than {MAX_SCENE_BYTES} bytes (at most {MAX_OBJECTS} objects)")
    try:
        scene = SCENE_ADAPTER.validate_json(body)
    except ValidationError as err:
        raise HTTPException(422, _problems(err)) from None
    try:
        await service.replace_scene(scene)  # a physics arm's new model is built off the loop
    except SceneModelError as err:
        raise HTTPException(422, str(err)) from None
    except OSError as err:
        raise HTTPException(500, f"could not store the scene: {err}") from None
    return scene.model_dump(mode="json")
