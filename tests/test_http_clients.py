"""An ordinary HTTP client pays no more with this service than with a server that does nothing.

httpx costs far more per call than a raw-socket loop; that cost is the client's own as long as it is
the same against the transport floor (uvicorn answering prebuilt bytes), measured call by call in
the same run. A service-side stall that only some clients trigger (headers and body in separate
reads, Nagle against delayed ACKs, a wake-up missed between reads) shows as a penalty far above
the floor's.
"""

from benchmarks import paired_clients, servers


def test_httpx_costs_the_service_what_it_costs_the_floor(server):
    with servers.start_floor() as floor:
        figures = paired_clients.measure({"service": f"127.0.0.1:{server.port}", "floor": floor.http}, calls=300)
    ours, floors = figures["service"]["penalty_ms"], figures["floor"]["penalty_ms"]
    assert ours <= 1.5 * max(floors, 0.2) + 0.3, figures
