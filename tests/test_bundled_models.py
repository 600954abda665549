"""The bundled models: their graphs are what `interact export` makes of their committed checkpoints."""

import json

import pytest

torch = pytest.importorskip("torch")

from interact.export import export, sha256_file  # noqa: E402

from tests.helpers import MODEL_STORE, REPO  # noqa: E402

BUNDLED = [("interact", 1), ("interact-marginal", 1)]


@pytest.mark.parametrize("name,version", BUNDLED)
def test_export_reproduces_the_bundled_graph_and_card(name, version, tmp_path):
    checkpoint = REPO / "checkpoints" / f"{name}-{version}.pt"
    card = json.loads((MODEL_STORE / name / str(version) / "model.json").read_text())
    again = export(checkpoint, tmp_path, name, version, description=card["description"],
                   extra={"metrics": card["metrics"]})
    assert sha256_file(again / "model.onnx") == card["graph"]["sha256"]
    fresh = json.loads((again / "model.json").read_text())
    for volatile in ("created", "source_commit"):
        fresh.pop(volatile), card.pop(volatile)
    assert fresh == card


@pytest.mark.parametrize("name,version", BUNDLED)
def test_cards_say_what_the_models_were_trained_on(name, version):
    card = json.loads((MODEL_STORE / name / str(version) / "model.json").read_text())
    training = card["training"]
    assert training["data"].startswith("procedurally generated")  # not CoMaD: said plainly
    assert [s["name"] for s in training["stages"]][-1].startswith("hr")
    methods = card["metrics"]["methods"]
    assert {"zero velocity", "constant velocity"} <= set(methods)
    assert card["variant"] == ("interact" if name == "interact" else "marginal")
