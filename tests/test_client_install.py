"""`pip install ./clients/python` into a fresh virtual environment: it pulls no torch and no ONNX
Runtime, needs none of the project's packages, and its `interact-client` command talks to a real
server."""

from __future__ import annotations

import shutil
import subprocess
import venv
from pathlib import Path

import pytest

from tests.conftest import run_server

REPO = Path(__file__).resolve().parents[1]
CLIENT = REPO / "clients" / "python"


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """A fresh venv with the client installed from a clean copy of its source (no build leftovers)."""
    root = tmp_path_factory.mktemp("client-venv")
    source = root / "src"
    shutil.copytree(CLIENT, source, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    env_dir = root / "venv"
    try:
        venv.create(env_dir, with_pip=True)
    except Exception as error:  # pragma: no cover - a Python without ensurepip
        pytest.skip(f"cannot create a virtual environment with pip: {error}")
    python = env_dir / "bin" / "python"
    result = subprocess.run([str(python), "-m", "pip", "install", "-q", "--disable-pip-version-check", str(source)],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    return env_dir


def test_install_pulls_no_torch_no_onnxruntime(installed):
    python = installed / "bin" / "python"
    listing = subprocess.run([str(python), "-m", "pip", "list", "--format=freeze"], capture_output=True,
                             text=True, check=True).stdout.lower()
    names = {line.split("==")[0] for line in listing.split()}
    assert "interact-client" in names
    assert not names & {"torch", "onnxruntime", "onnx", "fastapi", "uvicorn", "interact-forecast"}, names
    assert {"numpy", "httpx", "grpcio", "protobuf"} <= names
    # and nothing of the project is importable from there
    probe = "import importlib.util as u; print([m for m in ('server', 'interact', 'torch', 'onnxruntime') if u.find_spec(m)])"
    out = subprocess.run([str(python), "-c", probe], capture_output=True, text=True, check=True, cwd=installed)
    assert out.stdout.strip() == "[]"


def test_console_script_health_against_a_real_server(installed):
    script = installed / "bin" / "interact-client"
    assert script.is_file()
    with run_server() as srv:
        result = subprocess.run([str(script), "health", "--url", srv.url], capture_output=True, text=True,
                                timeout=60, cwd=installed)
        assert result.returncode == 0 and result.stdout.strip() == "ready", result.stdout + result.stderr
        result = subprocess.run([str(script), "--url", srv.url, "models"], capture_output=True, text=True,
                                timeout=60, cwd=installed)
        assert result.returncode == 0 and "interact-marginal" in result.stdout, result.stderr
        result = subprocess.run([str(script), "health", "--grpc", f"127.0.0.1:{srv.grpc_port}"],
                                capture_output=True, text=True, timeout=60, cwd=installed)
        assert result.returncode == 0 and result.stdout.strip() == "ready", result.stdout + result.stderr
