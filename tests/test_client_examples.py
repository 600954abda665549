"""The examples under clients/examples: the planner runs against the real server and reports how
often the conditional model changes its pick; the /ui example episode is what its script makes."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

from tests.conftest import run_server

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "clients" / "examples"
SNAPSHOT = REPO.parent / "shared" / "data" / "comad_snapshot" / "cabinet" / "HR"
SHIPPED = REPO / "server" / "ui" / "static" / "examples" / "comad-cabinet-hr.json"

pytestmark = pytest.mark.skipif(not SNAPSHOT.is_dir(), reason="the CoMaD snapshot is not here")


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def test_planner_compares_the_conditional_and_marginal_picks(tmp_path, capsys):
    planner = load("planner")
    out = tmp_path / "planner.json"
    with run_server() as srv:
        assert planner.main(["--url", srv.url, "--every", "16", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "the conditional model changed the pick at" in text
    report = json.loads(out.read_text())
    summary = report["summary"]
    assert summary["steps"] == len(report["steps"]) == 8
    differ = sum(step["picks"]["interact"] != step["picks"]["interact-marginal"] for step in report["steps"])
    assert summary["changed"] == differ  # the summary counts the steps whose picks differ, no more, no less
    assert set(summary["models"]) == {"interact", "interact-marginal"}
    for step in report["steps"]:
        assert set(step["picks"]) == {"interact", "interact-marginal", "hindsight"}
        assert all(p in {"recorded", "hold", "+x", "-x", "+y", "-y", "+z", "-z"} for p in step["picks"].values())


def test_score_trades_progress_for_clearance():
    planner = load("planner")
    import numpy as np

    now = np.zeros((2, 3))
    task = np.array([[0.5, 0, 0], [0.64, 0, 0]])
    goals = planner.goals_at(now, task)
    assert len(goals) == 8 and np.allclose(goals["recorded"], task)
    # equal clearance: the task goal wins; a detour that buys enough clearance wins; too close never
    assert planner.pick(goals, {g: 0.5 for g in goals}, now, task) == "recorded"
    better = {g: 0.5 for g in goals} | {"+z": 0.56}
    assert planner.pick(goals, better, now, task) == "+z"
    unsafe = {g: 0.5 for g in goals} | {"recorded": 0.1}
    assert planner.pick(goals, unsafe, now, task) != "recorded"


def test_shipped_ui_example_is_the_snapshot_at_15_hz(tmp_path):
    maker = load("make_ui_example")
    fresh = tmp_path / "example.json"
    assert maker.main([str(SNAPSHOT), "--out", str(fresh)]) == 0
    assert json.loads(fresh.read_text()) == json.loads(SHIPPED.read_text())
