"""The inference executor: one bounded queue in front of ONNX Runtime, shared by HTTP and gRPC.

Why it looks like this:
- ORT releases the GIL while it computes, so a few worker threads run sessions while the asyncio
  event loop keeps parsing and answering other requests. A request costs one hop into a worker and
  one hop back (``loop.call_soon_threadsafe``); nothing else sits between the caller and
  ``session.run``. A request alone in the server (``alone``: no other request or stream in progress,
  nothing queued or running), whose kind of job last ran in at most ``INLINE_MAX_S``, skips both
  hops and computes on the event loop's thread: a planner calling one forecast at a time gets its
  answer sooner. It first lets the loop turn a few times, so that requests whose bytes have already
  arrived are counted; under load nobody is alone, and the loop keeps parsing while a worker computes.
- The queue is bounded: past ``workers + max_queue`` requests in flight a new one is refused at once
  with ``Overloaded`` (HTTP 503 + Retry-After, gRPC RESOURCE_EXHAUSTED) instead of waiting without
  limit while its forecast goes stale.
- Deadlines are absolute ``time.monotonic()`` values. A job whose deadline has passed when a worker
  picks it up is not computed (``DeadlineExceeded``); an async caller also stops waiting at its
  deadline, so a late answer is never delivered.
- Micro-batching, as Triton's dynamic batcher does it: a worker that takes a job also takes the
  queued jobs that can share its ORT call (the same model version object, the same shapes past the
  batch axis), up to ``max_batch`` rows, and concatenates them along the batch axis. One call for B
  requests costs much less than B calls (the graph's fixed per-call cost is most of a small call),
  so under load throughput rises and queues stay short. ``batch_delay_s`` lets a worker wait that
  long for more jobs before it starts; 0 (batch only what is already queued) adds no latency to a
  lone request. Outputs are split back per job, so a batched answer equals an unbatched one.

Use from asyncio (HTTP, grpc.aio)::

    result = await executor.run(model_version, feeds, deadline=time.monotonic() + 0.05)

from a thread (a synchronous gRPC servicer)::

    result = executor.run_blocking(model_version, feeds, deadline=...)

``model_version`` is anything with ``run(feeds) -> dict[str, ndarray]`` and ``name``/``version``
attributes (``server.model_store.ModelVersion``); ``feeds`` maps input names to batch-first arrays.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable, Mapping, Protocol, Sequence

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
    __slots__ = ("model", "feeds", "deadline", "submitted", "future", "signature", "rows", "outcome")

    def __init__(self, model: Runnable, feeds: Mapping[str, np.ndarray], deadline: float | None):
        self.model = model
        self.feeds = feeds
        self.deadline = deadline
        self.submitted = time.monotonic()
        self.future: concurrent.futures.Future = concurrent.futures.Future()
        self.signature, self.rows = _signature(feeds)
        self.outcome: ExecutionResult | BaseException | None = None  # for the future, once the worker is done

    def joins(self, other: "_Job") -> bool:
        """Whether this job can share ``other``'s ORT call: same model version object, same shapes."""
        return self.model is other.model and self.signature is not None and self.signature == other.signature


def _signature(feeds: Mapping[str, np.ndarray]) -> tuple[tuple | None, int]:
    """(input names, shapes past the batch axis and dtypes; batch rows), or (None, 1) if not batchable."""
    signature, rows = [], None
    try:
        for name, array in feeds.items():
            shape = array.shape
            if rows is None:
                rows = shape[0]
            elif shape[0] != rows:  # inputs disagree on the batch size: runs alone
                return None, 1
            signature.append((name, shape[1:], array.dtype))
    except (AttributeError, IndexError):  # not batch-first arrays: runs alone
        return None, 1
    return (tuple(signature), rows) if rows is not None else (None, 1)


def _cost_key(model: Runnable, signature: tuple | None) -> tuple:
    return (model.name, model.version, signature)


def _settle(waiter: asyncio.Future, done: concurrent.futures.Future) -> None:
    """Hand a finished job's outcome to the coroutine waiting for it (on the event loop)."""
    if waiter.done():  # the caller gave up (deadline or cancellation) first
        return
    if done.cancelled():
        waiter.cancel()
    elif done.exception() is not None:
        waiter.set_exception(done.exception())
    else:
        waiter.set_result(done.result())


def _expire(waiter: asyncio.Future) -> None:
    if not waiter.done():
        waiter.set_exception(DeadlineExceeded("deadline passed before the forecast was ready"))


# Turns of the event loop a lone request waits before computing on it: enough for bytes that have
# already arrived to be read, to start their request's task and to reach the admission count
# (``server.admission``), on asyncio's loop and on uvloop. Fewer, and concurrent clients end up being
# served one at a time (each arriving while the last one computes, each then finding itself alone).
SETTLE_TURNS = 3
# Longest model run a lone request may make on the event loop's thread, judged by the last run of a
# job of the same model version and shapes (none yet: it goes to a worker): the loop is blocked
# meanwhile, so a slow model or a very large request never stalls the rest of the server. Inside a
# server a lone K = 64 run takes 1.1-2.3 ms (the model's caches go cold between requests), so at 2 ms
# most such requests took the worker hop, and its slower run kept them there; at 4 ms they compute
# inline, 3-6% sooner (alternating A/B on one machine), and the loop is still never blocked for half
# a 120 Hz stream's period.
INLINE_MAX_S = 0.004
_COST_ENTRIES = 4096  # bound on the remembered run times (model versions x request shapes)


class Executor:
    """Bounded, deadline-aware execution of model runs on a few worker threads, micro-batched."""

    def __init__(
        self,
        *,
        workers: int = 1,
        max_queue: int = 32,
        retry_after_s: float = 0.05,
        name: str = "infer",
        max_batch: int = 1,
        batch_delay_s: float = 0.0,
        on_batch: Callable[[Runnable, int, int], None] | None = None,
    ):
        """``max_batch``: most batch rows in one ORT call (1: no batching). ``batch_delay_s``: how long a
        worker waits for more jobs to join a batch. ``on_batch(model, jobs, rows)`` is told of every call."""
        if workers < 1 or max_queue < 0 or max_batch < 1 or batch_delay_s < 0:
            raise ValueError("workers and max_batch must be >= 1, max_queue and batch_delay_s >= 0")
        self.workers = workers
        self.max_queue = max_queue
        self.retry_after_s = retry_after_s
        self.max_batch = max_batch
        self.batch_delay_s = batch_delay_s
        self.on_batch = on_batch
        self._name = name
        self._pending: deque[_Job] = deque()
        self._lock = threading.Lock()
        self._ready = threading.Condition(self._lock)  # a job was queued, or the executor closed
        self._idle = threading.Condition(self._lock)  # nothing queued or running
        self._queued = 0  # submitted, not yet picked up by a worker
        self._running = 0  # picked up, not yet finished
        self._closed = False
        self._threads: list[threading.Thread] = []
        self._lone_cost: dict[tuple, float] = {}  # (model, version, shapes) -> seconds of its last run alone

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
            self._ready.notify_all()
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
            self._pending.append(job)
            self._ready.notify()
        return job.future

    async def run(
        self,
        model: Runnable,
        feeds: Mapping[str, np.ndarray],
        *,
        deadline: float | None = None,
        alone: Callable[[], bool] | None = None,
    ) -> ExecutionResult:
        """Run one job without blocking the event loop, or on the loop itself when the caller is alone:
        ``alone()`` says the calling request is the only one in progress, and nothing is queued or
        running, and such a job last took at most ``INLINE_MAX_S``. Cancelling the caller drops a queued
        job; at the deadline the caller stops waiting, and a job not yet started is dropped."""
        if alone is not None and not (self._queued or self._running) and alone():
            signature, rows = _signature(feeds)
            if self._short(model, signature):
                for _ in range(SETTLE_TURNS):
                    await asyncio.sleep(0)
                if alone():
                    result = self._run_inline(model, feeds, deadline, signature, rows)
                    if result is not None:
                        return result
        job = self.submit(model, feeds, deadline=deadline)
        loop = asyncio.get_running_loop()
        waiter = loop.create_future()

        def deliver(done: concurrent.futures.Future) -> None:  # on the worker thread
            try:
                loop.call_soon_threadsafe(_settle, waiter, done)
            except RuntimeError:  # the loop is closed: nobody is waiting any more
                pass

        job.add_done_callback(deliver)
        timer = None if deadline is None else loop.call_later(max(0.0, deadline - time.monotonic()), _expire, waiter)
        try:
            return await waiter
        except BaseException:
            job.cancel()  # a job no worker has started is dropped; a finished one is unaffected
            raise
        finally:
            if timer is not None:
                timer.cancel()

    def _short(self, model: Runnable, signature: tuple | None) -> bool:
        cost = self._lone_cost.get(_cost_key(model, signature))
        return cost is not None and cost <= INLINE_MAX_S

    def _remember_cost(self, model: Runnable, signature: tuple | None, seconds: float) -> None:
        if len(self._lone_cost) >= _COST_ENTRIES:
            self._lone_cost.clear()
        self._lone_cost[_cost_key(model, signature)] = seconds

    def _run_inline(
        self, model: Runnable, feeds: Mapping[str, np.ndarray], deadline: float | None, signature: tuple | None,
        rows: int,
    ) -> ExecutionResult | None:
        """The job on the caller's thread if nothing else is queued or running, else None.

        It counts as running, so the queue bound, ``drain`` and other callers see it.
        """
        with self._lock:
            if self._closed:
                raise NotReady("server is shutting down")
            if self._queued or self._running:
                return None
            self._running += 1
        try:
            started = time.monotonic()
            if deadline is not None and started >= deadline:
                raise DeadlineExceeded("deadline passed before the request was queued")
            try:
                outputs = model.run(feeds)
            except Exception:
                log.exception("inference failed on %s version %s", model.name, model.version)
                raise
            finished = time.monotonic()
            self._remember_cost(model, signature, finished - started)
            self._observe(model, 1, rows)
            return ExecutionResult(outputs, queue_s=0.0, compute_s=finished - started)
        finally:
            with self._idle:
                self._running -= 1
                if not self._queued and not self._running:
                    self._idle.notify_all()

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
        """The next jobs to run together: the oldest job and the queued jobs that can join it, up to
        ``max_batch`` rows, waiting up to ``batch_delay_s`` for more. None: stop."""
        with self._lock:
            while not self._pending:
                if self._closed:
                    return None
                self._ready.wait()
            first = self._pending.popleft()
            jobs = [first]
            rows = first.rows
            if self.max_batch > 1 and first.signature is not None:
                rows = self._gather(first, jobs, rows)
                if self.batch_delay_s > 0:
                    end = time.monotonic() + self.batch_delay_s
                    while rows < self.max_batch and not self._closed:
                        remaining = end - time.monotonic()
                        if remaining <= 0:
                            break
                        self._ready.wait(remaining)
                        rows = self._gather(first, jobs, rows)
            self._queued -= len(jobs)
            self._running += len(jobs)
            if self._pending:  # jobs this batch could not take: another worker may
                self._ready.notify()
        return jobs

    def _gather(self, first: _Job, jobs: list[_Job], rows: int) -> int:
        """Move the queued jobs that can join ``first`` into ``jobs`` (in order, within the row bound)."""
        if not self._pending:
            return rows
        kept: deque[_Job] = deque()
        for job in self._pending:
            if rows + job.rows <= self.max_batch and job.joins(first):
                jobs.append(job)
                rows += job.rows
            else:
                kept.append(job)
        self._pending = kept
        return rows

    def _work(self) -> None:
        while True:
            jobs = self._take()
            if jobs is None:
                return
            try:
                self._execute(jobs)
            finally:
                with self._idle:
                    self._running -= len(jobs)
                    if not self._queued and not self._running:
                        self._idle.notify_all()
            # Answered only now that the worker counts itself done: a caller's next request (a lone one
            # may compute on its own thread) must not find this one still running.
            for job in jobs:
                if isinstance(job.outcome, BaseException):
                    job.future.set_exception(job.outcome)
                elif job.outcome is not None:
                    job.future.set_result(job.outcome)

    def _execute(self, jobs: Sequence[_Job]) -> None:
        """Run the jobs still wanted (not cancelled, not past their deadline) in one ORT call; each
        job's ``outcome`` is what its future gets."""
        started = time.monotonic()
        live = []
        for job in jobs:
            if not job.future.set_running_or_notify_cancel():
                continue  # the caller gave up while it was queued
            if job.deadline is not None and started >= job.deadline:
                job.outcome = DeadlineExceeded("deadline passed while the request was queued")
                continue
            live.append(job)
        if len(live) == 1:
            self._run_alone(live[0])
        elif live:
            self._run_together(live)

    def _run_alone(self, job: _Job) -> None:
        started = time.monotonic()
        try:
            outputs = job.model.run(job.feeds)
        except BaseException as error:  # surfaced to the caller, never kills the worker
            log.exception("inference failed on %s version %s", job.model.name, job.model.version)
            job.outcome = error
            return
        finished = time.monotonic()
        self._remember_cost(job.model, job.signature, finished - started)
        self._observe(job.model, 1, job.rows)
        job.outcome = ExecutionResult(outputs, queue_s=started - job.submitted, compute_s=finished - started)

    def _run_together(self, jobs: Sequence[_Job]) -> None:
        model = jobs[0].model
        started = time.monotonic()
        try:
            feeds = {name: np.concatenate([job.feeds[name] for job in jobs]) for name in jobs[0].feeds}
            outputs = model.run(feeds)
            rows = sum(job.rows for job in jobs)
            if any(np.ndim(value) == 0 or len(value) != rows for value in outputs.values()):
                raise ValueError("an output is not batch-first")
        except Exception as error:
            # A batch fails as a whole; each job then runs alone, so only a bad one fails (with its own error).
            log.warning("batched run of %d jobs on %s version %s failed (%s); running them one by one",
                        len(jobs), model.name, model.version, error)
            for job in jobs:
                self._run_alone(job)
            return
        finished = time.monotonic()
        self._observe(model, len(jobs), rows)
        offset = 0
        for job in jobs:
            end = offset + job.rows
            job.outcome = ExecutionResult(
                {name: value[offset:end] for name, value in outputs.items()},
                queue_s=started - job.submitted,
                compute_s=finished - started,
                batch_size=len(jobs),
            )
            offset = end

    def _observe(self, model: Runnable, jobs: int, rows: int) -> None:
        if self.on_batch is not None:
            try:
                self.on_batch(model, jobs, rows)
            except Exception:  # metrics must never fail a request
                log.exception("batch observer failed")
