"""Several server processes on one machine: one event loop per core, the same two ports for all.

A process runs one event loop, and that loop (reading, checking and answering requests) is what
limits one process's throughput long before the cores do. With ``processes`` > 1 the process that
was started becomes a supervisor and runs that many server processes:

- HTTP: the supervisor binds and listens on the port once and hands the socket to every process;
  each accepts on it when it is free, so connections go to the processes that have time.
- gRPC: grpc binds its own sockets, so each process binds the port with ``SO_REUSEPORT`` and the
  kernel spreads new connections over them. The supervisor holds the port bound (not listening)
  so that port 0 resolves to one port for all and the port stays theirs. A gRPC channel is one
  connection: one client's calls all reach one process; several clients (robots) spread.
- A process that dies is restarted (at most ``RESTART_LIMIT`` times in ``RESTART_WINDOW_S``, then
  the supervisor stops everything and exits 1, for the orchestrator to act). SIGTERM or SIGINT is
  passed on; each process drains as a single server does; the supervisor exits 0 if they all did.
  A process whose supervisor is gone (killed) stops by itself.
- ``/metrics`` covers every process whichever one answers the scrape: each writes its own
  exposition to a shared folder every ``PUBLISH_S`` and serves all of them, each series labelled
  with ``process``; the others' figures are at most ``PUBLISH_S`` old.

What stays per process: model sessions, queue, in-flight and stream limits, ``/v1/stats``, health.
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from server.config import Settings

log = logging.getLogger("server.processes")

PUBLISH_S = 1.0
RESTART_DELAY_S = 1.0
RESTART_LIMIT = 5
RESTART_WINDOW_S = 60.0
BACKLOG = 2048
# How a server process learns it is one of several (set by the supervisor, read by `Worker.from_env`).
ENV_INDEX = "INTERACT_PROCESS_INDEX"
ENV_HTTP_FD = "INTERACT_PROCESS_HTTP_FD"
ENV_METRICS_DIR = "INTERACT_PROCESS_METRICS_DIR"
ENV_SUPERVISOR = "INTERACT_PROCESS_SUPERVISOR_PID"
ENV_JOIN_WHEN_READY = "INTERACT_PROCESS_JOIN_WHEN_READY"


# --- inside one server process ------------------------------------------------------------------------


@dataclass(frozen=True)
class Worker:
    """What a server process started by the supervisor knows about its place among the others."""

    index: int
    http_fd: int
    metrics_dir: Path
    supervisor_pid: int
    # Take connections only once the models are warm: every process but the first one started, so
    # that a process joining (or replacing one) never answers "not ready" to a request the others
    # could serve, while the first still answers health probes during the start.
    join_when_ready: bool = False

    @classmethod
    def from_env(cls, environ=None) -> Worker | None:
        environ = os.environ if environ is None else environ
        if ENV_INDEX not in environ:
            return None
        return cls(
            index=int(environ[ENV_INDEX]),
            http_fd=int(environ[ENV_HTTP_FD]),
            metrics_dir=Path(environ[ENV_METRICS_DIR]),
            supervisor_pid=int(environ[ENV_SUPERVISOR]),
            join_when_ready=environ.get(ENV_JOIN_WHEN_READY) == "1",
        )

    def http_socket(self) -> socket.socket:
        return socket.socket(fileno=self.http_fd)

    def supervisor_alive(self) -> bool:
        return os.getppid() == self.supervisor_pid

    def publish(self, exposition: bytes) -> None:
        """Leave this process's metrics where the others read them (whole files only: write, rename)."""
        path = metrics_file(self.metrics_dir, self.index)
        partial = path.with_suffix(".partial")
        partial.write_bytes(exposition)
        os.replace(partial, path)

    def merged(self, exposition: bytes) -> bytes:
        """Every process's metrics, this one's as of now, each series labelled with its process."""
        texts = {self.index: exposition}
        for path in sorted(self.metrics_dir.glob("process-*.prom")):
            index = int(path.stem.removeprefix("process-"))
            if index != self.index:
                try:
                    texts[index] = path.read_bytes()
                except OSError:  # being replaced right now: it is there again at the next scrape
                    pass
        return merge_expositions(texts)


def metrics_file(folder: Path, index: int) -> Path:
    """Where server process ``index`` publishes its metrics for the others."""
    return folder / f"process-{index}.prom"


def merge_expositions(texts: dict[int, bytes]) -> bytes:
    """Prometheus text expositions of several processes as one: one family block per metric name,
    every sample with a ``process`` label added."""
    families: dict[str, list[list[str]]] = {}  # name -> [header lines, sample lines]
    for index in sorted(texts):
        label = f'process="{index}"'
        family = None
        for line in texts[index].decode().splitlines():
            if line.startswith("# HELP ") or line.startswith("# TYPE "):
                name = line.split(" ", 3)[2]
                family = families.setdefault(name, [[], []])
                if len(family[0]) < 2 and line not in family[0]:
                    family[0].append(line)
            elif line and not line.startswith("#") and family is not None:
                brace, space = line.find("{"), line.find(" ")
                if 0 <= brace < space:
                    closing = "" if line[brace + 1] == "}" else ","
                    line = f"{line[:brace + 1]}{label}{closing}{line[brace + 1:]}"
                else:
                    line = f"{line[:space]}{{{label}}}{line[space:]}"
                family[1].append(line)
    out = [line for header, samples in families.values() for line in (*header, *samples)]
    return ("\n".join(out) + "\n").encode()


# --- the supervisor -------------------------------------------------------------------------------------


def _bound(host: str, port: int, *, listen: bool) -> socket.socket:
    """The HTTP socket every process accepts on (listen), or the gRPC port's reservation."""
    host = host.strip("[]")
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if not listen:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        sock.bind((host, port))
        if listen:
            sock.listen(BACKLOG)
            sock.set_inheritable(True)
    except OSError:
        sock.close()
        raise
    return sock


class Supervisor:
    """Starts, watches, restarts and stops the server processes (see the module docstring)."""

    def __init__(self, settings: Settings, argv: Sequence[str]):
        self.settings = settings
        self.argv = list(argv)
        self.count = settings.process_count
        self.stopping = False
        self.children: dict[int, subprocess.Popen | None] = {}
        self.restart_at: dict[int, float] = {}
        self.restarts: deque[float] = deque()

    def run(self) -> int:
        try:
            http = _bound(self.settings.http_host, self.settings.http_port, listen=True)
            grpc_reservation = _bound(self.settings.grpc_host, self.settings.grpc_port, listen=False)
        except OSError as error:
            log.error("cannot start: cannot bind the HTTP or gRPC port: %s", error)
            return 2
        self.http, self.grpc_port = http, grpc_reservation.getsockname()[1]
        self.metrics_dir = Path(tempfile.mkdtemp(prefix="interact-metrics-"))
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, self._on_signal)
        log.info("%d server processes: HTTP on %s:%d, gRPC on %s:%d", self.count, self.settings.http_host,
                 http.getsockname()[1], self.settings.grpc_host, self.grpc_port)
        code = 1
        try:
            for index in range(self.count):
                self._start(index, first=index == 0)
            code = self._watch()
        finally:
            http.close()
            grpc_reservation.close()
            stopped = self._stop_all()
            shutil.rmtree(self.metrics_dir, ignore_errors=True)
        return code or stopped

    def _on_signal(self, sig, frame) -> None:
        self.stopping = True

    def _start(self, index: int, *, first: bool = False) -> None:
        env = dict(os.environ)
        env.update({
            ENV_INDEX: str(index),
            ENV_HTTP_FD: str(self.http.fileno()),
            ENV_METRICS_DIR: str(self.metrics_dir),
            ENV_SUPERVISOR: str(os.getpid()),
            ENV_JOIN_WHEN_READY: "0" if first else "1",
        })
        command = [sys.executable, "-m", "server", *self.argv, "--grpc-port", str(self.grpc_port)]
        # Own session: a terminal's Ctrl-C reaches the supervisor only, which passes on one SIGTERM.
        self.children[index] = subprocess.Popen(command, env=env, pass_fds=(self.http.fileno(),),
                                                start_new_session=True)

    def _watch(self) -> int:
        while not self.stopping:
            now = time.monotonic()
            for index, child in self.children.items():
                if child is not None and child.poll() is not None:
                    log.error("server process %d (pid %d) exited with %s; restarting it", index, child.pid,
                              child.returncode)
                    self.children[index] = None
                    metrics_file(self.metrics_dir, index).unlink(missing_ok=True)  # no stale figures
                    self.restart_at[index] = now + RESTART_DELAY_S
                    self.restarts.append(now)
            while self.restarts and self.restarts[0] < now - RESTART_WINDOW_S:
                self.restarts.popleft()
            if len(self.restarts) > RESTART_LIMIT:
                log.error("%d restarts in %g s: stopping", len(self.restarts), RESTART_WINDOW_S)
                return 1
            for index, when in list(self.restart_at.items()):
                if when <= now:
                    del self.restart_at[index]
                    self._start(index)
            time.sleep(0.1)
        return 0

    def _stop_all(self) -> int:
        """SIGTERM to every process, then wait for them to drain (and kill what outlives the grace)."""
        alive = [c for c in self.children.values() if c is not None and c.poll() is None]
        for child in alive:
            child.send_signal(signal.SIGTERM)
        end = time.monotonic() + self.settings.shutdown_grace_s + 10.0
        for child in alive:
            try:
                child.wait(max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.error("server process pid %d did not stop in time: killed", child.pid)
                child.kill()
                child.wait()
        # A process still starting when the signal came has no handler for it yet: ended by it, cleanly.
        return 0 if all(c.returncode in (0, -signal.SIGTERM) for c in alive) else 1


def supervise(settings: Settings, argv: Sequence[str] | None = None) -> int:
    """Run ``settings.process_count`` server processes until a stop signal; the exit code."""
    return Supervisor(settings, sys.argv[1:] if argv is None else argv).run()
