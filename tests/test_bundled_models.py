"""The bundled models: their graphs are what `interact export` makes of their committed checkpoints."""

import json
import tomllib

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
    # trained as configs/accuracy.toml says, the robot placement included
    accuracy = tomllib.loads((REPO / "configs" / "accuracy.toml").read_text())
    assert training["augmentation"]["robot_moved_away_share"] == accuracy["robot_away_augment"]
    assert training["augmentation"]["robot_moved_away_max_m"] == accuracy["robot_away_max_m"]
    methods = card["metrics"]["methods"]
    assert {"zero velocity", "constant velocity"} <= set(methods)
    assert card["variant"] == ("interact" if name == "interact" else "marginal")


@pytest.mark.parametrize("name,version", BUNDLED)
def test_cards_carry_the_graphs_error_on_recorded_motion_and_its_calibration(name, version):
    card = json.loads((MODEL_STORE / name / str(version) / "model.json").read_text())
    sets = card["recorded_motion"]["sets"]
    assert set(sets) >= {"CoMaD cabinet H-R", "mocap, held-out clips"}
    for entry in sets.values():
        methods = entry["methods"]
        assert {"zero velocity", "constant velocity", name} <= set(methods)
        assert {"all", "moving"} <= set(methods[name])
    gains = sets["CoMaD cabinet H-R"]["conditioning_gain_mm"]
    assert (name in gains) == card["conditional"]
    shrink = card["calibration"]["shrink"]
    assert len(shrink) == 15 and all(0.0 <= f <= 1.0 for f in shrink)
    assert "seq_3" in card["calibration"]["data"]  # fitted on the selection clip, not a report set
