"""Shared fixtures: a real server in a subprocess (``run_server``), and a CoMaD snapshot window.

``run_server`` starts ``python -m server`` through ``benchmarks.servers`` (free loopback ports, a
clean ``INTERACT_*`` environment), waits until it is live or ready, and stops it with SIGTERM
afterwards::

    @pytest.fixture(scope="module")
    def server():
        with run_server(env={"INTERACT_MAX_QUEUE": "0"}) as srv:
            yield srv          # srv.url, srv.port, srv.grpc_port, srv.logs()
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Mapping, Sequence

import httpx
import numpy as np
import pytest

from benchmarks.servers import free_port, start_service, stop_process  # noqa: F401  (free_port: for the tests)

# tritonclient's gRPC stubs and ours both define the protobuf package ``inference`` (the KServe v2
# contract) with different file layouts, and one process's descriptor pool cannot hold both. The
# suites that import tritonclient.grpc therefore run in a pytest process of their own, started by
# tests/test_tritonclient_grpc.py.
TRITON_GRPC_SUITES = ("test_grpc_kserve.py", "test_grpc_kserve_contract.py")
TRITON_GRPC_PROCESS = "INTERACT_TEST_TRITON_GRPC_PROCESS"
collect_ignore = [] if os.environ.get(TRITON_GRPC_PROCESS) == "1" else list(TRITON_GRPC_SUITES)

REPO = Path(__file__).resolve().parents[1]
SNAPSHOT = REPO.parent / "shared" / "data" / "comad_snapshot" / "cabinet" / "HR"
SNAPSHOT_EPISODE = SNAPSHOT / "data.json"
needs_snapshot = pytest.mark.skipif(not SNAPSHOT.is_dir(), reason="the CoMaD snapshot is not here")
HR_HUMAN_INDICES = [0, 1, 2, 3, 4, 5, 6, 9, 10]  # 11 recorded points -> the 9 contract joints
ROBOT_KEYPOINT_INDICES = [10, 11]
STRIDE = 8  # 120 Hz -> 15 Hz


@dataclass
class ServerProcess:
    """A running ``python -m server``; ``url`` is its HTTP base URL."""

    process: subprocess.Popen
    port: int
    grpc_port: int
    log_path: Path
    url: str = field(init=False)
    scheme: str = "http"
    verify: object = True  # httpx's verify, for an https server

    def __post_init__(self):
        self.url = f"{self.scheme}://127.0.0.1:{self.port}"

    @property
    def triton_url(self) -> str:
        """``host:port`` as tritonclient.http wants it."""
        return f"127.0.0.1:{self.port}"

    def logs(self) -> str:
        return self.log_path.read_text(errors="replace")

    def wait_for(self, path: str, timeout: float = 30.0) -> None:
        """Poll ``path`` until it answers 200; fail with the server's log if it dies or times out."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.process.poll() is not None:
                pytest.fail(f"server exited with {self.process.returncode}:\n{self.logs()}")
            try:
                if httpx.get(self.url + path, timeout=1.0, verify=self.verify).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.02)
        pytest.fail(f"server not answering 200 on {path} after {timeout} s:\n{self.logs()}")

    def stop(self, timeout: float = 15.0) -> int:
        """SIGTERM, then wait; returns the exit code (kills it if it overstays)."""
        return stop_process(self.process, timeout)


@contextlib.contextmanager
def run_server(
    args: Sequence[str] = (),
    env: Mapping[str, str] | None = None,
    wait: str | None = "ready",
    timeout: float = 60.0,
    scheme: str = "http",
    verify: object = True,
) -> Iterator[ServerProcess]:
    """Start the server (``benchmarks.servers``, the one launcher); ``wait`` = "ready", "live" or None
    (return as soon as it is spawned); ``scheme``/``verify`` for a server started with TLS settings."""
    settings = {"INTERACT_WARMUP_RUNS": "1", **(env or {})}  # fast starts; callers may override
    with start_service(settings, args=args, wait=False) as started:
        server = ServerProcess(
            process=started.process, port=started.http_port, grpc_port=started.grpc_port,
            log_path=started.log_path, scheme=scheme, verify=verify,
        )
        if wait is not None:
            server.wait_for(f"/v2/health/{wait}", timeout)
        yield server


@pytest.fixture(scope="module")
def server():
    """A server with the default settings, one per test module (a module may define its own)."""
    with run_server() as srv:
        yield srv


@pytest.fixture(scope="module")
def channel(server):
    """A plaintext gRPC channel to the module's ``server``."""
    import grpc

    with grpc.insecure_channel(f"127.0.0.1:{server.grpc_port}") as ch:
        yield ch


def stub_generator():
    """The one generator of the gRPC stubs (a development script of the client package)."""
    import importlib.util

    path = REPO / "clients" / "python" / "scripts" / "generate_proto.py"
    spec = importlib.util.spec_from_file_location("generate_proto", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def assert_stubs_current(out: Path) -> None:
    """The committed stubs are exactly what the generator writes from proto/ now (into ``out``)."""
    generate = stub_generator()
    fresh = {p.relative_to(out) for p in generate.generate(out)}
    committed = {p.relative_to(generate.PACKAGE_DIR) for p in generate.PACKAGE_DIR.rglob("*.py")}
    assert fresh == committed, "stub files differ: run `make proto`"
    for rel in sorted(fresh):
        assert (out / rel).read_text() == (generate.PACKAGE_DIR / rel).read_text(), f"{rel} is stale: run `make proto`"


# --- polling the server's state ---------------------------------------------------------------------


def metric(server, name: str, **labels) -> float:
    """The sum of a metric's samples that carry ``labels``, from ``/metrics`` (0 if absent).

    ``server`` is a ``ServerProcess`` or an HTTP base URL."""
    text = httpx.get(getattr(server, "url", server) + "/metrics", timeout=5).text
    total = 0.0
    for line in text.splitlines():
        if not line.startswith(name):
            continue
        match = re.match(r"^([a-zA-Z_:][\w:]*)(\{[^}]*\})? (\S+)$", line)
        if not match or match.group(1) != name:
            continue
        found = dict(re.findall(r'(\w+)="([^"]*)"', match.group(2) or ""))
        if all(found.get(k) == v for k, v in labels.items()):
            total += float(match.group(3))
    return total


def wait_until(predicate, timeout: float = 20.0, what: str = "") -> None:
    """Poll ``predicate`` until it holds; fail with ``what`` after ``timeout`` seconds."""
    end = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < end, what or "the condition never held"
        time.sleep(0.02)


# --- data -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Window:
    """One 2 s window of the CoMaD snapshot at 15 Hz, as model inputs (float32, z-up metres)."""

    human_history: np.ndarray  # [15, 9, 3]
    robot_history: np.ndarray  # [15, 2, 3]
    robot_goal: np.ndarray  # [2, 3]: the robot's keypoints 1 s after the last history frame
    human_future: np.ndarray  # [15, 9, 3]
    start: int  # first frame, at 15 Hz


@pytest.fixture(scope="session")
def comad_window() -> Window:
    """The first window of the snapshot whose frames have every marker."""
    raw = json.loads(SNAPSHOT_EPISODE.read_text())
    human = np.asarray(raw["Person_1"], np.float32)[::STRIDE][:, HR_HUMAN_INDICES]
    robot = np.asarray(raw["Robot"], np.float32)[::STRIDE][:, ROBOT_KEYPOINT_INDICES]
    for start in range(len(human) - 29):
        frames = slice(start, start + 30)
        if np.all(np.abs(human[frames]).sum(-1) > 0) and np.all(np.abs(robot[frames]).sum(-1) > 0):
            return Window(
                human_history=human[start : start + 15],
                robot_history=robot[start : start + 15],
                robot_goal=robot[start + 29],
                human_future=human[start + 15 : start + 30],
                start=start,
            )
    raise AssertionError("no complete window in the snapshot")


def still_document(ids: Sequence[str] = ("a",), **fields) -> dict:
    """A ``/v1/forecast`` body for a still scene: the person's joints at 0.5 m, the robot at the origin,
    candidate ``i`` at 0.1 i m (``fields``: more top-level fields)."""
    return {
        "human_history": np.full((15, 9, 3), 0.5).tolist(),
        "robot_history": {"keypoints": np.zeros((15, 2, 3)).tolist()},
        "candidates": [{"id": cid, "keypoints": np.full((2, 3), 0.1 * i).tolist()} for i, cid in enumerate(ids)],
        **fields,
    }


def still_grpc_request(ids: Sequence[str] = ("a",)):
    """``still_document`` as an ``interact.v1`` ``ForecastRequest``."""
    from forecast_proto.interact.v1 import forecast_pb2 as pb

    def tensor(a) -> pb.Tensor:
        a = np.asarray(a, np.float32)
        return pb.Tensor(shape=a.shape, data=a.ravel().tolist())

    return pb.ForecastRequest(
        human_history=tensor(np.full((15, 9, 3), 0.5)),
        robot_history=pb.RobotHistory(keypoints=tensor(np.zeros((15, 2, 3)))),
        candidates=[pb.Candidate(id=cid, keypoints=tensor(np.full((2, 3), 0.1 * i))) for i, cid in enumerate(ids)],
    )
