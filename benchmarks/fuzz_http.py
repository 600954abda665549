"""Property-based fuzzing of the HTTP API from its own OpenAPI document (schemathesis), against the
real server on loopback.

    python benchmarks/fuzz_http.py --examples 100          # per operation and mode: thousands of cases

For every operation of ``/openapi.json``, schemathesis generates requests that fit the schema
(positive) and requests that break it (negative); each answer is checked: no server error (a 5xx
other than the documented 503, overloaded or not ready, and 504, the request's own deadline
passed), a status the schema documents, the documented content type and headers, a body that
matches the documented schema of that status, and (negative mode) a 4xx for a request the schema
forbids. Prints a JSON summary: cases per operation, statuses seen, failures by check with an
example (as curl).
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.reliability_harness import add_version, break_card, copy_store, start_server, tamper_graph  # noqa: E402

SKIP_PATHS = ("/ui",)
# The operations with request bodies get more cases: that is where the parsing is.
WEIGHTS = {
    "POST /v1/forecast": 5,
    "POST /v2/models/{name}/infer": 3,
    "POST /v2/models/{name}/versions/{version}/infer": 2,
}
# Besides random path parameters (404s, mostly), each operation is fuzzed with real names and
# versions so that the generated bodies and queries reach the code behind the lookup.
KNOWN = (
    {"name": "interact", "version": "1"},
    {"name": "interact-marginal", "version": "1"},
    {"name": "broken", "version": "1"},
    {"name": "interact", "version": "2"},
)


def _aim_at_known_models(case) -> None:
    """Three in four positive forecast bodies name a real model and version (random names are 404s)."""
    body = case.body
    if isinstance(body, dict) and "human_history" in body and hash(repr(body)) % 4 != 0:
        if "model" in body:
            body["model"] = "interact"
        if body.get("version") is not None:
            body["version"] = 1


# 503 (overloaded, not ready) and 504 (the request's own deadline passed: nothing was computed)
# are answers the API documents, not faults; any other 5xx is the server's fault.
DOCUMENTED_5XX = (503, 504)


def _checks(mode):
    from schemathesis.specs.openapi import checks as oc

    checks = [
        oc.status_code_conformance,
        oc.content_type_conformance,
        oc.response_headers_conformance,
        oc.response_schema_conformance,
    ]
    if mode.name == "NEGATIVE":
        checks.append(oc.negative_data_rejection)
    return checks


def fuzz(base_url: str, examples: int, modes=("positive", "negative"), seed: int | None = 0,
         headers: dict | None = None, operations: set[str] | None = None) -> dict:
    """Fuzz every operation of the server at ``base_url``; returns the summary (see the module doc)."""
    import requests
    import schemathesis
    from hypothesis import HealthCheck, Phase, Verbosity, given, settings
    from hypothesis import seed as hypothesis_seed
    from hypothesis.errors import Unsatisfiable
    from schemathesis.core.failures import FailureGroup  # an exception group, not an Exception
    from schemathesis import GenerationMode

    schema = schemathesis.openapi.from_url(base_url + "/openapi.json", headers=headers or {})
    session = requests.Session()
    session.headers.update(headers or {})
    totals: Counter = Counter()
    per_operation: dict[str, dict] = {}
    failures: dict[str, list] = defaultdict(list)
    started = time.perf_counter()
    for result in schema.get_all_operations():
        operation = result.ok()
        label = f"{operation.method.upper()} {operation.path}"
        if operation.path.startswith(SKIP_PATHS) or (operations and label not in operations):
            continue
        statuses: Counter = Counter()
        params = [p.name for p in operation.path_parameters] if hasattr(operation, "path_parameters") else []
        fixed = [None]
        for choice in KNOWN if params else ():
            chosen = {k: v for k, v in choice.items() if k in params}
            if chosen not in fixed:
                fixed.append(chosen)
        for mode_name, path_parameters in [(m, f) for m in modes for f in fixed]:
            mode = GenerationMode(mode_name)
            checks = _checks(mode)
            strategy = operation.as_strategy(generation_mode=mode, path_parameters=path_parameters)

            @settings(max_examples=examples * WEIGHTS.get(label, 1), deadline=None, database=None, verbosity=Verbosity.quiet,
                      suppress_health_check=list(HealthCheck), phases=[Phase.explicit, Phase.generate])
            @hypothesis_seed(seed if seed is not None else random.getrandbits(64))
            @given(case=strategy)
            def one(case):
                if mode_name == "positive":
                    _aim_at_known_models(case)
                response = case.call(base_url=base_url, session=session, timeout=30)
                statuses[response.status_code] += 1
                totals["cases"] += 1
                totals[f"{mode_name}_cases"] += 1

                def fail(title: str, message: str) -> None:
                    key = f"{label} [{mode_name}] {title}"
                    totals["failures"] += 1
                    if len(failures[key]) < 2:
                        failures[key].append({"status": response.status_code, "message": message[:600],
                                              "curl": case.as_curl_command()[:1500]})

                if response.status_code >= 500 and response.status_code not in DOCUMENTED_5XX:
                    fail("Server error", response.text)
                try:
                    case.validate_response(response, checks=checks, headers=headers)
                except (Exception, FailureGroup) as error:  # keep it, go on
                    for failure in getattr(error, "exceptions", [error]):
                        fail(getattr(failure, "title", type(failure).__name__), str(getattr(failure, "message", failure)))

            try:
                one()
            except Unsatisfiable:  # nothing in this operation to break (no parameters, no body)
                pass
        per_operation[label] = dict(sorted((str(k), v) for k, v in statuses.items()))
    return {
        "cases": totals["cases"],
        "positive_cases": totals["positive_cases"],
        "negative_cases": totals["negative_cases"],
        "failures": totals["failures"],
        "seconds": round(time.perf_counter() - started, 1),
        "operations": per_operation,
        "failure_examples": dict(failures),
    }


def run(examples: int, seed: int | None = 0, env: dict | None = None) -> dict:
    """Fuzz a server whose store also holds a broken model and a tampered version, so that the
    failure answers (not ready, failed to load) are fuzzed too."""
    with tempfile.TemporaryDirectory(prefix="interact-fuzz-") as tmp:
        store = copy_store(Path(tmp) / "store")
        add_version(store, "interact", 1, 2)
        tamper_graph(store / "interact" / "2")
        add_version(store, "interact", 1, 1, model="broken")
        break_card(store / "broken" / "1")
        settings = {"INTERACT_MODEL_STORE": str(store), "INTERACT_MODEL_CONTROL": "explicit", **(env or {})}
        with start_server(settings) as server:
            summary = fuzz(server.url, examples, seed=seed)
            summary["server_5xx_in_log"] = server.logs().count("unexpected error")
            summary["exit_code"] = server.stop()
    return summary


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--examples", type=int, default=100,
                        help="cases per operation, generation mode and path-parameter choice (x5 for /v1/forecast)")
    parser.add_argument("--seed", type=int, default=None, help="hypothesis seed (default: random)")
    parser.add_argument("--out", type=Path, help="also write the summary here (JSON)")
    args = parser.parse_args(argv)
    summary = run(args.examples, seed=args.seed)
    text = json.dumps(summary, indent=2)
    if args.out:
        args.out.write_text(text + "\n")
    print(text)
    return 0 if summary["failures"] == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
