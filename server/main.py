"""Entry point: build the runtime once, serve it over HTTP (and gRPC), shut down gracefully.

One process, one event loop, one ``Forecaster`` (model store, executor, metrics) shared by
every protocol, and one token set, tracer and TLS configuration shared by both servers. With
``processes`` > 1 the started process supervises that many such processes (``server.processes``).

On SIGTERM or SIGINT the service turns unready on the loop's next turn (so a request that the loop
is in the middle of handling is still accepted), the servers stop accepting, in-flight requests and
streams finish (up to ``shutdown_grace_s``), queued work drains, and the process exits 0. Bad
settings (an unreadable certificate or token file) stop the start with exit code 2 and one line
that names the setting.
"""

from __future__ import annotations

import asyncio
import gc
import logging
import signal
from typing import Awaitable, Callable, Sequence

import uvicorn

from server import tls as tls_files
from server import tracing
from server.auth import TokenSet
from server.config import Settings
from server.core import Forecaster
from server.grpc_api import start_grpc_server
from server.http import create_app
from server.logs import setup_logging
from server.processes import PUBLISH_S, Worker, supervise
from server.reload import ModelReloader

log = logging.getLogger("server.main")
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


class _HttpServer(uvicorn.Server):
    """uvicorn's server, telling the service to turn unready the moment a stop signal arrives."""

    def __init__(self, config: uvicorn.Config, on_exit: Callable[[], None]):
        super().__init__(config)
        self._on_exit = on_exit

    def handle_exit(self, sig: int, frame) -> None:
        self._on_exit()
        super().handle_exit(sig, frame)


def _http_protocol(settings: Settings) -> dict:
    """uvicorn options for the HTTP/1.1 protocol, with limits on the request head (server.http.protocol)."""
    try:
        import httptools  # noqa: F401  (what uvicorn[standard] uses)
    except ImportError:  # the pure-Python parser has a size limit of its own (and no head timeout)
        return {"http": "h11", "h11_max_incomplete_event_size": settings.http_max_header_bytes}
    from server.http.protocol import guarded_protocol

    return {
        "http": guarded_protocol(
            settings.http_max_header_bytes, settings.http_header_timeout_s, settings.http_body_timeout_s
        )
    }


async def serve(settings: Settings, *, tls=None, tokens: TokenSet | None = None, worker: Worker | None = None) -> None:
    """Run every server on this loop until a stop signal, then shut them all down together.

    ``worker``: this is one of several server processes (``server.processes``): HTTP on the socket
    they share, gRPC on their shared port, metrics published for the others.
    """
    tls = tls_files.load(settings) if tls is None else tls
    tokens = TokenSet.from_settings(settings) if tokens is None else tokens
    tracer = tracing.setup(settings)
    service = Forecaster(settings)
    reloader = ModelReloader(service)
    loop = asyncio.get_running_loop()
    stopping = asyncio.Event()

    def turn_unready() -> None:
        if not stopping.is_set():
            service.begin_shutdown()
            stopping.set()
            log.info("stopping: unready, finishing in-flight work (up to %g s)", settings.shutdown_grace_s)

    def on_exit() -> None:
        # Runs in the signal handler, between any two bytecodes of the loop's thread; the flag flips
        # on the loop's next turn, so a request being handled right now is not refused halfway.
        loop.call_soon_threadsafe(turn_unready)

    if tokens.enabled:
        log.info("authentication on: bearer tokens required except on %s and gRPC %s",
                 settings.auth_open_paths or "no path", settings.auth_open_grpc or "no service")
    http = _HttpServer(
        uvicorn.Config(
            create_app(service, tokens=tokens, tracer=tracer, reloader=reloader),
            host=settings.http_host,
            port=settings.http_port,
            log_level=settings.log_level.lower(),
            access_log=False,  # server.http.middleware writes the request lines
            timeout_graceful_shutdown=settings.shutdown_grace_s,
            limit_concurrency=settings.http_max_concurrency,
            **_http_protocol(settings),
            lifespan="off",
            log_config=None,
            **(tls.uvicorn_options() if tls is not None else {}),
        ),
        on_exit=on_exit,
    )
    # Other servers register a coroutine function here that stops them gracefully; they all run,
    # concurrently with HTTP's own graceful shutdown, once a stop signal arrives.
    stoppers: list[Callable[[], Awaitable[None]]] = []

    warm_before_serving = worker is not None and worker.join_when_ready
    if warm_before_serving:
        stopped_early: list[int] = []  # a stop signal while warming: end without ever serving
        handlers = {sig: signal.signal(sig, lambda sig, _: stopped_early.append(sig)) for sig in STOP_SIGNALS}
        try:
            await service.start()
        finally:
            for sig, handler in handlers.items():
                signal.signal(sig, handler)
        if stopped_early:
            await service.close(timeout=settings.shutdown_grace_s)
            log.info("stopped before serving")
            return

    # --- gRPC: same loop, same service (server/grpc_api) ----------------------------------------------
    grpc_server = await start_grpc_server(
        service, settings, tokens=tokens, tracer=tracer, tls=tls, reuse_port=worker is not None
    )
    stoppers.append(lambda: grpc_server.stop(settings.shutdown_grace_s))
    # -------------------------------------------------------------------------------------------------

    async def stop_others() -> None:
        await stopping.wait()
        await asyncio.gather(*(stop() for stop in stoppers))

    async def load_then_watch() -> None:
        if not warm_before_serving:
            await service.start()
        if settings.model_control == "poll":
            await reloader.poll_forever(settings.model_poll_s)

    async def share_metrics() -> None:
        """One of several processes: publish metrics; stop if the supervisor is gone."""
        while True:
            worker.publish(service.metrics.own_exposition())
            if not worker.supervisor_alive():
                log.error("the supervisor (pid %d) is gone: stopping", worker.supervisor_pid)
                http.handle_exit(signal.SIGTERM, None)
                return
            await asyncio.sleep(PUBLISH_S)

    others = asyncio.create_task(stop_others(), name="stop-servers")
    loading = asyncio.create_task(load_then_watch(), name="load-models")
    sharing = None
    if worker is not None:
        service.metrics.combine = worker.merged
        sharing = asyncio.create_task(share_metrics(), name="share-metrics")
    try:
        await http.serve(sockets=None if worker is None else [worker.http_socket()])
    finally:
        if sharing is not None:
            sharing.cancel()
        service.begin_shutdown()
        stopping.set()
        await others
        if not loading.done():
            loading.cancel()
        drained = await service.close(timeout=settings.shutdown_grace_s)
        if tracer is not None:
            tracer.shutdown()
        log.info("stopped%s", "" if drained else " (some inference work did not finish in time)")


def tune_garbage_collector(threshold: int) -> None:
    """Python's cyclic collector, set for a process whose requests make many short-lived containers.

    A forecast's parsed JSON is a few hundred lists that die with its request. At Python's default
    threshold (700 net new containers) sixteen requests in flight start a collection every few
    requests, and a full one (every object of the process: ~60 ms of a stopped event loop here)
    every few hundred; none of them finds garbage, since nothing on the request path forms a
    reference cycle. At 10,000 none runs under load (``benchmarks/latency_notes.md``)."""
    gc.set_threshold(threshold, *gc.get_threshold()[1:])


def main(argv: Sequence[str] | None = None) -> int:
    """The ``interact-server`` console script."""
    settings = Settings.from_args(argv)
    worker = Worker.from_env()
    setup_logging(settings.log_level, settings.log_format, None if worker is None else worker.index)
    # uvicorn re-raises the stop signal after its graceful shutdown; these handlers take it so that
    # the rest of the shutdown runs and the process exits 0.
    for sig in STOP_SIGNALS:
        signal.signal(sig, lambda *_: None)
    try:
        tls = tls_files.load(settings)
        tokens = TokenSet.from_settings(settings)
    except ValueError as error:  # a file a setting names cannot be used
        log.error("cannot start: %s", error)
        return 2
    if worker is None and settings.process_count > 1:
        return supervise(settings, argv)
    tune_garbage_collector(settings.gc_threshold)
    try:
        import uvloop  # optional: a faster event loop
    except ImportError:
        asyncio.run(serve(settings, tls=tls, tokens=tokens, worker=worker))
    else:
        with asyncio.Runner(loop_factory=uvloop.new_event_loop) as runner:
            runner.run(serve(settings, tls=tls, tokens=tokens, worker=worker))
    return 0
