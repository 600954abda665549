"""Entry point: build the runtime once, serve it over HTTP (and gRPC), shut down gracefully.

One process, one event loop, one ``ForecastService`` (model store, executor, metrics) shared by
every protocol. On SIGTERM or SIGINT the service turns unready at once, the servers stop accepting,
in-flight requests finish (up to ``shutdown_grace_s``), queued work drains, and the process exits 0.
"""

from __future__ import annotations

import asyncio
import logging
import signal
from typing import Awaitable, Callable, Sequence

import uvicorn

from server.config import Settings
from server.forecast import ForecastService
from server.grpc_api import start_grpc_server
from server.http import create_app

log = logging.getLogger("server.main")


class _HttpServer(uvicorn.Server):
    """uvicorn's server, telling the service to turn unready the moment a stop signal arrives."""

    def __init__(self, config: uvicorn.Config, on_exit: Callable[[], None]):
        super().__init__(config)
        self._on_exit = on_exit

    def handle_exit(self, sig: int, frame) -> None:
        self._on_exit()
        super().handle_exit(sig, frame)


def _setup_logging(level: str) -> None:
    logging.basicConfig(level=level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")


async def serve(settings: Settings) -> None:
    """Run every server on this loop until a stop signal, then shut them all down together."""
    service = ForecastService(settings)
    loop = asyncio.get_running_loop()
    stopping = asyncio.Event()

    def on_exit() -> None:  # runs in the signal handler: flag only, the loop does the rest
        service.begin_shutdown()
        loop.call_soon_threadsafe(stopping.set)

    http = _HttpServer(
        uvicorn.Config(
            create_app(service),
            host=settings.http_host,
            port=settings.http_port,
            log_level=settings.log_level.lower(),
            access_log=settings.access_log,
            timeout_graceful_shutdown=settings.shutdown_grace_s,
            lifespan="off",
            log_config=None,
        ),
        on_exit=on_exit,
    )
    # Other servers register a coroutine function here that stops them gracefully; they all run,
    # concurrently with HTTP's own graceful shutdown, once a stop signal arrives.
    stoppers: list[Callable[[], Awaitable[None]]] = []

    # --- gRPC: same loop, same service (server/grpc_api) ----------------------------------------------
    grpc_server = await start_grpc_server(service, settings)  # binds settings.grpc_host:grpc_port
    stoppers.append(lambda: grpc_server.stop(settings.shutdown_grace_s))
    # -------------------------------------------------------------------------------------------------

    async def stop_others() -> None:
        await stopping.wait()
        await asyncio.gather(*(stop() for stop in stoppers))

    others = asyncio.create_task(stop_others(), name="stop-servers")
    loading = asyncio.create_task(service.start(), name="load-models")
    try:
        await http.serve()
    finally:
        service.begin_shutdown()
        stopping.set()
        await others
        if not loading.done():
            loading.cancel()
        drained = await service.close(timeout=settings.shutdown_grace_s)
        log.info("stopped%s", "" if drained else " (some inference work did not finish in time)")


def main(argv: Sequence[str] | None = None) -> int:
    """The ``interact-server`` console script."""
    settings = Settings.from_args(argv)
    _setup_logging(settings.log_level)
    # uvicorn re-raises the stop signal after its graceful shutdown; these handlers take it so that
    # the rest of the shutdown runs and the process exits 0.
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: None)
    try:
        import uvloop  # optional: a faster event loop
    except ImportError:
        asyncio.run(serve(settings))
    else:
        with asyncio.Runner(loop_factory=uvloop.new_event_loop) as runner:
            runner.run(serve(settings))
    return 0
