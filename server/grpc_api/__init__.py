"""The gRPC side: `interact.v1.ForecastService`, KServe v2 `inference.GRPCInferenceService`, health
and reflection, served by `start_grpc_server(service, settings)` on the runtime's event loop.

The contract is `proto/`; the stubs are the `forecast_proto` package (clients/python/forecast_proto,
shipped by both distributions), made only by `make proto`. Our `inference` stubs and tritonclient's
define the same protobuf symbols, so the two cannot be imported into one process: the server never
imports tritonclient, and this package imports the servers lazily.
"""

__all__ = ["GrpcServer", "start_grpc_server"]


def __getattr__(name: str):
    if name in __all__:
        from server.grpc_api import server

        return getattr(server, name)
    raise AttributeError(name)
