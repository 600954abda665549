"""The executor: bounded queue, deadlines, cancellation, worker safety, and ORT results unchanged."""

from __future__ import annotations

import asyncio
import threading
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest

from server.errors import DeadlineExceeded, NotReady, Overloaded
from server.executor import Executor
from server.model_store import ModelStore

REPO = Path(__file__).resolve().parents[1]


class FakeModel:
    """Stands in for a ModelVersion: blocks until released, records what it computed."""

    name = "fake"
    version = 1

    def __init__(self, hold: bool = False, fail: bool = False):
        self.release = threading.Event()
        if not hold:
            self.release.set()
        self.started = threading.Event()
        self.calls: list[int] = []
        self.fail = fail

    def run(self, feeds):
        self.started.set()
        self.release.wait(5)
        if self.fail:
            raise RuntimeError("boom")
        self.calls.append(int(feeds["x"][0]))
        return {"y": feeds["x"] * 2}


def feeds(i: int) -> dict:
    return {"x": np.array([i])}


@pytest.fixture
def executor():
    ex = Executor(workers=1, max_queue=2).start()
    yield ex
    ex.close(timeout=5)


def test_runs_and_reports_timing(executor):
    result = executor.run_blocking(FakeModel(), feeds(3))
    assert result.outputs["y"].tolist() == [6]
    assert result.queue_s >= 0 and result.compute_s >= 0 and result.batch_size == 1


def test_refuses_past_the_bound_at_once(executor):
    model = FakeModel(hold=True)
    futures = [executor.submit(model, feeds(0))]
    assert model.started.wait(2)
    futures += [executor.submit(model, feeds(i)) for i in (1, 2)]  # the two queue slots
    assert executor.queue_depth == 2 and executor.in_flight == 3
    started = time.perf_counter()
    with pytest.raises(Overloaded) as refused:
        executor.submit(model, feeds(9))
    assert time.perf_counter() - started < 0.05  # no waiting: the held job takes 5 s
    assert refused.value.retry_after_s > 0
    model.release.set()
    assert [f.result(2).outputs["y"][0] for f in futures] == [0, 2, 4]
    assert 9 not in model.calls
    assert executor.drain(2) and executor.in_flight == 0


def test_expired_deadline_is_not_computed(executor):
    model = FakeModel(hold=True)
    first = executor.submit(model, feeds(0))
    assert model.started.wait(2)
    late = executor.submit(model, feeds(1), deadline=time.monotonic() + 0.02)
    time.sleep(0.05)
    model.release.set()
    first.result(2)
    with pytest.raises(DeadlineExceeded):
        late.result(2)
    assert model.calls == [0]


def test_deadline_already_passed_is_refused(executor):
    with pytest.raises(DeadlineExceeded):
        executor.submit(FakeModel(), feeds(0), deadline=time.monotonic() - 1)


def test_async_run_does_not_block_the_loop_and_honours_deadline(executor):
    model = FakeModel(hold=True)

    async def scenario():
        ticks = 0

        async def ticker():
            nonlocal ticks
            while True:
                ticks += 1
                await asyncio.sleep(0.001)

        tick_task = asyncio.create_task(ticker())
        with pytest.raises(DeadlineExceeded):
            await executor.run(model, feeds(0), deadline=time.monotonic() + 0.05)
        tick_task.cancel()
        return ticks

    ticks = asyncio.run(scenario())
    assert ticks >= 3  # the loop kept running while the model was busy
    model.release.set()


def test_cancelled_queued_job_is_dropped(executor):
    model = FakeModel(hold=True)
    first = executor.submit(model, feeds(0))
    assert model.started.wait(2)
    queued = executor.submit(model, feeds(1))
    assert queued.cancel()
    model.release.set()
    first.result(2)
    assert executor.drain(2)
    assert model.calls == [0]


def test_model_error_reaches_caller_and_worker_survives(executor):
    with pytest.raises(RuntimeError, match="boom"):
        executor.run_blocking(FakeModel(fail=True), feeds(0))
    assert executor.run_blocking(FakeModel(), feeds(5)).outputs["y"][0] == 10


def test_close_finishes_queued_work_then_refuses():
    ex = Executor(workers=1, max_queue=4).start()
    model = FakeModel(hold=True)
    futures = [ex.submit(model, feeds(i)) for i in range(3)]
    threading.Timer(0.05, model.release.set).start()
    assert ex.close(timeout=5)
    assert [f.result(0).outputs["y"][0] for f in futures] == [0, 2, 4]
    with pytest.raises(NotReady):
        ex.submit(model, feeds(0))


def test_real_session_results_equal_a_direct_run():
    store = ModelStore(REPO / "model_store")
    entry = next(e for e in store.discover() if e.name == "interact")
    assert store.load(entry)
    rng = np.random.default_rng(1)
    inputs = {
        "human_history": rng.standard_normal((1, 15, 9, 3)).astype(np.float32),
        "robot_history": rng.standard_normal((1, 15, 2, 3)).astype(np.float32),
        "candidates": rng.standard_normal((1, 8, 2, 3)).astype(np.float32),
    }
    direct = ort.InferenceSession(str(entry.path / "model.onnx")).run(None, inputs)[0]
    ex = Executor(workers=2, max_queue=8).start()
    try:
        results = [ex.submit(entry, inputs) for _ in range(4)]
        for future in results:
            np.testing.assert_allclose(future.result(10).outputs["human_future"], direct, atol=1e-6)
    finally:
        ex.close(5)
