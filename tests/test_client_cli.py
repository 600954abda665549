"""`interact-client` commands against the real server: forecast from JSON and .npz, replay of the
CoMaD snapshot with latency and FDE, and plots (PNG, animated GIF)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "clients" / "python"))

from interact_client.cli import main  # noqa: E402
from tests.conftest import HR_HUMAN_INDICES, SNAPSHOT, free_port, needs_snapshot  # noqa: E402


@pytest.fixture()
def request_json(tmp_path, comad_window):
    w = comad_window
    body = {
        "human_history": w.human_history.tolist(),
        "robot_history": {"keypoints": w.robot_history.tolist()},
        "candidates": [{"id": "goal", "keypoints": w.robot_goal.tolist()},
                       {"id": "hold", "keypoints": w.robot_history[-1].tolist()},
                       {"id": "home", "joint_positions": [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]}],
    }
    path = tmp_path / "request.json"
    path.write_text(json.dumps(body))
    return path


def run(capsys, *argv) -> tuple[int, str]:
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().out


def test_health_and_models(server, capsys):
    code, out = run(capsys, "--url", server.url, "health")
    assert code == 0 and out.strip() == "ready"
    code, out = run(capsys, "models", "--url", server.url, "--json")
    assert code == 0 and {m["name"] for m in json.loads(out)} >= {"interact", "interact-marginal"}
    code, out = run(capsys, "health", "--url", f"http://127.0.0.1:{free_port()}")
    assert code == 1 and "not reachable" in out
    target = f"127.0.0.1:{server.grpc_port}"
    code, out = run(capsys, "--grpc", target, "health")
    assert code == 0 and out.strip() == "ready"
    code, out = run(capsys, "models", "--grpc", target)
    assert code == 0 and "interact-marginal" in out and "marginal" in out.split("interact-marginal", 1)[1]


def test_forecast_from_json(server, capsys, request_json):
    code, out = run(capsys, "--url", server.url, "forecast", request_json)
    assert code == 0
    assert "goal" in out and "hold" in out and "home" in out and "round trip" in out
    code, out = run(capsys, "--url", server.url, "forecast", request_json, "--json", "--model", "interact-marginal")
    answer = json.loads(out)
    assert answer["model"] == "interact-marginal" and len(answer["forecasts"]) == 3
    assert np.asarray(answer["forecasts"][0]["human_future"]).shape == (15, 9, 3)


def test_forecast_with_the_compact_answer(server, capsys, request_json):
    answers = []
    for flags in ((), ("--compact",)):
        code, out = run(capsys, "--url", server.url, *flags, "forecast", request_json, "--json")
        assert code == 0
        answers.append(json.loads(out))
    plain, compact = answers
    assert [f["id"] for f in compact["forecasts"]] == [f["id"] for f in plain["forecasts"]] == ["goal", "hold", "home"]
    assert compact["ranking"] == plain["ranking"]
    np.testing.assert_allclose([f["human_future"] for f in compact["forecasts"]],
                               [f["human_future"] for f in plain["forecasts"]], atol=2e-5)


def test_forecast_from_npz(server, capsys, tmp_path, comad_window):
    w = comad_window
    request = tmp_path / "request.npz"
    np.savez(request, human_history=w.human_history, robot_history=w.robot_history,
             candidates=np.stack([w.robot_goal, w.robot_history[-1]]), candidate_ids=np.array(["goal", "hold"]))
    out_file = tmp_path / "answer.npz"
    code, out = run(capsys, "--url", server.url, "forecast", request, "--out", out_file)
    assert code == 0 and "goal" in out
    with np.load(out_file) as answer:
        assert answer["human_future"].shape == (2, 15, 9, 3)
        assert sorted(answer["ranking"].tolist()) == ["goal", "hold"]


def test_bad_request_exits_with_the_field(server, capsys, tmp_path, comad_window):
    body = {"human_history": comad_window.human_history.tolist(),
            "robot_history": {"keypoints": comad_window.robot_history.tolist()},
            "candidates": [{"id": "far", "keypoints": (comad_window.robot_goal + 1000).tolist()}]}
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(body))
    assert main(["--url", server.url, "forecast", str(path)]) == 2
    assert "candidates[0]" in capsys.readouterr().err


@needs_snapshot
def test_replay_over_http_reports_latency_and_fde(server, capsys):
    code, out = run(capsys, "--url", server.url, "replay", SNAPSHOT, "--speed", "0", "--json", "--no-progress")
    summary = json.loads(out)
    assert code == 0
    assert summary["mode"] == "unary/http" and summary["forecasts"] == summary["steps"] == 31
    assert summary["fde_windows"] == 16 and summary["fde_mm"] > 0
    assert 0 < summary["latency_ms"]["p50"] <= summary["latency_ms"]["p99"] <= summary["latency_ms"]["max"]
    # zero velocity on the same 16 steps, computed here from the recording: the pose at each step's
    # last frame (120 Hz frames 112, 120, ..., 232) held against the pose 1 s (120 frames) later
    human = np.asarray(json.loads((Path(SNAPSHOT) / "data.json").read_text())["Person_1"])[:, HR_HUMAN_INDICES]
    still = [np.linalg.norm(human[i] - human[i + 120], axis=-1).mean() * 1000 for i in range(112, 240, 8)]
    assert summary["zero_velocity_fde_mm"] == pytest.approx(np.mean(still), abs=0.01)
    assert summary["vs_zero_velocity_mm"] == pytest.approx(summary["fde_mm"] - summary["zero_velocity_fde_mm"], abs=0.02)
    code, out = run(capsys, "--url", server.url, "replay", SNAPSHOT, "--speed", "0", "--no-progress")
    assert "latency ms  p50" in out and "FDE" in out and "zero velocity" in out


@needs_snapshot
def test_replay_of_an_episode_with_lost_markers_scores_only_what_was_tracked(server, capsys, tmp_path):
    raw = json.loads((SNAPSHOT / "data.json").read_text())
    for frame in range(200, 261):  # the right wrist (point 6) out of view for half a second
        raw["Person_1"][frame][6] = [0.0, 0.0, 0.0]
    episode = tmp_path / "cabinet" / "HR"
    episode.mkdir(parents=True)
    (episode / "data.json").write_text(json.dumps(raw))
    (episode / "metadata.json").write_text((SNAPSHOT / "metadata.json").read_text())
    code, out = run(capsys, "--url", server.url, "replay", str(episode), "--speed", "0", "--json", "--no-progress")
    lost = json.loads(out)
    code_intact, out = run(capsys, "--url", server.url, "replay", SNAPSHOT, "--speed", "0", "--json", "--no-progress")
    intact = json.loads(out)
    assert code == code_intact == 0 and not lost["errors"] and lost["forecasts"] == intact["forecasts"]
    # the steps whose truth 1 s later has the wrist lost are not scored; the rest score as usual
    assert 0 < lost["fde_windows"] < intact["fde_windows"]
    assert lost["fde_mm"] < 1.5 * intact["fde_mm"]


@needs_snapshot
def test_replay_over_the_grpc_stream(server, capsys):
    target = f"127.0.0.1:{server.grpc_port}"
    code, out = run(capsys, "--grpc", target, "replay", SNAPSHOT, "--speed", "4", "--json", "--no-progress")
    summary = json.loads(out)
    assert code == 0 and summary["mode"] == "stream/grpc" and summary["steps"] == 360
    # 15 Hz forecasts from 14/15 s on: the same 31 instants as the unary replay, almost all answered
    assert summary["statuses"]["INSUFFICIENT_HISTORY"] == 14 and summary["forecasts"] >= 25
    assert summary["fde_mm"] > 0 and summary["latency_ms"]["p50"] > 0 and not summary["errors"]


@needs_snapshot
def test_replay_shows_a_progress_bar(server, capsys):
    from interact_client.comad import load_episode
    from interact_client.client import ForecastClient
    from interact_client.progress import Progress
    from interact_client.replay import replay_unary

    import io

    stream = io.StringIO()
    bar = Progress(3, "replay", enabled=True, stream=stream)
    with bar:
        bar.update(3, force=True)
    assert "100.0%" in stream.getvalue() and "###" in stream.getvalue()
    with ForecastClient.http(server.url) as client:
        report = replay_unary(client, load_episode(SNAPSHOT), speed=0, progress=True)
    assert report.summary()["forecasts"] == 31
    assert "replay [" in capsys.readouterr().err


def test_plot_request_writes_a_png(server, capsys, request_json, tmp_path):
    pytest.importorskip("matplotlib")
    png = tmp_path / "scene.png"
    code, out = run(capsys, "--url", server.url, "plot", request_json, "-o", png)
    assert code == 0 and png.is_file()
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    from PIL import Image

    with Image.open(png) as image:
        pixels = np.asarray(image.convert("RGB"), dtype=int)
    # something other than white and grey was drawn: the coloured forecasts and the blue robot
    coloured = np.abs(pixels - pixels.mean(axis=2, keepdims=True)).max(axis=2) > 40
    assert coloured.mean() > 0.002


@needs_snapshot
def test_plot_episode_png_and_gif(server, capsys, tmp_path):
    pytest.importorskip("matplotlib")
    png, gif = tmp_path / "episode.png", tmp_path / "replay.gif"
    code, out = run(capsys, "--url", server.url, "plot", SNAPSHOT, "-o", png, "--gif", gif, "--every", "8", "--at", "1.5")
    assert code == 0 and png.is_file() and gif.is_file()
    from PIL import Image

    with Image.open(gif) as image:
        assert image.format == "GIF" and image.n_frames == 4  # 31 steps of 1/15 s, one frame per 8
