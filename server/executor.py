"""The inference executor: one bounded queue in front of ONNX Runtime, shared by HTTP and gRPC.

Why it looks like this:
- ORT releases the GIL while it computes, so a few worker threads run sessions while the asyncio
  event loop keeps parsing and answering other requests. A request costs one hop into a worker and
  one hop back (``asyncio.wrap_future``); nothing else sits between the caller and ``session.run``.
- The queue is bounded: past ``workers + max_queue`` requests in flight a new one is refused at once
  with ``Overloaded`` (HTTP 503 + Retry-After, gRPC RESOURCE_EXHAUSTED) instead of waiting without
  limit while its forecast goes stale.
- Deadlines are absolute ``time.monotonic()`` values. A job whose deadline has passed when a worker
  picks it up is not computed (``DeadlineExceeded``); an async caller also stops waiting at its
  deadline, so a late answer is never delivered.
- A job carries batch-first arrays for one model version. Workers take jobs through ``_take``, the
  one place where micro-batching (joining compatible queued jobs into one ORT call) would go.

Use from asyncio (HTTP, grpc.aio)::

    result = await executor.run(model_version, feeds, deadline=time.monotonic() + 0.05)

from a thread (a synchronous gRPC servicer)::

    result = executor.run_blocking(model_version, feeds, deadline=...)

``model_version`` is anything with ``run(feeds) -> dict[str, ndarray]`` and ``name``/``version``
attributes (``server.model_store.ModelVersion``); ``feeds`` maps input names to arrays.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import logging
import queue
import threading
import time
from dataclasses import dataclass
from typing import Mapping, Protocol

import numpy as np

from server.errors import DeadlineExceeded, NotReady, Overloaded

log = logging.getLogger("server.executor")


class Runnable(Protocol):
    """What the executor runs: a model version (see ``ModelVersion.run``)."""

    name: str
    version: int

    def run(self, feeds: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]: ...


@dataclass(frozen=True)
class ExecutionResult:
    """Outputs of one job, and where its time went (seconds)."""

    outputs: dict[str, np.ndarray]
    queue_s: float  # submitted -> a worker started it
    compute_s: float  # the ORT call
    batch_size: int = 1  # jobs that shared the ORT call


class _Job:
    __slots__ = ("model", "feeds", "deadline", "submitted", "future")

    def __init__(self, model: Runnable, feeds: Mapping[str, np.ndarray], deadline: float | None):
        self.model = model
        self.feeds = feeds
        self.deadline = deadline
        self.submitted = time.monotonic()
        self.future: concurrent.futures.Future = concurrent.futures.Future()


class Executor:
    """Bounded, deadline-aware execution of model runs on a few worker threads."""

    def __init__(self, *, workers: int = 1, max_queue: int = 32, retry_after_s: float = 0.05, name: str = "infer"):
        if workers < 1 or max_queue < 0:
            raise ValueError("workers must be >= 1 and max_queue >= 0")
        self.workers = workers
        self.max_queue = max_queue
        self.retry_after_s = retry_after_s
        self._name = name
        self._jobs: queue.SimpleQueue[_Job | None] = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._queued = 0  # submitted, not yet picked up by a worker
        self._running = 0  # picked up, not yet finished
        self._closed = False
        self._threads: list[threading.Thread] = []
        self._idle = threading.Condition(self._lock)

    # --- lifecycle ------------------------------------------------------------------------------------

    def start(self) -> "Executor":
        """Start the worker threads (idempotent)."""
        with self._lock:
            if self._threads:
                return self
            for i in range(self.workers):
                thread = threading.Thread(target=self._work, name=f"{self._name}-{i}", daemon=True)
                thread.start()
                self._threads.append(thread)
        return self

    def close(self, timeout: float | None = None) -> bool:
        """Refuse new jobs, finish the queued and running ones, stop the workers.

        Returns True if everything finished within ``timeout`` seconds.
        """
        with self._lock:
            self._closed = True
            threads = list(self._threads)
        for _ in threads:
            self._jobs.put(None)
        end = None if timeout is None else time.monotonic() + timeout
        for thread in threads:
            thread.join(None if end is None else max(0.0, end - time.monotonic()))
        return not any(thread.is_alive() for thread in threads)

    def drain(self, timeout: float | None = None) -> bool:
        """Wait until nothing is queued or running (new jobs are still taken). True if it got there."""
        end = None if timeout is None else time.monotonic() + timeout
        with self._idle:
            while self._queued or self._running:
                remaining = None if end is None else end - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return False
                self._idle.wait(remaining)
        return True

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def queue_depth(self) -> int:
        """Jobs waiting for a worker."""
        return self._queued

    @property
    def in_flight(self) -> int:
        """Jobs waiting or running."""
        return self._queued + self._running

    # --- submitting -----------------------------------------------------------------------------------

    def submit(
        self, model: Runnable, feeds: Mapping[str, np.ndarray], *, deadline: float | None = None
    ) -> concurrent.futures.Future:
        """Queue one job; its future resolves to an ExecutionResult.

        Raises at once, without queueing: ``Overloaded`` when ``workers + max_queue`` jobs are in
        flight, ``NotReady`` after ``close()``, ``DeadlineExceeded`` if ``deadline`` already passed.
        """
        if deadline is not None and time.monotonic() >= deadline:
            raise DeadlineExceeded("deadline passed before the request was queued")
        job = _Job(model, feeds, deadline)
        with self._lock:
            if self._closed:
                raise NotReady("server is shutting down")
            if self._queued + self._running >= self.workers + self.max_queue:
                raise Overloaded(self.retry_after_s)
            self._queued += 1
        self._jobs.put(job)
        return job.future

    async def run(
        self, model: Runnable, feeds: Mapping[str, np.ndarray], *, deadline: float | None = None
    ) -> ExecutionResult:
        """Run one job without blocking the event loop. Cancelling the caller drops a queued job."""
        future = asyncio.wrap_future(self.submit(model, feeds, deadline=deadline))
        if deadline is None:
            return await future
        try:
            return await asyncio.wait_for(future, max(0.0, deadline - time.monotonic()))
        except DeadlineExceeded:
            raise
        except asyncio.TimeoutError:  # wait_for cancelled the job (dropped if it had not started)
            raise DeadlineExceeded("deadline passed before the forecast was ready") from None

    def run_blocking(
        self,
        model: Runnable,
        feeds: Mapping[str, np.ndarray],
        *,
        deadline: float | None = None,
    ) -> ExecutionResult:
        """Run one job from a plain thread (never from the event loop: it blocks)."""
        future = self.submit(model, feeds, deadline=deadline)
        timeout = None if deadline is None else max(0.0, deadline - time.monotonic())
        try:
            return future.result(timeout)
        except concurrent.futures.TimeoutError:
            future.cancel()
            raise DeadlineExceeded("deadline passed before the forecast was ready") from None

    # --- the workers ----------------------------------------------------------------------------------

    def _take(self) -> list[_Job] | None:
        """The next jobs to run together (one today; the hook for micro-batching). None: stop."""
        job = self._jobs.get()
        with self._lock:
            if job is None:
                return None
            self._queued -= 1
            self._running += 1
        return [job]

    def _work(self) -> None:
        while True:
            jobs = self._take()
            if jobs is None:
                return
            try:
                for job in jobs:
                    self._execute(job)
            finally:
                with self._idle:
                    self._running -= len(jobs)
                    if not self._queued and not self._running:
                        self._idle.notify_all()

    def _execute(self, job: _Job) -> None:
        if not job.future.set_running_or_notify_cancel():
            return  # the caller gave up while it was queued
        started = time.monotonic()
        if job.deadline is not None and started >= job.deadline:
            job.future.set_exception(DeadlineExceeded("deadline passed while the request was queued"))
            return
        try:
            outputs = job.model.run(job.feeds)
        except BaseException as error:  # surfaced to the caller, never kills the worker
            log.exception("inference failed on %s version %s", job.model.name, job.model.version)
            job.future.set_exception(error)
            return
        finished = time.monotonic()
        job.future.set_result(ExecutionResult(outputs, queue_s=started - job.submitted, compute_s=finished - started))
