"""Unary gRPC forecasts against a real server: same answers as HTTP, the same errors as status codes."""

from __future__ import annotations

import asyncio
import threading

import grpc
import httpx
import numpy as np
import orjson
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha.proto_reflection_descriptor_database import (
    ProtoReflectionDescriptorDatabase,
)

from benchmarks import payloads
from forecast_proto.interact.v1 import forecast_pb2 as pb
from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc
from tests.conftest import metric, run_server, wait_until

WORKERS, MAX_QUEUE = 1, 2


@pytest.fixture(scope="module")
def server():
    # one job per ONNX Runtime call: micro-batching would drain a burst faster than it can queue
    env = {"INTERACT_WORKERS": str(WORKERS), "INTERACT_MAX_QUEUE": str(MAX_QUEUE), "INTERACT_BATCH_MAX_ROWS": "1"}
    with run_server(env=env) as srv:
        yield srv


@pytest.fixture(scope="module")
def channel(server):
    with grpc.insecure_channel(f"127.0.0.1:{server.grpc_port}") as ch:
        yield ch


@pytest.fixture(scope="module")
def stub(channel):
    return pb_grpc.ForecastServiceStub(channel)


def tensor(array) -> pb.Tensor:
    array = np.asarray(array, dtype=np.float32)
    return pb.Tensor(shape=array.shape, data=array.ravel().tolist())


def scene(comad_window, k: int = 8, seed: int = 0):
    """The snapshot window and K candidates scattered around the robot's real goal (float32)."""
    rng = np.random.default_rng(seed)
    goals = (comad_window.robot_goal[None] + 0.15 * rng.standard_normal((k, 2, 3))).astype(np.float32)
    return comad_window.human_history, comad_window.robot_history, goals


def grpc_request(human, robot, goals, **fields) -> pb.ForecastRequest:
    return pb.ForecastRequest(
        human_history=tensor(human),
        robot_history=pb.RobotHistory(keypoints=tensor(robot)),
        candidates=[pb.Candidate(id=f"c{i}", keypoints=tensor(g)) for i, g in enumerate(goals)],
        **fields,
    )


def http_document(human, robot, goals) -> dict:
    return {
        "human_history": human.tolist(),
        "robot_history": {"keypoints": robot.tolist()},
        "candidates": [{"id": f"c{i}", "keypoints": g.tolist()} for i, g in enumerate(goals)],
    }


def test_unary_forecast_equals_http(server, stub, comad_window):
    human, robot, goals = scene(comad_window)
    reply = stub.Forecast(grpc_request(human, robot, goals), timeout=10)
    body = httpx.post(server.url + "/v1/forecast", json=http_document(human, robot, goals), timeout=10).json()

    assert reply.model == body["model"] == "interact" and reply.version == body["version"]
    assert reply.rate_hz == body["rate_hz"] and list(reply.joints) == body["joints"]
    assert [f.id for f in reply.forecasts] == [f["id"] for f in body["forecasts"]] == [f"c{i}" for i in range(8)]
    assert list(reply.ranking) == body["ranking"]
    for ours, theirs in zip(reply.forecasts, body["forecasts"]):
        assert list(ours.human_future.shape) == [15, 9, 3]
        future = np.asarray(ours.human_future.data).reshape(15, 9, 3)
        np.testing.assert_allclose(future, np.asarray(theirs["human_future"]), atol=1e-6)
        assert ours.min_clearance_m == pytest.approx(theirs["min_clearance_m"], abs=1e-6)
        assert ours.min_clearance_time_s == pytest.approx(theirs["min_clearance_time_s"])
    assert reply.timing.total_ms >= reply.timing.compute_ms > 0


def test_joint_and_pose_candidates_match_http(server, stub, comad_window):
    human, robot, _ = scene(comad_window)
    q = [0.0, -0.4, 0.0, -2.2, 0.0, 1.9, 0.8]
    pose = {"position": [0.5, 0.1, 0.4], "quaternion": [1.0, 0.0, 0.0, 0.0]}
    base = {"position": [-0.3, 1.4, 0.8], "quaternion": [0.0, 0.0, 0.0, 1.0]}
    request = pb.ForecastRequest(
        model="interact",
        version=1,
        human_history=tensor(human),
        robot_history=pb.RobotHistory(keypoints=tensor(robot)),
        robot_base_pose=pb.Pose(**base),
        candidates=[
            pb.Candidate(id="q", joint_positions=tensor(q)),
            pb.Candidate(id="pose", ee_pose=pb.Pose(**pose)),
        ],
    )
    reply = stub.Forecast(request, timeout=10)
    document = {
        "model": "interact",
        "version": 1,
        "human_history": human.tolist(),
        "robot_history": {"keypoints": robot.tolist()},
        "robot_base_pose": base,
        "candidates": [{"id": "q", "joint_positions": q}, {"id": "pose", "ee_pose": pose}],
    }
    body = httpx.post(server.url + "/v1/forecast", json=document, timeout=10).json()
    for ours, theirs in zip(reply.forecasts, body["forecasts"]):
        future = np.asarray(ours.human_future.data).reshape(15, 9, 3)
        np.testing.assert_allclose(future, np.asarray(theirs["human_future"]), atol=1e-6)


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda r: r.human_history.CopyFrom(tensor(np.zeros((14, 9, 3)))), "human_history"),
        (lambda r: r.human_history.data.__setitem__(5, float("nan")), "human_history[0][1][2]"),
        (lambda r: r.ClearField("human_history"), "human_history"),
        (lambda r: r.robot_history.ClearField("keypoints"), "robot_history"),
        (lambda r: r.candidates[1].keypoints.CopyFrom(tensor(np.zeros(5))), "candidates[1].keypoints"),
        (lambda r: setattr(r.candidates[2], "id", "c0"), "candidates[2].id"),
        (lambda r: r.candidates[3].ClearField("keypoints"), "candidates[3]"),
        (lambda r: r.candidates[0].keypoints.shape.__setitem__(0, 3), "candidates[0].keypoints.data"),
        # a negative axis on the first candidate (the one whose layout the others are compared with)
        (lambda r: r.candidates[0].keypoints.shape.__setitem__(0, -2), "candidates[0].keypoints.shape"),
        (lambda r: r.candidates[0].keypoints.shape.__setitem__(1, -3), "candidates[0].keypoints.shape"),
        (lambda r: r.ClearField("candidates"), "candidates"),
        (lambda r: setattr(r, "version", -2), "version"),
    ],
)
def test_invalid_input_is_invalid_argument_naming_the_field(stub, comad_window, mutate, field):
    request = grpc_request(*scene(comad_window))
    mutate(request)
    with pytest.raises(grpc.RpcError) as error:
        stub.Forecast(request, timeout=10)
    assert error.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert error.value.details().startswith(f"{field}: ")
    assert ("interact-field", field) in tuple(error.value.trailing_metadata())


def test_http_and_grpc_reject_with_the_same_text(server, stub, comad_window):
    human, robot, goals = scene(comad_window)
    goals[1, 0, 2] = 1e6
    with pytest.raises(grpc.RpcError) as error:
        stub.Forecast(grpc_request(human, robot, goals), timeout=10)
    response = httpx.post(server.url + "/v1/forecast", json=http_document(human, robot, goals), timeout=10)
    assert response.status_code == 422
    assert error.value.details() == response.json()["error"]
    assert error.value.details().startswith("candidates[1].keypoints[0][2]: ")


def test_unknown_model_is_not_found(stub, comad_window):
    for fields in ({"model": "nope"}, {"version": 7}):
        with pytest.raises(grpc.RpcError) as error:
            stub.Forecast(grpc_request(*scene(comad_window), **fields), timeout=10)
        assert error.value.code() == grpc.StatusCode.NOT_FOUND, fields


def occupy_the_worker(server, jobs: int = 2) -> list[threading.Thread]:
    """Start ``jobs`` long KServe infer calls (64 scenes at K=256 each, binary in and out) and wait
    until the executor holds them all, so that what arrives next finds the queue full."""
    arrays = {name: np.repeat(value, 64, axis=0) for name, value in payloads.feeds(256).items()}
    inputs = [{"name": name, "shape": list(a.shape), "datatype": "FP32", "parameters": {"binary_data_size": a.nbytes}}
              for name, a in arrays.items()]
    header = orjson.dumps({"inputs": inputs, "outputs": [{"name": "human_future", "parameters": {"binary_data": True}}]})
    body = header + b"".join(a.tobytes() for a in arrays.values())
    headers = {payloads.HEADER_LENGTH: str(len(header)), "content-type": "application/octet-stream"}

    def infer():
        httpx.post(server.url + "/v2/models/interact/infer", content=body, headers=headers, timeout=60)

    threads = [threading.Thread(target=infer) for _ in range(jobs)]
    for thread in threads:
        thread.start()
    wait_until(lambda: metric(server, "interact_inflight_requests") >= jobs, what="the long jobs never queued")
    return threads


def test_full_queue_is_resource_exhausted(server, comad_window):
    request = grpc_request(*scene(comad_window, k=256))
    concurrent = 20 * (WORKERS + MAX_QUEUE)

    async def burst():
        async with grpc.aio.insecure_channel(f"127.0.0.1:{server.grpc_port}") as ch:
            stub = pb_grpc.ForecastServiceStub(ch)
            calls = [stub.Forecast(request, timeout=30) for _ in range(concurrent)]
            return await asyncio.gather(*calls, return_exceptions=True)

    refused_before = metric(server, "interact_requests_total", protocol="grpc", code="overloaded")
    holding = occupy_the_worker(server)
    results = asyncio.run(burst())
    for thread in holding:
        thread.join(60)
    refused = [r for r in results if isinstance(r, grpc.aio.AioRpcError)]
    assert refused, "no call was refused"
    assert {r.code() for r in refused} == {grpc.StatusCode.RESOURCE_EXHAUSTED}
    assert all(dict(r.trailing_metadata()).get("retry-after-ms") for r in refused)
    assert len(results) - len(refused) >= WORKERS
    assert metric(server, "interact_requests_total", protocol="grpc", code="overloaded") - refused_before == len(refused)


def test_deadline_is_honoured_and_late_work_is_not_computed(server, comad_window):
    busy = grpc_request(*scene(comad_window, k=256))
    quick = grpc_request(*scene(comad_window, k=1))

    async def queued_behind_busy_worker():
        async with grpc.aio.insecure_channel(f"127.0.0.1:{server.grpc_port}") as ch:
            stub = pb_grpc.ForecastServiceStub(ch)
            await stub.Forecast(quick, timeout=10)  # connection up, model warm
            computed = metric(server, "interact_compute_duration_seconds_count", model="interact")
            blockers = [asyncio.ensure_future(stub.Forecast(busy, timeout=30)) for _ in range(WORKERS + MAX_QUEUE - 1)]
            await asyncio.sleep(0.002)
            with pytest.raises(grpc.aio.AioRpcError) as error:
                await stub.Forecast(quick, timeout=0.004)
            await asyncio.gather(*blockers)
            return error.value.code(), computed

    code, computed_before = asyncio.run(queued_behind_busy_worker())
    assert code == grpc.StatusCode.DEADLINE_EXCEEDED
    # Only the blockers ran: the late request was dropped, not computed.
    computed = metric(server, "interact_compute_duration_seconds_count", model="interact") - computed_before
    assert computed == WORKERS + MAX_QUEUE - 1


def test_list_and_get_models(stub):
    listing = stub.ListModels(pb.ListModelsRequest(), timeout=5)
    assert listing.default_model == "interact"
    models = {m.name: m for m in listing.models}
    assert {"interact", "interact-marginal"} <= set(models)
    assert models["interact"].conditional and not models["interact-marginal"].conditional
    info = stub.GetModel(pb.GetModelRequest(name="interact"), timeout=5)
    assert info.version == 1 and info.ready and list(info.versions) == [1]
    assert info.rate_hz == 15 and info.history_frames == 15 and info.horizon_frames == 15
    assert info.human_joints[0] == "BackTop" and len(info.human_joints) == 9
    assert '"sha256"' in info.card_json
    with pytest.raises(grpc.RpcError) as error:
        stub.GetModel(pb.GetModelRequest(name="interact", version=9), timeout=5)
    assert error.value.code() == grpc.StatusCode.NOT_FOUND


def test_health_is_serving(channel):
    health = health_pb2_grpc.HealthStub(channel)
    for service in ("", "interact.v1.ForecastService", "inference.GRPCInferenceService"):
        reply = health.Check(health_pb2.HealthCheckRequest(service=service), timeout=5)
        assert reply.status == health_pb2.HealthCheckResponse.SERVING, service


def test_reflection_lists_the_services(channel):
    database = ProtoReflectionDescriptorDatabase(channel)
    services = set(database.get_services())
    assert {
        "interact.v1.ForecastService",
        "inference.GRPCInferenceService",
        "grpc.health.v1.Health",
        "grpc.reflection.v1alpha.ServerReflection",
    } <= services
    forecast = database.FindFileContainingSymbol("interact.v1.ForecastService")
    assert forecast.name == "interact/v1/forecast.proto"
    assert {m.name for m in forecast.service[0].method} == {
        "Forecast", "StreamForecast", "ListModels", "GetModel", "ListRobots"
    }


def test_grpc_requests_are_counted_as_grpc(server, stub, comad_window):
    before = metric(server, "interact_requests_total", protocol="grpc", code="ok")
    stub.Forecast(grpc_request(*scene(comad_window)), timeout=10)
    assert metric(server, "interact_requests_total", protocol="grpc", code="ok") == before + 1
