"""The Kubernetes and KServe manifests under deploy/, checked offline (no cluster).

- Every manifest validates against the Kubernetes OpenAPI schemas of the versions in K8S_VERSIONS
  (``kubernetes-validate``, strict: unknown fields are errors). The KServe InferenceService has no schema
  there, so its predictor containers are validated as the containers of a Pod.
- Base and overlay render with kustomize (``kustomize build`` or ``kubectl kustomize``) and the rendered
  objects validate too; without either tool those tests skip and say so.
- The manifests agree with the server: probe paths are routes the HTTP app serves, ports are the ones
  the configuration sets, ConfigMap keys are settings the server reads (and their values parse), the
  grace period covers the preStop sleep plus the server's shutdown grace, selectors select the pods.
"""

from __future__ import annotations

import copy
import dataclasses
import re
import shutil
import subprocess
from pathlib import Path

import pytest

yaml = pytest.importorskip("yaml", reason="PyYAML is needed to read the manifests: pip install pyyaml")

from server.config import ENV_PREFIX, Settings  # noqa: E402  (after the skip)

REPO = Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy"
BASE = DEPLOY / "k8s" / "base"
OVERLAY = DEPLOY / "k8s" / "overlays" / "example"
KSERVE = DEPLOY / "kserve" / "inferenceservice.yaml"
HTTP_SOURCES = REPO / "server" / "http"

# The oldest and the newest minor versions the manifests are meant for.
K8S_VERSIONS = ("1.29.0", "1.35.0")
SETTING_NAMES = {ENV_PREFIX + f.name.upper() for f in dataclasses.fields(Settings)}


# --- reading --------------------------------------------------------------------------------------------


def load_docs(path: Path) -> list[dict]:
    return [doc for doc in yaml.safe_load_all(path.read_text()) if doc]


def kustomization(folder: Path) -> dict:
    return yaml.safe_load((folder / "kustomization.yaml").read_text())


def resource_files(folder: Path) -> list[Path]:
    """The plain resource files a kustomization lists (not other kustomizations)."""
    files = []
    for entry in kustomization(folder)["resources"]:
        path = (folder / entry).resolve()
        if path.is_file():
            files.append(path)
    return files


def patch_files(folder: Path) -> list[Path]:
    return [folder / p["path"] for p in kustomization(folder).get("patches", []) if "path" in p]


def base_objects() -> dict[str, dict]:
    """The base's objects by kind (one of each kind but Service)."""
    objects: dict[str, dict] = {}
    for path in resource_files(BASE):
        for doc in load_docs(path):
            key = doc["kind"] if doc["kind"] != "Service" else f"Service/{doc['metadata']['name']}"
            assert key not in objects, f"two {key} in the base"
            objects[key] = doc
    return objects


def server_container(deployment: dict) -> dict:
    (container,) = [c for c in deployment["spec"]["template"]["spec"]["containers"] if c["name"] == "server"]
    return container


def kustomize_command() -> list[str] | None:
    if shutil.which("kustomize"):
        return ["kustomize", "build"]
    if shutil.which("kubectl"):
        return ["kubectl", "kustomize"]
    return None


def render(folder: Path) -> list[dict]:
    command = kustomize_command()
    if command is None:
        pytest.skip("neither kustomize nor kubectl is installed: the kustomize output is not rendered")
    done = subprocess.run([*command, str(folder)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, f"{' '.join(command)} {folder} failed:\n{done.stderr}"
    return [doc for doc in yaml.safe_load_all(done.stdout) if doc]


# --- schema validation ------------------------------------------------------------------------------------


def validate(doc: dict, where: str) -> None:
    kv = pytest.importorskip(
        "kubernetes_validate", reason="schema validation needs kubernetes-validate: pip install kubernetes-validate"
    )
    for version in K8S_VERSIONS:
        try:
            kv.validate(doc, version, strict=True)
        except kv.ValidationError as error:
            pytest.fail(f"{where}: {doc['kind']} {doc['metadata'].get('name')} invalid for Kubernetes {version}: "
                        f"{error.message} at {'/'.join(map(str, error.path))}")


def standalone_files() -> list[Path]:
    """Every complete Kubernetes object file (not kustomizations, not partial patches)."""
    return resource_files(BASE) + resource_files(OVERLAY)


@pytest.mark.parametrize("path", standalone_files(), ids=lambda p: str(p.relative_to(DEPLOY)))
def test_manifest_validates_against_the_schema(path):
    for doc in load_docs(path):
        validate(doc, str(path.relative_to(REPO)))


@pytest.mark.parametrize("folder", [BASE, OVERLAY], ids=["base", "overlay"])
def test_kustomize_output_validates(folder):
    docs = render(folder)
    assert {d["kind"] for d in docs} >= {
        "Deployment", "Service", "ConfigMap", "HorizontalPodAutoscaler", "PodDisruptionBudget", "ServiceAccount"
    }
    for doc in docs:
        validate(doc, f"kustomize output of {folder.relative_to(REPO)}")


def test_overlay_sets_namespace_image_replicas_and_patches():
    docs = render(OVERLAY)
    by_kind = {(d["kind"], d["metadata"]["name"]): d for d in docs}
    namespace = kustomization(OVERLAY)["namespace"]
    assert ("Namespace", namespace) in by_kind
    for doc in docs:
        if doc["kind"] != "Namespace":
            assert doc["metadata"].get("namespace") == namespace, f"{doc['kind']} outside {namespace}"
    deployment = by_kind[("Deployment", "interact-forecast")]
    (image,) = kustomization(OVERLAY)["images"]
    assert server_container(deployment)["image"] == f"{image['newName']}:{image['newTag']}"
    (replicas,) = kustomization(OVERLAY)["replicas"]
    assert deployment["spec"]["replicas"] == replicas["count"]
    config = by_kind[("ConfigMap", "interact-forecast-config")]["data"]
    patch = yaml.safe_load((OVERLAY / "configmap-patch.yaml").read_text())["data"]
    assert all(config[k] == v for k, v in patch.items())
    base_config = base_objects()["ConfigMap"]["data"]
    assert set(config) == set(base_config) | set(patch), "the patch merges into the base's settings"
    hpa = by_kind[("HorizontalPodAutoscaler", "interact-forecast")]["spec"]
    assert hpa["minReplicas"] <= deployment["spec"]["replicas"] <= hpa["maxReplicas"]
    resources = server_container(deployment)["resources"]
    assert resources["requests"]["cpu"] == "2", "the deployment patch applied"


def test_kserve_predictor_containers_validate_as_a_pod():
    docs = load_docs(KSERVE)
    assert docs and all(d["apiVersion"] == "serving.kserve.io/v1beta1" and d["kind"] == "InferenceService" for d in docs)
    for doc in docs:
        predictor = copy.deepcopy(doc["spec"]["predictor"])
        pod_spec = {"containers": predictor.pop("containers")}
        if "volumes" in predictor:
            pod_spec["volumes"] = predictor.pop("volumes")
        assert set(predictor) <= {"minReplicas", "maxReplicas", "scaleTarget", "scaleMetric", "serviceAccountName"}
        pod = {"apiVersion": "v1", "kind": "Pod", "metadata": {"name": doc["metadata"]["name"]}, "spec": pod_spec}
        validate(pod, f"{KSERVE.relative_to(REPO)} ({doc['metadata']['name']} predictor as a Pod)")


# --- agreement with the server --------------------------------------------------------------------------


def http_routes() -> set[str]:
    """Paths the HTTP app serves: from the app itself when it can be built, else from its sources."""
    try:
        from server.http.app import create_app

        app = create_app(None)  # routes do not need the service until a request comes
    except Exception:  # noqa: BLE001  (the app cannot be built here: read the sources instead)
        app = None
    if app is not None:
        paths: set[str] = set()

        def walk(routes) -> None:
            for route in routes:
                if getattr(route, "path", None):
                    paths.add(route.path)
                inner = getattr(route, "original_router", None) or getattr(route, "router", None)
                if inner is not None and getattr(inner, "routes", None) is not None and inner is not route:
                    walk(inner.routes)

        walk(app.routes)
        paths |= set(app.openapi().get("paths", {}))
        return paths
    text = "\n".join(p.read_text() for p in HTTP_SOURCES.rglob("*.py")) if HTTP_SOURCES.exists() else ""
    return set(re.findall(r"""["'](/v2/health/(?:live|ready))["']""", text))


def probes(container: dict) -> dict[str, dict]:
    return {kind: container[kind] for kind in ("startupProbe", "readinessProbe", "livenessProbe") if kind in container}


def port_number(container: dict, port) -> int:
    if isinstance(port, int):
        return port
    (number,) = [p["containerPort"] for p in container["ports"] if p["name"] == port]
    return number


def test_probes_hit_the_servers_health_routes_on_its_http_port():
    objects = base_objects()
    container = server_container(objects["Deployment"])
    settings = Settings.from_env(objects["ConfigMap"]["data"])
    found = probes(container)
    assert set(found) == {"startupProbe", "readinessProbe", "livenessProbe"}
    assert found["readinessProbe"]["httpGet"]["path"] == "/v2/health/ready"
    assert found["startupProbe"]["httpGet"]["path"] == "/v2/health/ready"
    assert found["livenessProbe"]["httpGet"]["path"] == "/v2/health/live"
    routes = http_routes()
    kserve_containers = [c for d in load_docs(KSERVE) for c in d["spec"]["predictor"]["containers"]]
    for where, each in [("deployment", container)] + [("kserve", c) for c in kserve_containers]:
        for kind, probe in probes(each).items():
            path = probe["httpGet"]["path"]
            if routes:
                assert path in routes, f"{where} {kind} {path} is not a route of the HTTP app ({sorted(routes)})"
            assert port_number(each, probe["httpGet"]["port"]) == settings.http_port, f"{where} {kind} port"
    if not routes:
        pytest.skip("server/http has not landed: probe paths checked against the design, not the app")


def test_container_ports_match_the_configured_ports():
    objects = base_objects()
    container = server_container(objects["Deployment"])
    settings = Settings.from_env(objects["ConfigMap"]["data"])
    ports = {p["name"]: p["containerPort"] for p in container["ports"]}
    assert ports == {"http": settings.http_port, "grpc": settings.grpc_port}
    assert settings.http_host == "0.0.0.0" and settings.grpc_host == "0.0.0.0", "listen beyond the pod's loopback"
    annotations = objects["Deployment"]["spec"]["template"]["metadata"]["annotations"]
    assert annotations["prometheus.io/port"] == str(settings.http_port)
    assert annotations["prometheus.io/path"] == "/metrics"
    for name in ("Service/interact-forecast", "Service/interact-forecast-headless"):
        service = objects[name]["spec"]
        by_name = {p["name"]: p for p in service["ports"]}
        assert set(by_name) == {"http", "grpc"}
        assert by_name["grpc"]["appProtocol"] == "grpc"
        for port in service["ports"]:
            assert port["targetPort"] in ports, f"{name} targets an unnamed port {port['targetPort']}"
    assert objects["Service/interact-forecast-headless"]["spec"]["clusterIP"] == "None"


def test_configmap_keys_are_settings_the_server_reads():
    objects = base_objects()
    sources = {
        "base ConfigMap": objects["ConfigMap"]["data"],
        "overlay ConfigMap patch": yaml.safe_load((OVERLAY / "configmap-patch.yaml").read_text())["data"],
    }
    for doc in load_docs(KSERVE):
        for container in doc["spec"]["predictor"]["containers"]:
            sources[f"kserve {doc['metadata']['name']} env"] = {e["name"]: e["value"] for e in container.get("env", [])}
    config_text = (REPO / "server" / "config.py").read_text()
    for where, data in sources.items():
        unknown = sorted(set(data) - SETTING_NAMES)
        assert not unknown, f"{where}: {unknown} are not settings of server/config.py"
        for key in data:
            field = key[len(ENV_PREFIX):].lower()
            assert re.search(rf"^\s+{field}:", config_text, re.M), f"{key}: no field {field} in server/config.py"
        assert all(isinstance(v, str) for v in data.values()), f"{where}: values must be strings"
        Settings.from_env(data)  # every value parses and validates
    merged = {**sources["base ConfigMap"], **sources["overlay ConfigMap patch"]}
    Settings.from_env(merged)


def test_selectors_select_the_pods_and_targets_exist():
    objects = base_objects()
    deployment = objects["Deployment"]
    labels = deployment["spec"]["template"]["metadata"]["labels"]
    selector = deployment["spec"]["selector"]["matchLabels"]
    assert selector.items() <= labels.items()
    for name in ("Service/interact-forecast", "Service/interact-forecast-headless"):
        assert objects[name]["spec"]["selector"].items() <= labels.items()
    assert objects["PodDisruptionBudget"]["spec"]["selector"]["matchLabels"].items() <= labels.items()
    target = objects["HorizontalPodAutoscaler"]["spec"]["scaleTargetRef"]
    assert (target["kind"], target["name"]) == ("Deployment", deployment["metadata"]["name"])
    pod = deployment["spec"]["template"]["spec"]
    assert pod["serviceAccountName"] == objects["ServiceAccount"]["metadata"]["name"]
    (env_from,) = server_container(deployment)["envFrom"]
    assert env_from["configMapRef"]["name"] == objects["ConfigMap"]["metadata"]["name"]
    # After kustomize adds the common labels, the selectors still agree.
    if kustomize_command():
        rendered = render(BASE)
        (dep,) = [d for d in rendered if d["kind"] == "Deployment"]
        pod_labels = dep["spec"]["template"]["metadata"]["labels"]
        for doc in rendered:
            if doc["kind"] == "Service":
                assert doc["spec"]["selector"].items() <= pod_labels.items()
            if doc["kind"] in ("Deployment", "PodDisruptionBudget"):
                assert doc["spec"]["selector"]["matchLabels"].items() <= pod_labels.items()


def test_grace_period_covers_prestop_and_shutdown():
    objects = base_objects()
    pod = objects["Deployment"]["spec"]["template"]["spec"]
    container = server_container(objects["Deployment"])
    settings = Settings.from_env(objects["ConfigMap"]["data"])
    command = container["lifecycle"]["preStop"]["exec"]["command"]
    assert command[0] == "sleep"
    pre_stop_s = float(command[1])
    assert 5 <= pre_stop_s <= 20
    grace = pod["terminationGracePeriodSeconds"]
    assert 30 <= grace <= 60
    assert grace >= pre_stop_s + settings.shutdown_grace_s, "SIGTERM must leave the server its shutdown grace"


def test_pods_run_as_non_root_with_a_read_only_root():
    objects = base_objects()
    pod = objects["Deployment"]["spec"]["template"]["spec"]
    container = server_container(objects["Deployment"])
    dockerfile = (REPO / "Dockerfile").read_text()
    (user,) = re.findall(r"^USER\s+(\S+)", dockerfile, re.M)
    uid, _, gid = user.partition(":")
    assert pod["securityContext"]["runAsNonRoot"] is True
    assert str(pod["securityContext"]["runAsUser"]) == uid and str(pod["securityContext"]["runAsGroup"]) == gid
    assert pod["automountServiceAccountToken"] is False
    security = container["securityContext"]
    assert security["readOnlyRootFilesystem"] is True
    assert security["allowPrivilegeEscalation"] is False
    assert security["capabilities"]["drop"] == ["ALL"]
    mounts = {m["mountPath"] for m in container["volumeMounts"]}
    assert "/tmp" in mounts, "a writable /tmp beside the read-only root"


def quantity(text: str) -> float:
    units = {"m": 1e-3, "Ki": 2**10, "Mi": 2**20, "Gi": 2**30}
    for unit, scale in units.items():
        if str(text).endswith(unit):
            return float(str(text)[: -len(unit)]) * scale
    return float(text)


def test_resources_are_set_and_requests_fit_the_limits():
    deployments = [base_objects()["Deployment"]]
    if kustomize_command():
        deployments += [d for d in render(OVERLAY) if d["kind"] == "Deployment"]
    for deployment in deployments:
        resources = server_container(deployment)["resources"]
        for key in ("cpu", "memory"):
            assert quantity(resources["requests"][key]) <= quantity(resources["limits"][key])
        # The process peaks near 270 MB (tests/test_deploy_docker.py measures it against the request).
        assert quantity(resources["requests"]["memory"]) >= 384 * 2**20, "room for the server and a model reload"


def test_hpa_scales_on_cpu_and_documents_the_queue_metric():
    text = (BASE / "hpa.yaml").read_text()
    hpa = yaml.safe_load(text)["spec"]
    (metric,) = hpa["metrics"]
    assert metric["resource"]["name"] == "cpu"
    assert 2 <= hpa["minReplicas"] < hpa["maxReplicas"]
    assert "interact_queue_depth" in text
    assert "interact_queue_depth" in (REPO / "server" / "metrics.py").read_text()
    pdb = base_objects()["PodDisruptionBudget"]["spec"]
    assert pdb["minAvailable"] < hpa["minReplicas"], "a drain must be able to evict a pod"
