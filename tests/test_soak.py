"""Soak, CI size: 20 s of moderate mixed load (HTTP, KServe, gRPC unary and streams, metrics and
health scrapes); no errors, resident memory flat. The campaign: ``python benchmarks/soak.py --minutes 5``."""

from __future__ import annotations

from benchmarks import soak


def test_twenty_seconds_of_mixed_load():
    summary = soak.run(minutes=20 / 60, scale=0.75)
    assert summary["errors"] == 0, summary["error_examples"]
    assert summary["server_counted_failures"] == 0
    answers = summary["answers"]
    for kind in ("http_forecast_k8", "http_forecast_k64", "http_kserve_infer", "grpc_forecast_k8", "grpc_stream"):
        assert answers[kind]["ok"] > 20, (kind, answers)
    assert summary["rss_growth_after_warmup"] < 0.10, summary["rss_kb"]
    assert summary["open_streams_after"] == 0 and summary["exit_code"] == 0
