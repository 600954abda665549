"""``GET /v1/robots``: the robot descriptions the server knows, for joint and pose inputs."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import Response

from server.http.wire import json_response

router = APIRouter(tags=["robots"])


@router.get("/v1/robots", summary="Every robot description: joints and limits, flange, keypoints, link capsules")
async def list_robots(request: Request) -> Response:
    robots = request.app.state.service.robot
    listed = []
    for name in robots.names():
        entry = robots.description(name).public()
        entry["default"] = name == robots.robot
        entry.update(robots.drawing(name) or {"joint_limits_rad": None, "chain": None})
        listed.append(entry)
    return json_response({"default_robot": robots.robot, "robots": listed})
