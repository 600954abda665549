"""Monitoring config under deploy/monitoring/: Prometheus scrape job, alerting rules, Grafana dashboard.

- ``promtool check rules`` and ``promtool test rules`` (the rules' unit tests in alerts_test.yaml) when
  promtool is installed (Debian package ``prometheus``); a structure check of the rules always.
- ``promtool check config`` on prometheus.yml. Debian's promtool is built without Kubernetes service
  discovery, so where it refuses ``kubernetes_sd_configs`` the job is checked with that one block swapped
  for a static target, and the discovery block is checked for structure here.
- Every metric that rules and dashboard query is one the server exports (server/metrics.py's registry);
  the running server's /metrics is checked too, in tests/test_deploy_docker.py.
- The dashboard's queries parse as PromQL (as recording rules through promtool) and cover the panels
  an operator needs.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

yaml = pytest.importorskip("yaml", reason="PyYAML is needed to read the monitoring config: pip install pyyaml")

REPO = Path(__file__).resolve().parents[1]
MONITORING = REPO / "deploy" / "monitoring"
ALERTS = MONITORING / "alerts.yaml"
ALERT_TESTS = MONITORING / "alerts_test.yaml"
PROMETHEUS = MONITORING / "prometheus.yml"
DASHBOARD = MONITORING / "grafana-dashboard.json"
DEPLOYMENT = REPO / "deploy" / "k8s" / "base" / "deployment.yaml"

# Series Prometheus itself makes; everything else must come from the server.
PROMETHEUS_SERIES = {"up"}
PROMQL_WORDS = {
    "sum", "by", "without", "rate", "irate", "increase", "histogram_quantile", "max", "min", "avg", "count",
    "avg_over_time", "max_over_time", "min_over_time", "label_values", "le", "on", "ignoring", "group_left",
    "group_right", "and", "or", "unless", "bool", "offset", "absent", "clamp_min", "clamp_max", "topk",
}


def promtool() -> str:
    path = shutil.which("promtool")
    if path is None:
        pytest.skip("promtool is not installed (Debian: apt-get install prometheus)")
    return path


def run(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(args, capture_output=True, text=True, timeout=timeout)


# --- what the server exports ------------------------------------------------------------------------------


def exported_series() -> set[str]:
    """Sample names of the server's registry, with one observation of everything recorded."""
    from server.metrics import Metrics

    metrics = Metrics()
    metrics.bind(queue_depth=lambda: 0.0, in_flight=lambda: 0.0, ready=lambda: True)
    metrics.observe_request(
        model="interact", version="1", protocol="http", code="ok",
        total_s=0.004, queue_s=0.001, compute_s=0.002, candidates=3,
    )
    metrics.model_state.labels("interact", "1", "ready").set(1.0)
    try:
        from server.grpc_api.metrics import StreamMetrics
    except ImportError:  # the gRPC side is optional here; its declarations are read below
        pass
    else:
        streams = StreamMetrics(metrics.registry)
        streams.refused.inc()
        streams.responses.labels("ok").inc()
    names = set()
    for family in metrics.registry.collect():
        names.add(family.name)
        names.update(sample.name for sample in family.samples)
    # Other modules may register more (gRPC streams): read their declarations from the sources as well.
    suffixes = {"Counter": ("_total",), "Gauge": ("",), "Histogram": ("_bucket", "_sum", "_count"), "Summary": ("_sum", "_count")}
    for path in (REPO / "server").rglob("*.py"):
        for kind, name in re.findall(r"""\b(Counter|Gauge|Histogram|Summary)\(\s*["'](interact_[a-z0-9_]+)["']""", path.read_text()):
            base = name[: -len("_total")] if kind == "Counter" and name.endswith("_total") else name
            names.update(base + suffix for suffix in suffixes[kind])
    return names


def referenced_series(expr: str) -> set[str]:
    """Metric names an expression reads (not labels, functions, or recording-rule names)."""
    expr = re.sub(r"label_values\((.*),\s*\w+\)", r"\1", expr)  # Grafana: label_values(series, label)
    expr = re.sub(r"\{[^}]*\}", "", expr)  # label matchers
    expr = re.sub(r'"[^"]*"', "", expr)
    expr = re.sub(r"\[[^\]]*\]", "", expr)  # ranges
    expr = re.sub(r"\b(by|without|on|ignoring|group_left|group_right)\s*\([^)]*\)", "", expr)
    names = set(re.findall(r"\b([a-zA-Z_][a-zA-Z0-9_:]*)\b", expr))
    return {n for n in names if n not in PROMQL_WORDS and ":" not in n and not n.startswith("__") and not n[0].isdigit()}


def rules() -> list[dict]:
    return [rule for group in yaml.safe_load(ALERTS.read_text())["groups"] for rule in group["rules"]]


def dashboard() -> dict:
    return json.loads(DASHBOARD.read_text())


def dashboard_exprs() -> list[str]:
    exprs = [t["expr"] for p in dashboard()["panels"] for t in p.get("targets", [])]
    exprs += [v["query"]["query"] for v in dashboard()["templating"]["list"] if v.get("type") == "query"]
    return exprs


def as_plain_promql(expr: str) -> str:
    """A dashboard query with Grafana's variables filled in, as Prometheus would receive it."""
    expr = expr.replace("$__rate_interval", "5m").replace("$__interval", "1m")
    expr = re.sub(r"\$\{?\w+\}?", ".*", expr)
    return expr


# --- rules ---------------------------------------------------------------------------------------------


def test_promtool_checks_the_rules():
    done = run(promtool(), "check", "rules", str(ALERTS))
    assert done.returncode == 0, done.stdout + done.stderr


def test_promtool_unit_tests_of_the_alerts_pass():
    done = run(promtool(), "test", "rules", str(ALERT_TESTS), timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr


def test_rules_have_the_alerts_an_operator_needs():
    found = {r["alert"]: r for r in rules() if "alert" in r}
    needed = {
        "InteractHighErrorRate", "InteractP99LatencyHigh", "InteractQueueSaturated", "InteractRequestsRefused",
        "InteractNotReady", "InteractModelLoadFailed", "InteractTargetDown", "InteractInternalErrors",
        "InteractStreamsRefused",
    }
    assert needed <= set(found)
    for name, rule in found.items():
        assert rule["labels"]["severity"] in ("warning", "critical"), name
        assert rule["annotations"]["summary"] and rule["annotations"]["description"], name
        assert re.fullmatch(r"\d+[smh]", rule.get("for", "0s")), name
    assert "interact_request_duration_seconds_bucket" in found["InteractP99LatencyHigh"]["expr"]
    assert "histogram_quantile(0.99" in found["InteractP99LatencyHigh"]["expr"]
    assert 'state="failed"' in found["InteractModelLoadFailed"]["expr"]
    # Every alert has a unit test.
    tested = {t["alertname"] for case in yaml.safe_load(ALERT_TESTS.read_text())["tests"] for t in case.get("alert_rule_test", [])}
    assert set(found) <= tested, f"alerts without a promtool test: {sorted(set(found) - tested)}"


def test_error_codes_in_rules_are_codes_the_server_uses():
    from server import reload  # noqa: F401  (its errors carry codes too)
    from server.errors import ServiceError

    codes, kinds = {"ok", "cancelled"}, [ServiceError]  # "cancelled": a client that went away (server.core.record)
    while kinds:
        kind = kinds.pop()
        codes.add(kind.code)
        kinds += kind.__subclasses__()
    used = set()
    for rule in rules():
        for alternatives in re.findall(r'code[!=]~?"([^"]+)"', rule["expr"]):
            used.update(alternatives.split("|"))
    assert used, "the rules select on codes"
    assert used <= codes, f"codes the server never sets: {sorted(used - codes)}"


def test_rule_and_dashboard_metrics_are_exported_by_the_server():
    exported = exported_series() | PROMETHEUS_SERIES
    exprs = [r["expr"] for r in rules()] + dashboard_exprs()
    referenced = set().union(*(referenced_series(e) for e in exprs))
    assert {"interact_requests_total", "interact_request_duration_seconds_bucket", "interact_queue_depth",
            "interact_model_load_state", "interact_server_ready"} <= referenced
    missing = sorted(referenced - exported)
    assert not missing, f"queried but not exported by server/metrics.py: {missing}"


# --- scrape config ----------------------------------------------------------------------------------------


def scrape_job() -> dict:
    (job,) = [j for j in yaml.safe_load(PROMETHEUS.read_text())["scrape_configs"] if j["job_name"] == "interact-forecast"]
    return job


def test_promtool_checks_the_scrape_config(tmp_path):
    tool = promtool()
    done = run(tool, "check", "config", str(PROMETHEUS))
    if done.returncode != 0 and "kubernetes_sd_configs not found" in done.stdout + done.stderr:
        # This promtool has no Kubernetes discovery (Debian's build): check everything else.
        config = yaml.safe_load(PROMETHEUS.read_text())
        for job in config["scrape_configs"]:
            if job.pop("kubernetes_sd_configs", None) is not None:
                job["static_configs"] = [{"targets": ["127.0.0.1:8000"]}]
        config["rule_files"] = [str(MONITORING / f) for f in config.get("rule_files", [])]
        swapped = tmp_path / "prometheus.yml"
        swapped.write_text(yaml.safe_dump(config))
        done = run(tool, "check", "config", str(swapped))
    assert done.returncode == 0, done.stdout + done.stderr


def test_scrape_job_discovers_the_deployments_pods_on_the_metrics_port():
    job = scrape_job()
    assert job["metrics_path"] == "/metrics"
    (sd,) = job["kubernetes_sd_configs"]
    assert sd["role"] == "pod"
    deployment = yaml.safe_load(DEPLOYMENT.read_text())
    pod_labels = {"app.kubernetes.io/name": "interact-forecast"}  # added to the pods by the base's kustomization
    pod_labels.update(deployment["spec"]["template"]["metadata"]["labels"])
    (container,) = deployment["spec"]["template"]["spec"]["containers"]
    port_names = {p["name"] for p in container["ports"]}
    keeps = {tuple(r["source_labels"]): r["regex"] for r in job["relabel_configs"] if r.get("action") == "keep"}
    label_key = ("__meta_kubernetes_pod_label_app_kubernetes_io_name",)
    assert re.fullmatch(keeps[label_key], pod_labels["app.kubernetes.io/name"])
    port_key = ("__meta_kubernetes_pod_container_port_name",)
    assert [p for p in port_names if re.fullmatch(keeps[port_key], p)] == ["http"], "one target per pod, on HTTP"
    targets = {r.get("target_label") for r in job["relabel_configs"]}
    assert {"namespace", "pod"} <= targets, "the rules and dashboard group by namespace and pod"
    from server.http.app import create_app

    assert "/metrics" in create_app(None).openapi()["paths"], "the server serves /metrics"


# --- dashboard -----------------------------------------------------------------------------------------------


def test_dashboard_is_well_formed():
    board = dashboard()
    panels = board["panels"]
    ids = [p["id"] for p in panels]
    assert len(ids) == len(set(ids)), "panel ids are unique"
    assert board["uid"] and board["title"]
    for panel in panels:
        if panel["type"] == "row":
            continue
        assert panel["targets"], panel["title"]
        assert panel["datasource"]["uid"] == "${datasource}", panel["title"]
        for target in panel["targets"]:
            assert target["expr"].strip(), panel["title"]
    names = {v["name"] for v in board["templating"]["list"]}
    assert {"datasource", "namespace", "pod"} <= names
    # No two panels overlap on the grid.
    cells = set()
    for panel in panels:
        g = panel["gridPos"]
        for x in range(g["x"], g["x"] + g["w"]):
            for y in range(g["y"], g["y"] + g["h"]):
                assert (x, y) not in cells, f"{panel['title']} overlaps another panel"
                cells.add((x, y))
        assert g["x"] + g["w"] <= 24


def test_dashboard_shows_what_an_operator_needs():
    exprs = "\n".join(dashboard_exprs())
    for needed in ("interact_requests_total", "interact_queue_depth", "interact_grpc_open_streams", "interact_candidates_per_request",
                   "interact_model_load_state", "interact_server_ready", "interact_queue_duration_seconds",
                   "interact_compute_duration_seconds"):
        assert needed in exprs, needed
    for quantile in ("0.5", "0.9", "0.99"):
        assert f"histogram_quantile({quantile}, sum by (le" in exprs, quantile
    titles = " ".join(p["title"].lower() for p in dashboard()["panels"])
    assert "interact_grpc_open_streams" in exprs
    for word in ("request rate", "error", "latency", "queue", "candidates", "model", "stream"):
        assert word in titles, word


def test_dashboard_queries_parse_as_promql(tmp_path):
    tool = promtool()
    rules_file = {
        "groups": [{
            "name": "dashboard",
            "rules": [{"record": f"dashboard:query:{i}", "expr": as_plain_promql(e)}
                      for i, e in enumerate(dashboard_exprs()) if not e.startswith("label_values(")],
        }]
    }
    path = tmp_path / "dashboard_rules.yaml"
    path.write_text(yaml.safe_dump(rules_file))
    done = run(tool, "check", "rules", str(path))
    assert done.returncode == 0, done.stdout + done.stderr
