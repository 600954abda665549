"""Property-based fuzzing of the HTTP API from its OpenAPI document (schemathesis), CI size.

The campaign itself (``python benchmarks/fuzz_http.py --examples 100``, thousands of cases) and this
test run the same code: every operation, requests that fit the schema and requests that break it,
against the real server (with a broken model and a tampered version in its store); every answer
must be a documented status with a body matching the documented schema, never a 5xx, and a request
the schema forbids must get a 4xx.
"""

from __future__ import annotations

import pytest

pytest.importorskip("schemathesis")

from benchmarks import fuzz_http  # noqa: E402
from benchmarks.reliability_harness import start_server  # noqa: E402

EXAMPLES = 4  # per operation, mode and path-parameter choice: a few hundred cases in all


def _report(summary: dict) -> str:
    lines = [f"{summary['failures']} failures in {summary['cases']} cases"]
    for key, examples in summary["failure_examples"].items():
        lines.append(f"- {key}: {examples[0]['message'][:400]}\n  {examples[0]['curl'][:400]}")
    return "\n".join(lines)


def test_every_answer_matches_the_schema():
    summary = fuzz_http.run(EXAMPLES, seed=20261212)
    print(f"{summary['cases']} cases ({summary['positive_cases']} positive) in {summary['seconds']} s")
    assert summary["failures"] == 0, _report(summary)
    assert summary["cases"] >= 300, summary["cases"]
    assert summary["server_5xx_in_log"] == 0 and summary["exit_code"] == 0
    forecast = summary["operations"]["POST /v1/forecast"]
    assert forecast.get("200") and forecast.get("422"), forecast  # both accepted and refused bodies reached
    # 503 and 504 are documented refusals that fuzzed input can earn (a deadline shorter than the
    # compute, a burst past the queue); any other 5xx would be a server fault
    faults = {status for op in summary["operations"].values() for status in op
              if status.startswith("5") and status not in ("503", "504")}
    assert not faults, summary["operations"]


def test_with_authentication_on():
    token = "fuzz-token"
    env = {"INTERACT_AUTH_TOKENS": token}
    with start_server(env) as server:
        summary = fuzz_http.fuzz(server.url, 3, seed=7, headers={"Authorization": f"Bearer {token}"},
                                 operations={"POST /v1/forecast", "GET /v2/models/{name}", "POST /v2/repository/index"})
    assert summary["failures"] == 0, _report(summary)
    assert summary["cases"] > 20
