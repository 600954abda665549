"""A request alone in the server computes on the event loop's thread, with no hand-off to a worker
(its ``timing_ms.queue`` is 0) once the server has seen how long such a request takes; with a
stream open, or ``INTERACT_INLINE_WHEN_ALONE=0``, it goes
through the queue. That concurrent requests are not served one by one on the loop is
``tests/test_batching.py``'s business (and the benchmark's: ``benchmarks/latency.py``)."""

from __future__ import annotations

import asyncio

import grpc
import httpx

from benchmarks import payloads
from forecast_proto.interact.v1 import forecast_pb2 as pb
from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc
from tests.conftest import metric, run_server, wait_until

BODY = payloads.forecast_document(k=4)


def queue_ms(client: httpx.Client, calls: int = 5) -> list[float]:
    """``timing_ms.queue`` of ``calls`` requests in a row (after one that tells the server how long
    such a request takes: until then, requests of that size go to a worker)."""
    assert client.post("/v1/forecast", json=BODY).status_code == 200
    answers = [client.post("/v1/forecast", json=BODY) for _ in range(calls)]
    assert all(a.status_code == 200 for a in answers)
    return [a.json()["timing_ms"]["queue"] for a in answers]


def computes_inline(client: httpx.Client, tries: int = 50) -> bool:
    """Whether a request answers with no time in the queue within ``tries`` requests in a row.

    A request computes on the loop only when the last lone run of its shape was short, so on a busy
    machine a run may go to a worker now and then; the server's state is polled, not assumed."""
    for _ in range(tries):
        answer = client.post("/v1/forecast", json=BODY)
        assert answer.status_code == 200
        if answer.json()["timing_ms"]["queue"] == 0.0:
            return True
    return False


def wait_for_open_streams(server, count: int) -> None:
    wait_until(lambda: metric(server, "interact_grpc_open_streams") == count, what=f"never {count} open streams")


def test_a_lone_request_skips_the_worker_and_an_open_stream_ends_that():
    with run_server() as server, httpx.Client(base_url=server.url, timeout=30) as client:
        assert computes_inline(client)

        async def while_a_stream_is_open() -> list[float]:
            async with grpc.aio.insecure_channel(f"127.0.0.1:{server.grpc_port}") as channel:
                hold = asyncio.Event()

                async def nothing_yet():
                    await hold.wait()
                    yield pb.StreamRequest()

                call = pb_grpc.ForecastServiceStub(channel).StreamForecast(nothing_yet())
                try:
                    await asyncio.to_thread(wait_for_open_streams, server, 1)
                    return await asyncio.to_thread(queue_ms, client)
                finally:
                    call.cancel()

        assert all(q > 0 for q in asyncio.run(while_a_stream_is_open()))
        wait_for_open_streams(server, 0)
        assert computes_inline(client)


def test_the_setting_off_sends_every_request_through_the_queue():
    with run_server(env={"INTERACT_INLINE_WHEN_ALONE": "0"}) as server:
        with httpx.Client(base_url=server.url, timeout=30) as client:
            assert all(q > 0 for q in queue_ms(client))
