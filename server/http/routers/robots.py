"""``GET /v1/robots``: the robot descriptions the server knows, for joint and pose inputs."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import Response

from server.http.wire import json_response

router = APIRouter(tags=["robots"])


@router.get("/v1/robots", summary="Every robot description: joints and limits, flange, keypoints, link capsules")
async def list_robots(request: Request) -> Response:
    return json_response(request.app.state.service.robot.listing())
