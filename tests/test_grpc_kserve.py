"""The KServe v2 gRPC protocol, driven by the stock `tritonclient.grpc` against a real server."""

from __future__ import annotations

import numpy as np
import pytest

grpcclient = pytest.importorskip("tritonclient.grpc")
from tritonclient.utils import InferenceServerException


@pytest.fixture(scope="module")
def client(server):
    client = grpcclient.InferenceServerClient(url=f"127.0.0.1:{server.grpc_port}")
    yield client
    client.close()


def inputs(comad_window, goals: np.ndarray) -> list:
    arrays = {
        "human_history": comad_window.human_history[None],
        "robot_history": comad_window.robot_history[None],
        "candidates": goals[None].astype(np.float32),
    }
    out = []
    for name, array in arrays.items():
        tensor = grpcclient.InferInput(name, list(array.shape), "FP32")
        tensor.set_data_from_numpy(np.ascontiguousarray(array, dtype=np.float32))
        out.append(tensor)
    return out


def test_health_and_metadata(client):
    assert client.is_server_live()
    assert client.is_server_ready()
    assert client.is_model_ready("interact")
    assert client.is_model_ready("interact", "1")
    assert not client.is_model_ready("interact", "5")
    server = client.get_server_metadata()
    assert server.name == "interact-forecast" and server.version
    meta = client.get_model_metadata("interact")
    assert meta.name == "interact" and list(meta.versions) == ["1"] and meta.platform == "onnxruntime_onnx"
    assert {t.name: list(t.shape) for t in meta.inputs} == {
        "human_history": [-1, 15, 9, 3],
        "robot_history": [-1, 15, 2, 3],
        "candidates": [-1, -1, 2, 3],
    }
    assert [(t.name, t.datatype, list(t.shape)) for t in meta.outputs] == [("human_future", "FP32", [-1, -1, 15, 9, 3])]


def test_infer_with_raw_tensors_matches_the_forecast_api(server, client, comad_window):
    goals = np.stack([comad_window.robot_goal, comad_window.robot_goal + 0.1])
    result = client.infer("interact", inputs(comad_window, goals), request_id="r1",
                          outputs=[grpcclient.InferRequestedOutput("human_future")])
    future = result.as_numpy("human_future")
    assert future.shape == (1, 2, 15, 9, 3) and future.dtype == np.float32
    response = result.get_response()
    assert response.id == "r1" and response.model_version == "1" and len(response.raw_output_contents) == 1

    import httpx

    document = {
        "human_history": comad_window.human_history.tolist(),
        "robot_history": {"keypoints": comad_window.robot_history.tolist()},
        "candidates": [{"id": str(i), "keypoints": g.tolist()} for i, g in enumerate(goals)],
    }
    body = httpx.post(server.url + "/v1/forecast", json=document, timeout=10).json()
    for k, forecast in enumerate(body["forecasts"]):
        np.testing.assert_allclose(future[0, k], np.asarray(forecast["human_future"]), atol=1e-6)


def test_bad_tensors_are_invalid_argument(client, comad_window):
    good = inputs(comad_window, comad_window.robot_goal[None])
    wrong = grpcclient.InferInput("human_history", [1, 14, 9, 3], "FP32")
    wrong.set_data_from_numpy(np.zeros((1, 14, 9, 3), np.float32))
    with pytest.raises(InferenceServerException) as error:
        client.infer("interact", [wrong, *good[1:]])
    assert "StatusCode.INVALID_ARGUMENT" in error.value.status()
    assert "inputs.human_history.shape" in error.value.message()
    with pytest.raises(InferenceServerException) as error:
        client.infer("nope", good)
    assert "StatusCode.NOT_FOUND" in error.value.status()


def test_typed_contents_work_as_well_as_raw_bytes(server, client, comad_window):
    """A KServe client may send `contents.fp32_contents` instead of raw bytes (tritonclient's messages)."""
    import grpc
    from tritonclient.grpc import service_pb2, service_pb2_grpc

    goals = comad_window.robot_goal[None]
    arrays = {
        "human_history": comad_window.human_history[None],
        "robot_history": comad_window.robot_history[None],
        "candidates": goals[None],
    }
    request = service_pb2.ModelInferRequest(model_name="interact", model_version="1")
    for name, array in arrays.items():
        tensor = request.inputs.add(name=name, datatype="FP32", shape=array.shape)
        tensor.contents.fp32_contents.extend(np.asarray(array, np.float32).ravel().tolist())
    with grpc.insecure_channel(f"127.0.0.1:{server.grpc_port}") as channel:
        stub = service_pb2_grpc.GRPCInferenceServiceStub(channel)
        reply = stub.ModelInfer(request, timeout=10)
        request.outputs.add(name="nope")
        with pytest.raises(grpc.RpcError) as error:
            stub.ModelInfer(request, timeout=10)
    assert error.value.code() == grpc.StatusCode.INVALID_ARGUMENT and "outputs.nope" in error.value.details()
    (output,) = reply.outputs
    typed = np.frombuffer(reply.raw_output_contents[0], "<f4").reshape(output.shape)
    raw = client.infer("interact", inputs(comad_window, goals)).as_numpy("human_future")
    np.testing.assert_array_equal(typed, raw)
