"""Overload, CI size: three times the measured capacity for 5 s. The excess is refused (503
``overloaded``, nothing else), the refusals are cheap, the accepted requests keep a bounded latency,
memory stays flat, and the server is back to normal at once. Bounds here are loose (a shared test
machine); the figures of the full campaign (``python benchmarks/overload.py``) are in RELIABILITY.md."""

from __future__ import annotations

from benchmarks import overload


def test_three_times_capacity():
    result = overload.run(factor=3.0, duration_s=5.0, k=64, workers=1, max_queue=8, light_s=1.0, capacity_s=2.0)
    over = result["overload"]
    assert not result["unexpected_answers"], result["unexpected_answers"]  # only 200 and 503 overloaded
    assert result["not_sent_client_saturated"] < 0.2 * over["requests"], over["by_status"]
    refused = over["by_status"].get("503 overloaded", 0)
    assert refused > 0 and over["by_status"].get("200", 0) > 0, over["by_status"]
    assert result["refused_counted_by_server"] == refused
    assert over["refused_ms"]["p50"] < 100, over["refused_ms"]
    assert over["ok_ms"]["p50"] < 1000, over["ok_ms"]
    rss = result["rss_kb"]
    assert rss["max_during"] < rss["before"] + 64 * 1024, rss
    assert result["threads"]["after"] == result["threads"]["before"]
    recovery = result["recovery"]
    assert set(recovery["by_status"]) == {"200"}, recovery["by_status"]
    assert result["recovery_first_request"]["status"] == 200
    assert recovery["ok_ms"]["p50"] < max(20.0, 3 * result["light"]["ok_ms"]["p50"]), (recovery, result["light"])
    assert result["exit_code"] == 0
