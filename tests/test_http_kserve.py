"""The KServe v2 / Open Inference Protocol routes, driven by tritonclient.http and by plain HTTP."""

from __future__ import annotations

import httpx
import numpy as np
import onnxruntime as ort
import pytest
import tritonclient.http as triton
from tritonclient.utils import InferenceServerException

from tests.conftest import REPO


@pytest.fixture(scope="module")
def client(server):
    c = triton.InferenceServerClient(server.triton_url)
    yield c
    c.close()


@pytest.fixture(scope="module")
def inputs(comad_window):
    goals = np.stack([comad_window.robot_goal, comad_window.robot_goal + 0.3]).astype(np.float32)
    return {
        "human_history": comad_window.human_history[None],
        "robot_history": comad_window.robot_history[None],
        "candidates": goals[None],
    }


def direct(inputs) -> np.ndarray:
    session = ort.InferenceSession(str(REPO / "model_store" / "interact" / "1" / "model.onnx"))
    return session.run(None, inputs)[0]


def infer_inputs(inputs, binary: bool):
    out = []
    for name, array in inputs.items():
        tensor = triton.InferInput(name, list(array.shape), "FP32")
        tensor.set_data_from_numpy(array, binary_data=binary)
        out.append(tensor)
    return out


def test_health_and_metadata(client):
    assert client.is_server_live()
    assert client.is_server_ready()
    assert client.is_model_ready("interact")
    assert client.is_model_ready("interact", "1")
    assert not client.is_model_ready("interact", "7")
    server = client.get_server_metadata()
    assert server["name"] == "interact-forecast" and "binary_tensor_data" in server["extensions"]
    model = client.get_model_metadata("interact")
    assert model["name"] == "interact" and model["versions"] == ["1"] and model["platform"] == "onnxruntime_onnx"
    shapes = {t["name"]: t["shape"] for t in model["inputs"]}
    assert shapes == {"human_history": [-1, 15, 9, 3], "robot_history": [-1, 15, 2, 3], "candidates": [-1, -1, 2, 3]}
    assert model["outputs"] == [{"name": "human_future", "datatype": "FP32", "shape": [-1, -1, 15, 9, 3]}]
    assert client.get_model_metadata("interact", "1")["versions"] == ["1"]
    config = client.get_model_config("interact")
    assert config["platform"] == "onnxruntime_onnx" and config["input"][0]["data_type"] == "TYPE_FP32"
    with pytest.raises(InferenceServerException) as missing:
        client.get_model_metadata("nope")
    assert missing.value.status() == "404"


@pytest.mark.parametrize("binary", [True, False], ids=["binary", "json"])
def test_infer_matches_the_graph(client, inputs, binary):
    outputs = [triton.InferRequestedOutput("human_future", binary_data=binary)]
    result = client.infer("interact", infer_inputs(inputs, binary), outputs=outputs, request_id="r1")
    served = result.as_numpy("human_future")
    assert served.shape == (1, 2, 15, 9, 3) and served.dtype == np.float32
    np.testing.assert_allclose(served, direct(inputs), atol=1e-5)
    response = result.get_response()
    assert response["model_name"] == "interact" and response["model_version"] == "1" and response["id"] == "r1"


def test_infer_defaults_and_versions(client, inputs):
    # No outputs named: tritonclient asks for every output in binary
    result = client.infer("interact", infer_inputs(inputs, True), model_version="1")
    np.testing.assert_allclose(result.as_numpy("human_future"), direct(inputs), atol=1e-5)


def test_infer_batch_of_scenes(client, inputs):
    batch = {name: np.concatenate([a, a + 0.1]) for name, a in inputs.items()}
    served = client.infer("interact", infer_inputs(batch, True)).as_numpy("human_future")
    np.testing.assert_allclose(served, direct(batch), atol=1e-5)


def test_infer_errors_name_the_input(client, server, inputs):
    wrong = dict(inputs, human_history=inputs["human_history"][:, :14])
    with pytest.raises(InferenceServerException) as error:
        client.infer("interact", infer_inputs(wrong, True))
    assert error.value.status() == "422" and "human_history" in error.value.message()
    missing = {k: v for k, v in inputs.items() if k != "candidates"}
    with pytest.raises(InferenceServerException) as error:
        client.infer("interact", infer_inputs(missing, False))
    assert error.value.status() == "422" and "candidates" in error.value.message()
    with pytest.raises(InferenceServerException) as error:
        client.infer("nope", infer_inputs(inputs, True))
    assert error.value.status() == "404"

    plain = httpx.post(
        f"{server.url}/v2/models/interact/infer",
        json={"inputs": [{"name": "human_history", "shape": [1, 15, 9, 3], "datatype": "FP64", "data": [0] * 405}]},
    )
    assert plain.status_code == 422 and plain.json()["field"] == "inputs.human_history.datatype"
    nan = inputs["human_history"].copy()
    nan[0, 3, 2, 1] = np.nan
    with pytest.raises(InferenceServerException) as error:
        client.infer("interact", infer_inputs(dict(inputs, human_history=nan), True))
    assert error.value.status() == "422" and "inputs.human_history[0][3][2][1]" in error.value.message()


def test_kserve_statistics_through_tritonclient(client, inputs):
    client.infer("interact", infer_inputs(inputs, True))
    stats = client.get_inference_statistics("interact")
    assert stats["model_stats"][0]["inference_stats"]["success"]["count"] >= 1


def test_json_infer_by_hand(server, inputs):
    body = {
        "inputs": [
            {"name": name, "shape": list(a.shape), "datatype": "FP32", "data": a.reshape(-1).tolist()}
            for name, a in inputs.items()
        ],
    }
    response = httpx.post(f"{server.url}/v2/models/interact/versions/1/infer", json=body)
    assert response.status_code == 200 and response.headers["content-type"] == "application/json"
    output = response.json()["outputs"][0]
    assert output["name"] == "human_future" and output["shape"] == [1, 2, 15, 9, 3]
    np.testing.assert_allclose(np.reshape(output["data"], output["shape"]), direct(inputs), atol=1e-5)
