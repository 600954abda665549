"""The model store: discovery, card checks, sha256, graph-card agreement, states, "latest"."""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import pytest

from server.errors import ModelNotFound
from server.model_store import LoadState, ModelStore

REPO = Path(__file__).resolve().parents[1]
STORE = REPO / "model_store"


def _version(root: Path, name: str, version: int, source: str = "interact", edit=None) -> Path:
    """A version folder whose graph links to a real one; ``edit(card)`` changes its card."""
    folder = root / name / str(version)
    folder.mkdir(parents=True)
    os.symlink(STORE / source / "1" / "model.onnx", folder / "model.onnx")
    card = json.loads((STORE / source / "1" / "model.json").read_text())
    card["name"], card["version"] = name, version
    if edit is not None:
        edit(card)
    (folder / "model.json").write_text(json.dumps(card))
    return folder


def _load_all(store: ModelStore) -> dict:
    for entry in store.discover():
        store.load(entry)
    return {(e.name, e.version): e for e in store.versions()}


def test_real_store_loads_both_placeholders():
    store = ModelStore(STORE)
    entries = _load_all(store)
    conditional = entries[("interact", 1)]
    marginal = entries[("interact-marginal", 1)]
    assert conditional.state is LoadState.WARMING and marginal.state is LoadState.WARMING
    assert conditional.graph_inputs == ("human_history", "robot_history", "candidates")
    # a graph may take fewer inputs than its card declares (an exporter drops unused ones), never more
    assert set(marginal.graph_inputs) <= {spec.name for spec in marginal.card.inputs}
    assert conditional.card.public()["graph"].get("file") is None


def test_broken_versions_are_refused_and_others_served(tmp_path, caplog):
    _version(tmp_path, "m", 1)
    _version(tmp_path, "m", 2)
    _version(tmp_path, "m", 3, edit=lambda c: c["graph"].update(sha256="0" * 64))
    _version(tmp_path, "shape", 1, edit=lambda c: c["inputs"][0].update(shape=[-1, 15, 8, 3]))
    _version(tmp_path, "missing", 1, edit=lambda c: c.pop("contract"))
    _version(tmp_path, "renamed", 1, edit=lambda c: c["outputs"][0].update(name="future"))
    bad_json = _version(tmp_path, "json", 1)
    (bad_json / "model.json").write_text("{not json")
    (tmp_path / "m" / "notaversion").mkdir()
    store = ModelStore(tmp_path)
    with caplog.at_level(logging.ERROR, logger="server.model_store"):
        entries = _load_all(store)
    assert entries[("m", 1)].state is LoadState.WARMING
    assert entries[("m", 2)].state is LoadState.WARMING
    failed = {key: e.reason for key, e in entries.items() if e.state is LoadState.FAILED}
    assert set(failed) == {("m", 3), ("shape", 1), ("missing", 1), ("renamed", 1), ("json", 1)}
    assert "sha256" in failed[("m", 3)]
    assert "human_history" in failed[("shape", 1)]
    assert "contract" in failed[("missing", 1)]
    assert "future" in failed[("renamed", 1)] or "human_future" in failed[("renamed", 1)]
    assert "JSON" in failed[("json", 1)]
    # one clear log line per refused version
    assert sum("refused" in r.getMessage() for r in caplog.records) == 5

    for e in store.versions():
        if e.state is LoadState.WARMING:
            e.set_state(LoadState.READY)
    assert store.get("m").version == 2  # latest ready
    assert store.get("m", "1").version == 1
    with pytest.raises(ModelNotFound, match="sha256"):
        store.get("m", 3)
    with pytest.raises(ModelNotFound, match="no version 7"):
        store.get("m", 7)
    with pytest.raises(ModelNotFound, match="unknown model"):
        store.get("nope")
    with pytest.raises(ModelNotFound, match="no ready version"):
        store.get("shape")


def test_card_without_a_contract_input_is_refused(tmp_path):
    def drop_robot(card):
        card["inputs"] = [i for i in card["inputs"] if i["name"] != "robot_history"]

    _version(tmp_path, "m", 1, edit=drop_robot)
    store = ModelStore(tmp_path)
    entry = _load_all(store)[("m", 1)]
    # the card is refused before the graph is even opened: the forecasting contract needs robot_history
    assert entry.state is LoadState.FAILED and "robot_history" in entry.reason


def test_listeners_see_every_state(tmp_path):
    _version(tmp_path, "m", 1)
    store = ModelStore(tmp_path)
    seen = []
    store.add_listener(lambda e: seen.append((e.name, e.version, e.state)))
    _load_all(store)
    assert ("m", 1, LoadState.LOADING) in seen and ("m", 1, LoadState.WARMING) in seen


def test_listings_follow_every_change(tmp_path):
    """Lookups are answered from a listing kept between changes: discovery, install, unload and
    forget each show at once, and names that match nothing are not remembered."""
    _version(tmp_path, "m", 1)
    store = ModelStore(tmp_path)
    store.discover()
    assert [v.version for v in store.versions("m")] == [1]
    _version(tmp_path, "m", 2)
    store.discover()
    assert [v.version for v in store.versions("m")] == [1, 2]
    assert [v.key for v in store.versions()] == [("m", 1), ("m", 2)]
    replacement = store.candidate("m", 2, tmp_path / "m" / "2")
    store.install(replacement)
    assert store.versions("m")[-1] is replacement
    store.unload("m", 1)
    assert [v.version for v in store.versions("m")] == [2]
    store.forget("m", 2)
    assert store.versions("m") == [] and store.versions() == []
    for i in range(100):
        assert store.versions(f"nothing-{i}") == []
    assert len(store._listings) <= 2
