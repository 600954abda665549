"""Servers under test as child processes: started on free loopback ports, waited for, stopped.

    with start_service(env={"INTERACT_BATCH_MAX_DELAY_US": "200"}) as server:
        ...  # server.http, server.grpc ("127.0.0.1:PORT"), server.url, server.cpu_s(), server.logs()

Every server gets a clean ``INTERACT_*`` environment plus what the caller asks for, and is stopped
with SIGTERM (then SIGKILL) when the block ends, whatever happens inside it.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Mapping, Sequence

REPO = Path(__file__).resolve().parents[1]
HOST = "127.0.0.1"
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((HOST, 0))
        return sock.getsockname()[1]


@dataclass
class Server:
    """A running server process and where it listens."""

    name: str
    process: subprocess.Popen
    http_port: int
    grpc_port: int | None
    log_path: Path

    @property
    def http(self) -> str:
        return f"{HOST}:{self.http_port}"

    @property
    def url(self) -> str:
        return f"http://{self.http}"

    @property
    def grpc(self) -> str:
        return f"{HOST}:{self.grpc_port}"

    @property
    def pid(self) -> int:
        return self.process.pid

    def cpu_s(self) -> float:
        """CPU seconds (user + system) the process and its live child processes (several server
        processes: its supervised ones) have used so far, all their threads."""
        return sum(_cpu_s(pid) for pid in _with_children(self.process.pid))

    def logs(self) -> str:
        return self.log_path.read_text(errors="replace")

    def get(self, path: str, timeout: float = 2.0) -> bytes:
        """The body of a 200 answer (raises on any other)."""
        with urllib.request.urlopen(self.url + path, timeout=timeout) as response:
            return response.read()

    def status(self, path: str, timeout: float = 5.0) -> int:
        """The HTTP status a GET of ``path`` gets."""
        try:
            with urllib.request.urlopen(self.url + path, timeout=timeout) as response:
                return response.status
        except urllib.error.HTTPError as error:
            return error.code

    def stop(self, timeout: float = 15.0) -> int:
        return stop_process(self.process, timeout)


def stop_process(process: subprocess.Popen, timeout: float = 15.0) -> int:
    """SIGTERM, then wait (SIGKILL past ``timeout``); the exit code. Idempotent."""
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(5)
    return process.returncode


def _cpu_s(pid: int, thread: int | None = None) -> float:
    """CPU seconds (user + system) of process ``pid``, or of its one ``thread`` (a native thread id)."""
    stat = f"/proc/{pid}/stat" if thread is None else f"/proc/{pid}/task/{thread}/stat"
    try:
        fields = Path(stat).read_text().rsplit(")", 1)[1].split()
    except FileNotFoundError:  # it ended meanwhile
        return 0.0
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


def _with_children(pid: int) -> list[int]:
    try:
        children = [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except FileNotFoundError:
        children = []
    return [pid] + [p for child in children for p in _with_children(child)]


def _wait_ready(server: Server, path: str, timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if server.process.poll() is not None:
            raise RuntimeError(f"{server.name} exited with {server.process.returncode}:\n{server.logs()[-3000:]}")
        try:
            server.get(path, timeout=1.0)
            return
        except (urllib.error.URLError, ConnectionError, OSError):
            time.sleep(0.05)
    raise RuntimeError(f"{server.name} not ready on {path} after {timeout} s:\n{server.logs()[-3000:]}")


@contextlib.contextmanager
def _process(
    name: str, command: Sequence[str], env: Mapping[str, str], http_port: int, grpc_port: int | None,
    ready_path: str | None, timeout: float, root: Path = REPO,
) -> Iterator[Server]:
    log_file = tempfile.NamedTemporaryFile(prefix=f"bench-{name}-", suffix=".log", delete=False)
    process = subprocess.Popen(
        list(command), cwd=root, env=dict(env), stdout=log_file, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
    )
    server = Server(name, process, http_port, grpc_port, Path(log_file.name))
    try:
        if ready_path is not None:
            _wait_ready(server, ready_path, timeout)
        yield server
    finally:
        server.stop()
        log_file.close()
        with contextlib.suppress(OSError):
            os.unlink(log_file.name)


def _environment(env: Mapping[str, str] | None, root: Path = REPO) -> dict[str, str]:
    """This environment without any server setting or tracing exporter, plus ``env`` (``root``: the
    source tree the server is imported from)."""
    environment = {k: v for k, v in os.environ.items() if not k.startswith(("INTERACT_", "OTEL_"))}
    environment["PYTHONPATH"] = os.pathsep.join(filter(None, [str(root), environment.get("PYTHONPATH")]))
    environment.update(env or {})
    return environment


def start_service(env: Mapping[str, str] | None = None, timeout: float = 90.0, args: Sequence[str] = (),
                  wait: bool = True, root: Path = REPO, name: str = "service", launcher: Sequence[str] = ()):
    """The forecasting service (``python -m server``): HTTP and gRPC in one process (``args``: more flags;
    ``wait=False``: return as soon as it is started, not once it is ready; ``root``: another checkout
    of this project to run the server of, with its own model store; ``launcher``: what to run instead of
    ``python -m server``, taking the same flags, such as a wrapper that times the server's steps)."""
    http_port, grpc_port = free_port(), free_port()
    command = [
        *(launcher or (sys.executable, "-m", "server")), "--http-host", HOST, "--http-port", str(http_port),
        "--grpc-host", HOST, "--grpc-port", str(grpc_port), *args,
    ]  # fmt: skip
    ready = "/v2/health/ready" if wait else None
    return _process(name, command, _environment(env, Path(root)), http_port, grpc_port, ready, timeout, Path(root))


def start_peer(env: Mapping[str, str] | None = None, timeout: float = 90.0):
    """The peer (``benchmarks/peer_service.py``): FastAPI + torch eager, one pass per candidate."""
    http_port = free_port()
    command = [sys.executable, str(REPO / "benchmarks" / "peer_service.py"), "--host", HOST, "--port", str(http_port)]
    return _process("peer", command, _environment(env), http_port, None, "/health", timeout)


def start_floor(env: Mapping[str, str] | None = None, timeout: float = 60.0):
    """The transport floor (``benchmarks/floor_service.py``): uvicorn and grpc.aio answering prebuilt bytes."""
    http_port, grpc_port = free_port(), free_port()
    command = [sys.executable, str(REPO / "benchmarks" / "floor_service.py"), "--host", HOST,
               "--port", str(http_port), "--grpc-port", str(grpc_port)]
    return _process("floor", command, _environment(env), http_port, grpc_port, "/health", timeout)


def start_strong_peers(env: Mapping[str, str] | None = None, timeout: float = 60.0):
    """The strong peers (``benchmarks/strong_peers.py``): tuned FastAPI and plain grpc.aio on the service's graph."""
    http_port, grpc_port = free_port(), free_port()
    command = [sys.executable, str(REPO / "benchmarks" / "strong_peers.py"), "--host", HOST,
               "--port", str(http_port), "--grpc-port", str(grpc_port)]
    return _process("strong-peers", command, _environment(env), http_port, grpc_port, "/health", timeout)
