"""gRPC ``ListRobots`` against a real server: the same robots, limits and capsules as ``GET /v1/robots``,
for the bundled arms and for a folder added through ``INTERACT_ROBOT_PATHS``."""

from __future__ import annotations

from pathlib import Path

import grpc
import httpx
import pytest

from forecast_proto.interact.v1 import forecast_pb2 as pb
from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc
from tests.conftest import run_server

FIXTURE_ROBOTS = Path(__file__).resolve().parent / "fixtures" / "robots"
SERVERS = {
    "bundled": ({}, {"fr3", "panda"}, "fr3"),
    "ur5e-default": ({"INTERACT_ROBOT_PATHS": str(FIXTURE_ROBOTS), "INTERACT_ROBOT": "ur5e"}, {"fr3", "panda", "ur5e"},
                     "ur5e"),
}


@pytest.fixture(scope="module", params=sorted(SERVERS))
def served(request):
    env, names, default = SERVERS[request.param]
    with run_server(env=env) as srv:
        with grpc.insecure_channel(f"127.0.0.1:{srv.grpc_port}") as channel:
            yield srv, pb_grpc.ForecastServiceStub(channel), names, default


def test_list_robots_is_the_http_listing(served):
    server, stub, names, default = served
    reply = stub.ListRobots(pb.ListRobotsRequest(), timeout=30)
    listing = httpx.get(server.url + "/v1/robots", timeout=30).json()
    assert reply.default_robot == listing["default_robot"] == default
    assert [r.name for r in reply.robots] == [r["name"] for r in listing["robots"]]
    assert {r.name for r in reply.robots} == names
    for robot, entry in zip(reply.robots, listing["robots"]):
        assert robot.is_default == entry["default"] == (robot.name == default)
        assert robot.title == entry["title"]
        assert robot.dof == len(entry["joints"]) == len(robot.joints)
        assert [j.name for j in robot.joints] == entry["joints"]
        assert robot.limits_known
        assert [[j.lower_rad, j.upper_rad] for j in robot.joints] == entry["joint_limits_rad"]
        assert (robot.base_frame, robot.flange_frame) == (entry["base_frame"], entry["flange_frame"])
        assert list(robot.keypoints.names) == entry["keypoints"]["names"]
        assert list(robot.keypoints.axis) == entry["keypoints"]["axis"]
        assert list(robot.keypoints.offsets_m) == entry["keypoints"]["offsets_m"]
        capsules = [
            {"link": c.link, "frame": c.frame, "from": list(c.start), "to": list(c.end), "radius_m": c.radius_m}
            for c in robot.capsules
        ]
        assert capsules == entry["capsules"] and capsules
        assert dict(robot.sources) == entry["sources"]


def test_ur5e_joints_come_from_its_folder(served):
    _, stub, names, _ = served
    robots = {r.name: r for r in stub.ListRobots(pb.ListRobotsRequest(), timeout=30).robots}
    assert robots["fr3"].dof == 7 and robots["fr3"].flange_frame == "panda_link8"
    assert [robots["fr3"].joints[3].lower_rad, robots["fr3"].joints[3].upper_rad] == [-3.0421, -0.1518]
    if "ur5e" in names:
        assert robots["ur5e"].dof == 6 and robots["ur5e"].joints[0].name == "shoulder_pan_joint"


def test_a_server_without_kinematics_says_its_limits_are_unknown():
    from server.core.robot import RobotKinematics
    from server.grpc_api.forecast_service import robot_info

    entry = RobotKinematics("fr3", 10.0).listing()["robots"][0]
    entry.update(joint_limits_rad=None, chain=None)
    info = robot_info(entry)
    assert not info.limits_known and info.dof == 7 and [j.name for j in info.joints] == entry["joints"]
    assert all(j.lower_rad == j.upper_rad == 0.0 for j in info.joints)
