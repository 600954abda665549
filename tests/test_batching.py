"""Micro-batching in the executor: same answers as unbatched runs, never across models, versions or
shapes, and deadlines, cancellation and the queue bound behave as they do for a lone job."""

from __future__ import annotations

import asyncio
import threading
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest

from server.errors import DeadlineExceeded, NotReady, Overloaded
from server.executor import INLINE_MAX_S, Executor
from server.metrics import Metrics
from server.model_store import ModelStore

REPO = Path(__file__).resolve().parents[1]


class Recorder:
    """A model that records the batch of every call; ``hold`` blocks its calls until released."""

    def __init__(self, name: str = "fake", version: int = 1, hold: bool = False, bad_value: float | None = None):
        self.name, self.version = name, version
        self.release = threading.Event()
        if not hold:
            self.release.set()
        self.started = threading.Event()
        self.calls: list[list[float]] = []
        self.bad_value = bad_value

    def run(self, feeds):
        self.started.set()
        self.release.wait(5)
        x = feeds["x"]
        self.calls.append(x[:, 0].tolist())
        if self.bad_value is not None and np.any(x == self.bad_value):
            raise ValueError("bad input")
        return {"y": x * 2}


def job(value: float, width: int = 3) -> dict:
    return {"x": np.full((1, width), value, dtype=np.float32)}


@pytest.fixture
def batching():
    ex = Executor(workers=1, max_queue=16, max_batch=8).start()
    yield ex
    ex.close(timeout=5)


def hold_worker(ex: Executor) -> Recorder:
    """Keep the only worker busy on another model, so that what is submitted next queues up."""
    blocker = Recorder("blocker", hold=True)
    ex.submit(blocker, job(-1))
    assert blocker.started.wait(2)
    return blocker


def test_queued_jobs_share_one_call_and_get_their_own_rows(batching):
    blocker = hold_worker(batching)
    model = Recorder()
    futures = [batching.submit(model, job(i)) for i in range(5)]
    blocker.release.set()
    results = [f.result(2) for f in futures]
    assert model.calls == [[0, 1, 2, 3, 4]]
    for i, result in enumerate(results):
        np.testing.assert_array_equal(result.outputs["y"], np.full((1, 3), 2 * i))
        assert result.batch_size == 5


def test_batched_results_equal_unbatched_ones():
    store = ModelStore(REPO / "model_store")
    entry = next(e for e in store.discover() if e.name == "interact")
    assert store.load(entry)
    direct = ort.InferenceSession(str(entry.path / "model.onnx"), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(3)
    scenes = [
        {
            "human_history": (rng.standard_normal((1, 15, 9, 3)) * 0.2 + [1, 0, 1.2]).astype(np.float32),
            "robot_history": (rng.standard_normal((1, 15, 2, 3)) * 0.2 + [0.4, 0, 1]).astype(np.float32),
            "candidates": (rng.standard_normal((1, 8, 2, 3)) * 0.2 + [0.4, 0, 1]).astype(np.float32),
        }
        for _ in range(6)
    ]
    ex = Executor(workers=1, max_queue=16, max_batch=16).start()
    try:
        blocker = hold_worker(ex)
        futures = [ex.submit(entry, feeds) for feeds in scenes]
        blocker.release.set()
        results = [f.result(10) for f in futures]
    finally:
        ex.close(5)
    assert all(r.batch_size == len(scenes) for r in results)
    for feeds, result in zip(scenes, results):
        expected = direct.run(["human_future"], {k: feeds[k] for k in ("human_history", "robot_history", "candidates")})
        np.testing.assert_allclose(result.outputs["human_future"], expected[0], rtol=0, atol=1e-5)


def test_a_batch_never_mixes_models_versions_or_shapes(batching):
    blocker = hold_worker(batching)
    v1, v2, other = Recorder("m", 1), Recorder("m", 2), Recorder("n", 1)
    twin = Recorder("m", 1)  # same name and version, another object (a reloaded version): not mixed either
    futures = [
        batching.submit(v1, job(1)),
        batching.submit(v2, job(2)),
        batching.submit(other, job(3)),
        batching.submit(v1, job(4, width=5)),  # another shape past the batch axis
        batching.submit(v1, job(5)),
        batching.submit(twin, job(6)),
        batching.submit(v2, job(7)),
    ]
    blocker.release.set()
    for f in futures:
        f.result(2)
    assert v1.calls == [[1, 5], [4]]
    assert v2.calls == [[2, 7]]
    assert other.calls == [[3]] and twin.calls == [[6]]


def test_rows_per_call_are_bounded():
    ex = Executor(workers=1, max_queue=16, max_batch=3).start()
    try:
        blocker = hold_worker(ex)
        model = Recorder()
        futures = [ex.submit(model, job(i)) for i in range(4)]
        futures.append(ex.submit(model, {"x": np.full((2, 3), 4, dtype=np.float32)}))  # two rows
        futures.append(ex.submit(model, {"x": np.full((4, 3), 5, dtype=np.float32)}))  # over the bound alone
        blocker.release.set()
        results = [f.result(2) for f in futures]
    finally:
        ex.close(5)
    assert model.calls == [[0, 1, 2], [3, 4, 4], [5, 5, 5, 5]]
    assert results[4].outputs["y"].shape == (2, 3) and results[5].outputs["y"].shape == (4, 3)


def test_expired_deadline_inside_a_batch_is_not_computed(batching):
    blocker = hold_worker(batching)
    model = Recorder()
    early = batching.submit(model, job(1))
    late = batching.submit(model, job(2), deadline=time.monotonic() + 0.02)
    after = batching.submit(model, job(3))
    time.sleep(0.05)
    blocker.release.set()
    assert early.result(2).outputs["y"][0, 0] == 2 and after.result(2).outputs["y"][0, 0] == 6
    with pytest.raises(DeadlineExceeded):
        late.result(2)
    assert model.calls == [[1, 3]]


def test_cancelled_job_inside_a_batch_is_dropped(batching):
    blocker = hold_worker(batching)
    model = Recorder()
    futures = [batching.submit(model, job(i)) for i in range(3)]
    assert futures[1].cancel()
    blocker.release.set()
    assert futures[0].result(2).batch_size == 2 and futures[2].result(2).outputs["y"][0, 0] == 4
    assert model.calls == [[0, 2]]
    assert batching.drain(2) and batching.in_flight == 0


def test_a_failing_batch_fails_only_the_bad_job(batching):
    blocker = hold_worker(batching)
    model = Recorder(bad_value=2)
    futures = [batching.submit(model, job(i)) for i in range(4)]
    blocker.release.set()
    with pytest.raises(ValueError, match="bad input"):
        futures[2].result(2)
    assert [futures[i].result(2).outputs["y"][0, 0] for i in (0, 1, 3)] == [0, 2, 6]
    assert model.calls[0] == [0, 1, 2, 3]  # the batch, then each job alone
    assert model.calls[1:] == [[0], [1], [2], [3]]


def test_overload_is_still_refused_at_once():
    ex = Executor(workers=1, max_queue=2, max_batch=8, batch_delay_s=0.5).start()
    try:
        blocker = hold_worker(ex)
        model = Recorder()
        queued = [ex.submit(model, job(i)) for i in range(2)]
        with pytest.raises(Overloaded):
            ex.submit(model, job(9))
        assert blocker.calls == [] and not blocker.release.is_set()  # refused while the worker was still held
        blocker.release.set()
        assert [f.result(2).outputs["y"][0, 0] for f in queued] == [0, 2]
        assert 9 not in sum(model.calls, [])
    finally:
        ex.close(5)


def test_batch_delay_gathers_jobs_that_arrive_soon_after():
    # a window far longer than the gap between the two submits; the batch leaves once it is full
    ex = Executor(workers=1, max_queue=8, max_batch=2, batch_delay_s=30.0).start()
    try:
        model = Recorder()
        first = ex.submit(model, job(0))
        second = ex.submit(model, job(1))
        assert first.result(2).batch_size == 2 and second.result(2).batch_size == 2
        assert model.calls == [[0, 1]]
    finally:
        ex.close(5)


def test_no_delay_means_a_lone_job_is_not_held_back(batching):
    model = Recorder()
    result = batching.submit(model, job(0)).result(10)  # no window: nothing waits for a second job
    assert result.batch_size == 1 and model.calls == [[0]]
    assert batching.queue_depth == 0


def test_every_call_is_reported_to_the_batch_metric():
    metrics = Metrics()
    ex = Executor(workers=1, max_queue=8, max_batch=8, on_batch=metrics.observe_batch).start()
    try:
        blocker = hold_worker(ex)
        model = Recorder("m", 3)
        futures = [ex.submit(model, job(i)) for i in range(3)]
        blocker.release.set()
        for f in futures:
            f.result(2)
    finally:
        ex.close(5)
    text = metrics.exposition().decode()
    assert 'interact_batch_size_count{model="m",version="3"} 1.0' in text
    assert 'interact_batch_size_sum{model="m",version="3"} 3.0' in text
    assert 'interact_batch_size_count{model="blocker",version="1"} 1.0' in text


def test_close_finishes_queued_batches():
    ex = Executor(workers=1, max_queue=8, max_batch=4).start()
    blocker = hold_worker(ex)
    model = Recorder()
    futures = [ex.submit(model, job(i)) for i in range(6)]
    threading.Timer(0.05, blocker.release.set).start()
    assert ex.close(timeout=5)
    assert [f.result(0).outputs["y"][0, 0] for f in futures] == [0, 2, 4, 6, 8, 10]
    assert model.calls == [[0, 1, 2, 3], [4, 5]]


class ThreadRecorder(Recorder):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.threads: list[int] = []

    def run(self, feeds):
        self.threads.append(threading.get_ident())
        return super().run(feeds)


def call_from_a_loop(ex: Executor, model, alone) -> tuple[int, object]:
    """(the caller's thread, the result) of one ``Executor.run`` awaited on a fresh event loop."""

    async def call():
        return threading.get_ident(), await ex.run(model, job(1), alone=alone)

    return asyncio.run(call())


def test_a_caller_alone_runs_on_its_own_thread_and_not_when_something_is_in_flight():
    ex = Executor(workers=1, max_queue=4, max_batch=4).start()
    try:
        model = ThreadRecorder()
        # How long such a job takes is not known yet: a worker runs it.
        caller, first = call_from_a_loop(ex, model, alone=lambda: True)
        assert len(model.threads) == 1 and model.threads[0] != caller and first.queue_s > 0
        caller, result = call_from_a_loop(ex, model, alone=lambda: True)
        assert model.threads[1] == caller and result.outputs["y"][0, 0] == 2 and result.queue_s == 0.0
        assert ex.in_flight == 0

        blocker = hold_worker(ex)  # now something is running: the next caller goes to the queue

        async def behind_a_busy_worker():
            task = asyncio.ensure_future(ex.run(model, job(2), alone=lambda: True))
            await asyncio.sleep(0.05)
            assert ex.queue_depth == 1
            blocker.release.set()
            return await task

        assert asyncio.run(behind_a_busy_worker()).outputs["y"][0, 0] == 4
        assert model.threads[2] != caller
    finally:
        ex.close(5)


class Slow(ThreadRecorder):
    def run(self, feeds):
        time.sleep(2.5 * INLINE_MAX_S)
        return super().run(feeds)


def test_a_caller_alone_with_a_slow_model_still_goes_to_a_worker():
    """Longer than INLINE_MAX_S on the loop would stall every other request: never inline."""
    ex = Executor(workers=1, max_queue=4).start()
    try:
        model = Slow()
        callers = [call_from_a_loop(ex, model, alone=lambda: True)[0] for _ in range(3)]
        assert not set(callers) & set(model.threads)
    finally:
        ex.close(5)


def test_a_job_is_answered_once_its_worker_counts_itself_done():
    """A caller that sends its next request as soon as it has an answer finds the executor idle (so
    a lone request may compute on its own thread), not the worker that answered still running."""
    ex = Executor(workers=1, max_queue=4).start()
    try:
        seen = []
        model = Recorder(hold=True)
        future = ex.submit(model, job(1))
        future.add_done_callback(lambda _: seen.append(ex.in_flight))  # runs as the answer is given
        model.release.set()
        future.result(2)
        assert seen == [0]
    finally:
        ex.close(5)


def test_a_caller_that_is_not_alone_goes_to_a_worker():
    ex = Executor(workers=1, max_queue=4).start()
    try:
        model = ThreadRecorder()
        caller, result = call_from_a_loop(ex, model, alone=lambda: False)
        assert model.threads[0] != caller and result.queue_s > 0

        held = Recorder(hold=True)

        async def handed_over_at_once():  # no turns of the loop first: those are for a caller alone
            task = asyncio.ensure_future(ex.run(held, job(2), alone=lambda: False))
            await asyncio.sleep(0)  # the caller's first step
            in_flight = ex.in_flight
            held.release.set()
            await task
            return in_flight

        assert asyncio.run(handed_over_at_once()) == 1
    finally:
        ex.close(5)


def test_callers_that_arrive_together_go_to_the_workers_not_one_by_one_on_the_loop():
    """The first caller is alone when it starts; the next ones show up while it lets the loop turn,
    so they go to the worker instead of each computing on the loop's thread, one after the other
    (the first may still find itself alone again, if the others are done by then)."""
    active = 0

    def alone() -> bool:
        return active <= 1

    ex = Executor(workers=1, max_queue=16, max_batch=8).start()
    try:
        model = ThreadRecorder()

        async def request(value: float):
            nonlocal active
            active += 1
            try:
                return await ex.run(model, job(value), alone=alone)
            finally:
                active -= 1

        async def together():
            caller = threading.get_ident()
            await request(0)  # a first job of this size, so that a lone caller would compute it itself
            model.threads.clear()
            results = await asyncio.gather(*(request(v) for v in range(6)))
            return caller, results

        caller, results = asyncio.run(together())
        assert [r.outputs["y"][0, 0] for r in results] == [0, 2, 4, 6, 8, 10]
        assert model.threads.count(caller) <= 1
    finally:
        ex.close(5)


def test_a_caller_alone_still_honours_deadlines_and_shutdown():
    ex = Executor(workers=1, max_queue=4).start()
    model = Recorder()
    with pytest.raises(DeadlineExceeded):
        asyncio.run(ex.run(model, job(1), deadline=time.monotonic() - 0.001, alone=lambda: True))
    assert model.calls == [] and ex.in_flight == 0
    ex.close(5)
    with pytest.raises(NotReady):
        asyncio.run(ex.run(model, job(1), alone=lambda: True))


def test_cancelled_async_caller_drops_its_queued_job(batching):
    blocker = hold_worker(batching)
    model = Recorder()

    async def scenario():
        task = asyncio.ensure_future(batching.run(model, job(5)))
        await asyncio.sleep(0.02)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task

    asyncio.run(scenario())
    blocker.release.set()
    assert batching.drain(2)
    assert model.calls == []


def test_async_deadline_while_queued_answers_on_time_and_drops_the_job(batching):
    blocker = hold_worker(batching)
    model = Recorder()
    started = time.perf_counter()
    with pytest.raises(DeadlineExceeded):
        asyncio.run(batching.run(model, job(5), deadline=time.monotonic() + 0.05))
    assert time.perf_counter() - started < 1.0  # the held worker would take 5 s
    blocker.release.set()
    assert batching.drain(2) and model.calls == []


def test_concurrent_requests_to_a_server_get_their_own_answers():
    """Over HTTP, concurrent requests (batched or not, as they happen to queue) answer as sequential ones."""
    import concurrent.futures as cf

    import httpx

    from benchmarks import payloads
    from tests.conftest import run_server

    bodies = [payloads.forecast_document(k=4, seed=seed) for seed in range(12)]
    with run_server(env={"INTERACT_BATCH_MAX_ROWS": "16"}) as server:
        with httpx.Client(base_url=server.url, timeout=30) as client:
            sequential = [client.post("/v1/forecast", json=body).json() for body in bodies]

            def post(body):
                with httpx.Client(base_url=server.url, timeout=30) as own:
                    return own.post("/v1/forecast", json=body).json()

            for _ in range(3):
                with cf.ThreadPoolExecutor(len(bodies)) as pool:
                    together = list(pool.map(post, bodies))
                for alone, shared in zip(sequential, together):
                    assert [f["id"] for f in shared["forecasts"]] == [f["id"] for f in alone["forecasts"]]
                    for a, b in zip(alone["forecasts"], shared["forecasts"]):
                        np.testing.assert_allclose(b["human_future"], a["human_future"], rtol=0, atol=1e-5)
                        assert b["min_clearance_m"] == pytest.approx(a["min_clearance_m"], abs=1e-5)
                    assert shared["ranking"] == alone["ranking"]
            metrics = client.get("/metrics").text
    assert 'interact_batch_size_count{model="interact",version="1"}' in metrics
