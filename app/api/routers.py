"""Every router of the app, in the order `create_app` includes them: one list, so the OpenAPI document that
docs/api.md is generated from (app/api/docs.py) has the very routes the service serves."""

from __future__ import annotations

from typing import Final

from fastapi import APIRouter

from app.api import ws
from app.api.routes import health, models, recordings, robot, scene, scene_proxy, status, training

ROUTERS: Final[tuple[APIRouter, ...]] = (
    health.router, robot.router, models.router, training.router, recordings.router, scene.router, status.router,
    ws.router, scene_proxy.router,
)
