"""Export: the ONNX graph computes what the torch model computes, and the card describes it."""

import json
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")
ort = pytest.importorskip("onnxruntime")

from interact import contract as C  # noqa: E402
from interact.checkpoint import save_checkpoint  # noqa: E402
from interact.export import export, sha256_file  # noqa: E402
from interact.model import InteRACT, ModelConfig  # noqa: E402

from tests.helpers import MODEL_STORE, snapshot_windows  # noqa: E402


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A paper-sized InteRACT with random weights, exported to a temporary store."""
    tmp = tmp_path_factory.mktemp("store")
    torch.manual_seed(1)
    model = InteRACT(ModelConfig())
    torch.nn.init.normal_(model.head_out.weight, std=0.02)  # a fresh head forecasts zero velocity
    model.eval()
    ckpt = tmp / "model.pt"
    save_checkpoint(ckpt, model, {"partner": "robot", "training": {"data": "none (test)"}})
    folder = export(ckpt, tmp / "store", "interact", 3)
    return model, folder, ckpt


def run_both(model, folder, human, robot, cands):
    sess = ort.InferenceSession(str(folder / "model.onnx"), providers=["CPUExecutionProvider"])
    got = sess.run(None, {C.INPUT_HUMAN_HISTORY: human, C.INPUT_ROBOT_HISTORY: robot,
                          C.INPUT_CANDIDATES: cands})[0]
    with torch.no_grad():
        want = model(torch.from_numpy(human), torch.from_numpy(robot), torch.from_numpy(cands)).numpy()
    return got, want


@pytest.mark.parametrize("batch", [1, 4])
@pytest.mark.parametrize("k", [1, 3, 64])
def test_parity_random(exported, batch, k):
    model, folder, _ = exported
    rng = np.random.default_rng(batch * 100 + k)
    human = (rng.normal(size=(batch, 15, 9, 3)) * 0.3 + [0, 0, 1.2]).astype(np.float32)
    robot = (rng.normal(size=(batch, 15, 2, 3)) * 0.3 + [0.5, 0, 1]).astype(np.float32)
    cands = (rng.normal(size=(batch, k, 2, 3)) * 0.3 + [0.5, 0, 1]).astype(np.float32)
    got, want = run_both(model, folder, human, robot, cands)
    assert got.shape == (batch, k, 15, 9, 3)
    assert np.abs(got - want).max() < 1e-4


@pytest.mark.parametrize("batch", [1, 4])
@pytest.mark.parametrize("k", [1, 3, 64])
def test_parity_on_comad_snapshot(exported, batch, k):
    model, folder, _ = exported
    hh, rh, goal, _ = snapshot_windows()
    idx = np.arange(batch) * 3 % len(hh)
    rng = np.random.default_rng(k)
    # the recorded goal first, then goals jittered around it by up to 30 cm
    cands = np.repeat(goal[idx], k, axis=1)
    cands[:, 1:] += rng.uniform(-0.3, 0.3, size=(batch, k - 1, 1, 3)).astype(np.float32)
    got, want = run_both(model, folder, hh[idx], rh[idx], cands.astype(np.float32))
    assert np.abs(got - want).max() < 1e-4


def test_card_describes_the_graph(exported):
    model, folder, _ = exported
    card = json.loads((folder / "model.json").read_text())
    assert card["graph"]["sha256"] == sha256_file(folder / "model.onnx")
    assert card["contract"]["human_joints"] == list(C.HUMAN_JOINTS)
    assert card["contract"]["rate_hz"] == 15 and card["contract"]["horizon_frames"] == 15
    assert card["config"] == model.cfg.to_dict()
    sess = ort.InferenceSession(str(folder / "model.onnx"), providers=["CPUExecutionProvider"])
    graph_inputs = {i.name: i.shape for i in sess.get_inputs()}
    for spec in card["inputs"]:
        shape = graph_inputs[spec["name"]]
        assert len(shape) == len(spec["shape"])
        for declared, actual in zip(spec["shape"], shape):
            assert (declared == -1) == isinstance(actual, str)  # dynamic axes are named in the graph
            if declared != -1:
                assert declared == actual
    assert [o.name for o in sess.get_outputs()] == [o["name"] for o in card["outputs"]]


def test_export_is_reproducible(exported, tmp_path):
    model, folder, ckpt = exported
    again = export(ckpt, tmp_path, "interact", 3)
    assert sha256_file(again / "model.onnx") == sha256_file(folder / "model.onnx")
    a = json.loads((folder / "model.json").read_text())
    b = json.loads((again / "model.json").read_text())
    for volatile in ("created", "source_commit"):  # when and from which checkout it was exported
        a.pop(volatile), b.pop(volatile)
    assert a == b


def test_cli_export(exported, tmp_path):
    _, folder, ckpt = exported
    out = subprocess.run([sys.executable, "-m", "interact.cli", "export", "--checkpoint", str(ckpt),
                          "--store", str(tmp_path), "--name", "m", "--version", "7"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert sha256_file(tmp_path / "m" / "7" / "model.onnx") == sha256_file(folder / "model.onnx")


BARE = r"""
import sys, json, pathlib
sys.modules["torch"] = None  # any import of torch now fails
import numpy as np, onnxruntime as ort
for card_path in sorted(pathlib.Path(sys.argv[1]).glob("*/*/model.json")):
    card = json.loads(card_path.read_text())
    sess = ort.InferenceSession(str(card_path.parent / card["graph"]["file"]))
    feeds = {}
    for spec in card["inputs"]:
        shape = [1 if d == -1 else d for d in spec["shape"]]
        if spec["name"] == "candidates":
            shape[1] = 3
        feeds[spec["name"]] = np.zeros(shape, np.float32)
    out = sess.run(None, feeds)[0]
    assert out.shape == (1, 3, 15, 9, 3), out.shape
    print(card["name"], card["version"], "ok")
"""


def test_bundled_models_run_without_torch():
    out = subprocess.run([sys.executable, "-c", BARE, str(MODEL_STORE)], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert "interact 1 ok" in out.stdout
