"""`StreamForecast` sessions that survive dropped connections, blocking or asyncio.

The planner pushes observations as its sensors deliver them and reads forecasts as they come back:

    with client.stream(candidates={"goal": goal}, max_rate_hz=15) as stream:
        stream.push(t, human_9x3, robot_keypoints=kp_2x3)
        update = stream.get(timeout=0.1)          # or: for update in stream: ...

`push_many` sends several observations in one message (an ObservationBurst), e.g. the eight a
120 Hz sensor gives between two 15 Hz forecasts: the forecast comes as soon, at a fraction of the cost.

The server forecasts from the history of *this* stream, so a reconnect alone would start from an
empty history and the planner would be blind for a second. The helper therefore keeps the last
second of observations and, after a drop, opens a new stream and sends settings, candidates and that
history again before anything new; answers to the re-sent part that the caller already has are not
delivered twice. The receiving and reconnecting run in the background (a thread, or an asyncio
task), so `push` never waits for the network.
"""

from __future__ import annotations

import asyncio
import collections
import queue
import threading
import time
from dataclasses import dataclass

import grpc
import numpy as np

from . import wire_proto
from forecast_proto.interact.v1 import forecast_pb2 as pb
from .errors import ForecastError, make_error
from .grpc_transport import error_from_rpc
from .retry import RetryPolicy
from .types import ForecastResult, Pose, as_array, candidate_list

# A dropped stream is worth reopening for these; anything else (a bad request, unknown model) is not.
RECONNECT_CODES = frozenset({"UNAVAILABLE", "RESOURCE_EXHAUSTED", "CANCELLED", "ABORTED", "INTERNAL", "UNKNOWN"})
RECONNECT_BACKOFF = RetryPolicy(max_attempts=1_000_000, initial_backoff_s=0.05, max_backoff_s=0.5)
_END = object()


@dataclass(frozen=True)
class StreamUpdate:
    """One answer from the server: a forecast (status "OK") or a status about one observation."""

    status: str  # "OK", "INSUFFICIENT_HISTORY", "HISTORY_RESET", "NO_CANDIDATES", ...
    observation_t: float
    forecast: ForecastResult | None = None
    skipped: int = 0  # due forecasts superseded by newer observations (latest wins)
    field: str = ""
    message: str = ""
    received_at: float = 0.0  # time.monotonic() when it arrived

    @property
    def ok(self) -> bool:
        return self.status == "OK" and self.forecast is not None


def _status_name(code: int) -> str:
    return pb.StreamStatusCode.Name(code).removeprefix("STREAM_STATUS_")


def candidate_set(candidates) -> pb.CandidateSet:
    return pb.CandidateSet(candidates=[wire_proto.candidate(c) for c in candidate_list(candidates)])


def _with_arrays(message, lead: tuple[int, ...], human, robot, robot_keypoints, robot_joints, call: str):
    """``message`` (an Observation, or an ObservationBurst with the leading axis ``lead``) holding
    human [*lead, 9, 3] and robot keypoints [*lead, 2, 3] or joint angles [*lead, 7] (`robot` is
    either, told apart by its shape)."""
    if robot is not None:
        if np.shape(robot) == (*lead, 7):
            robot_joints = robot
        else:
            robot_keypoints = robot
    message.human.CopyFrom(wire_proto.tensor(as_array(human, (*lead, 9, 3), "human")))
    if robot_keypoints is not None:
        message.robot_keypoints.CopyFrom(wire_proto.tensor(as_array(robot_keypoints, (*lead, 2, 3), "robot_keypoints")))
    elif robot_joints is not None:
        message.robot_joint_positions.CopyFrom(wire_proto.tensor(as_array(robot_joints, (*lead, 7), "robot_joints")))
    else:
        axis = "N, " if lead else ""
        raise ValueError(f"{call}: give the robot as keypoints [{axis}2, 3] or joint angles [{axis}7]")
    return message


def observation(t: float, human, robot=None, *, robot_keypoints=None, robot_joints=None) -> pb.Observation:
    """An Observation message: human [9, 3]; robot keypoints [2, 3] or joint angles [7] (`robot` is
    either, told apart by its shape)."""
    return _with_arrays(pb.Observation(t=float(t)), (), human, robot, robot_keypoints, robot_joints, "push")


def observation_burst(times, human, robot=None, *, robot_keypoints=None, robot_joints=None) -> pb.ObservationBurst:
    """An ObservationBurst of N observations, oldest first: times [N], human [N, 9, 3]; robot keypoints
    [N, 2, 3] or joint angles [N, 7] (`robot` is either, told apart by its shape)."""
    times = np.asarray(times, dtype=np.float64)
    if times.ndim != 1 or not len(times):
        raise ValueError(f"push_many: times must be a non-empty list of seconds, got shape {list(times.shape)}")
    if not np.all(np.diff(times) > 0):
        raise ValueError("push_many: times must increase strictly")
    return _with_arrays(pb.ObservationBurst(t=times.tolist()), (len(times),), human, robot, robot_keypoints,
                        robot_joints, "push_many")


def _observations(burst: pb.ObservationBurst, first: int) -> list[pb.Observation]:
    """The burst's observations from index ``first`` on, one message each (what a re-opened stream sends)."""
    which = burst.WhichOneof("robot")
    human = np.asarray(burst.human.data, np.float32).reshape(tuple(burst.human.shape))
    robot_tensor = getattr(burst, which)
    robot = np.asarray(robot_tensor.data, np.float32).reshape(tuple(robot_tensor.shape))
    return [pb.Observation(t=burst.t[i], human=wire_proto.tensor(human[i]), **{which: wire_proto.tensor(robot[i])})
            for i in range(first, len(burst.t))]


class StreamState:
    """What a stream must remember to be re-opened: settings, candidates and the last `keep_s` of
    observations; and which answers of a re-opened stream are about re-sent messages. No I/O."""

    def __init__(self, *, candidates=None, model: str | None = None, version: int | None = None,
                 max_rate_hz: float = 0.0, max_gap_s: float = 0.0, robot_base_pose=None, keep_s: float = 1.0,
                 robot: str | None = None, safety_margin_m: float | None = None):
        self.settings = pb.StreamSettings(
            model=model or "", version=int(version or 0), max_rate_hz=float(max_rate_hz), max_gap_s=float(max_gap_s),
            robot=robot or "",
        )
        if safety_margin_m is not None:
            self.settings.safety_margin_m = float(safety_margin_m)
        if robot_base_pose is not None:
            self.settings.robot_base_pose.CopyFrom(wire_proto.pose(Pose.of(robot_base_pose, "robot_base_pose")))
        self.keep_s = float(keep_s)
        self.candidates = None if candidates is None else candidate_set(candidates)
        self.history: collections.deque[pb.Observation] = collections.deque()
        self.replayed = 0  # messages at the head of the current connection that are re-sends
        self.answered_t = -float("inf")  # newest observation time already delivered

    def set_candidates(self, candidates) -> pb.StreamRequest:
        self.candidates = candidate_set(candidates)
        return pb.StreamRequest(candidate_set=self.candidates)

    def record(self, message: pb.Observation, candidates=None) -> pb.StreamRequest:
        """Keep one observation (times must increase) and return the message that sends it."""
        self._check_after(message.t, "push")
        new_set = None if candidates is None else candidate_set(candidates)
        self.history.append(message)
        self._trim()
        if new_set is not None:
            self.candidates = new_set
        return pb.StreamRequest(candidate_set=new_set, observation=message)

    def record_burst(self, burst: pb.ObservationBurst, candidates=None) -> pb.StreamRequest:
        """Keep the observations of a burst (the last `keep_s` of them) and return the message that
        sends them together."""
        self._check_after(burst.t[0], "push_many")
        new_set = None if candidates is None else candidate_set(candidates)
        cut = burst.t[-1] - self.keep_s
        first = max(0, int(np.searchsorted(np.asarray(burst.t), cut, side="right")) - 1)
        self.history.extend(_observations(burst, first))
        self._trim()
        if new_set is not None:
            self.candidates = new_set
        return pb.StreamRequest(candidate_set=new_set, observations=burst)

    def _check_after(self, t: float, call: str) -> None:
        if self.history and t <= self.history[-1].t:
            raise ValueError(f"{call}: t={t} is not after the previous observation (t={self.history[-1].t})")

    def _trim(self) -> None:
        cut = self.history[-1].t - self.keep_s  # keep `keep_s`, plus the one observation just before it
        while len(self.history) > 1 and self.history[1].t <= cut:
            self.history.popleft()

    def opening(self) -> list[pb.StreamRequest]:
        """What a new connection sends first: settings with candidates, then the kept history."""
        first = pb.StreamRequest(settings=self.settings)
        if self.candidates is not None:
            first.candidate_set.CopyFrom(self.candidates)
        messages = [first] + [pb.StreamRequest(observation=o) for o in self.history]
        self.replayed = len(messages)
        return messages

    def update(self, response: pb.StreamResponse) -> StreamUpdate | None:
        """The caller's view of one response; None for what re-sending made the server say again."""
        t = float(response.observation_t)
        status = _status_name(response.status.code)
        if response.message_index < self.replayed and (status != "OK" or t <= self.answered_t):
            return None
        forecast = wire_proto.forecast_result(response.forecast) if status == "OK" else None
        if forecast is not None:
            self.answered_t = max(self.answered_t, t)
        return StreamUpdate(status=status, observation_t=t, forecast=forecast, skipped=int(response.skipped),
                            field=response.status.field, message=response.status.message,
                            received_at=time.monotonic())


class _Reconnects:
    """When to give up: after `timeout_s` without a working connection, or on a non-transient error."""

    def __init__(self, timeout_s: float, backoff: RetryPolicy):
        self.timeout_s = timeout_s
        self.backoff = backoff
        self.down_since: float | None = None
        self.attempt = 0
        self.answered = 0  # connections the server answered on

    def connected(self) -> int:
        """A connection answered; return how many re-opened connections have (the reconnects)."""
        self.answered += 1
        self.down_since, self.attempt = None, 0
        return self.answered - 1

    def failed(self, error: ForecastError) -> float | ForecastError:
        """The pause before the next try, or the error that ends the stream."""
        if error.code not in RECONNECT_CODES:
            return error
        self.down_since = self.down_since or time.monotonic()
        if time.monotonic() - self.down_since > self.timeout_s:
            return make_error(error.code, f"no connection for {self.timeout_s:.1f} s: {error.message}")
        self.attempt += 1
        return self.backoff.backoff_s(self.attempt)


class ForecastStream:
    """Observations in, forecasts out, over one gRPC `StreamForecast` call at a time (blocking API;
    a reader thread receives and reconnects)."""

    def __init__(self, transport, *, reconnect_timeout_s: float = 10.0, retry: RetryPolicy | None = None,
                 **settings):
        self.transport = transport
        self.state = StreamState(**settings)
        self.reconnects = 0  # connections re-opened after a drop that the server answered on
        self.connected = threading.Event()
        self._policy = _Reconnects(reconnect_timeout_s, retry or RECONNECT_BACKOFF)
        self._lock = threading.Lock()
        self._requests: queue.Queue | None = None
        self._updates: queue.Queue = queue.Queue()
        self._closing = threading.Event()
        self._call = None
        self._thread = threading.Thread(target=self._run, name="interact-stream", daemon=True)
        self._thread.start()

    # --- the caller's side ----------------------------------------------------------------------

    def set_candidates(self, candidates) -> None:
        """Replace the candidate set; it applies to the next observation on."""
        with self._lock:
            self._send(self.state.set_candidates(candidates))

    def push(self, t: float, human, robot=None, *, robot_keypoints=None, robot_joints=None, candidates=None) -> None:
        """Send one observation: human joints [9, 3] and robot keypoints [2, 3] or joint angles [7].
        `candidates`, if given, replace the set first (in the same message)."""
        message = observation(t, human, robot, robot_keypoints=robot_keypoints, robot_joints=robot_joints)
        with self._lock:
            self._send(self.state.record(message, candidates))

    def push_many(self, times, human, robot=None, *, robot_keypoints=None, robot_joints=None,
                  candidates=None) -> None:
        """Send N observations in one message, oldest first: times [N], human [N, 9, 3], robot
        keypoints [N, 2, 3] or joint angles [N, 7]. For forecasts at a lower rate than the sensor's:
        the observations of each output period together cost both ends far less than one message
        each, and the forecast (for the newest of them) comes as soon."""
        burst = observation_burst(times, human, robot, robot_keypoints=robot_keypoints, robot_joints=robot_joints)
        with self._lock:
            self._send(self.state.record_burst(burst, candidates))

    def _send(self, message: pb.StreamRequest) -> None:
        if self._requests is not None:  # while disconnected, the kept history is what gets sent later
            self._requests.put(message)

    def get(self, timeout: float | None = None) -> StreamUpdate | None:
        """The next update, or None after `timeout` seconds or once the stream has ended.
        Raises the ForecastError that ended the stream, if one did."""
        try:
            item = self._updates.get(timeout=timeout) if timeout != 0 else self._updates.get_nowait()
        except queue.Empty:
            return None
        if item is _END or isinstance(item, ForecastError):
            self._updates.put(_END)  # later calls see the end too
            if item is not _END:
                raise item
            return None
        return item

    def latest(self, timeout: float | None = None) -> StreamUpdate | None:
        """The newest forecast received so far, dropping older queued updates: for a planner that
        only ever acts on the freshest answer."""
        newest, update = None, self.get(timeout=timeout)
        while update is not None:
            newest = update if update.ok else newest
            update = self.get(timeout=0)
        return newest

    def __iter__(self):
        while (update := self.get()) is not None:
            yield update

    def close(self, timeout_s: float = 5.0) -> None:
        """Finish the stream: the server answers what it has, then the call ends."""
        self._closing.set()
        with self._lock:
            if self._requests is not None:
                self._requests.put(_END)
        self._thread.join(timeout_s)
        if self._thread.is_alive() and self._call is not None:
            self._call.cancel()
            self._thread.join(timeout_s)

    def __enter__(self) -> "ForecastStream":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- the reader thread ----------------------------------------------------------------------

    @staticmethod
    def _messages(requests: queue.Queue):
        while (message := requests.get()) is not _END:
            yield message

    def _run(self) -> None:
        try:
            while not self._closing.is_set():
                requests: queue.Queue = queue.Queue()
                with self._lock:
                    for message in self.state.opening():
                        requests.put(message)
                    self._requests = requests
                try:
                    self._call = self.transport.stream_call(self._messages(requests))
                    for response in self._call:
                        if not self.connected.is_set():
                            self.connected.set()
                            self.reconnects = self._policy.connected()
                        with self._lock:
                            update = self.state.update(response)
                        if update is not None:
                            self._updates.put(update)
                    error = make_error("UNAVAILABLE", "the server ended the stream")
                except grpc.RpcError as rpc_error:
                    error = error_from_rpc(rpc_error)
                finally:
                    self.connected.clear()
                    with self._lock:
                        self._requests = None
                    requests.put(_END)  # release the old request generator
                if self._closing.is_set():
                    return
                pause = self._policy.failed(error)
                if isinstance(pause, ForecastError):
                    self._updates.put(pause)
                    return
                self._closing.wait(pause)
        finally:
            self._updates.put(_END)


class AsyncForecastStream:
    """The same session for asyncio code; create it with `AsyncForecastClient.stream(...)` inside a
    running event loop. `push` and `set_candidates` are plain calls (they only enqueue)."""

    def __init__(self, transport, *, reconnect_timeout_s: float = 10.0, retry: RetryPolicy | None = None,
                 **settings):
        self.transport = transport
        self.state = StreamState(**settings)
        self.reconnects = 0
        self.connected = asyncio.Event()
        self._policy = _Reconnects(reconnect_timeout_s, retry or RECONNECT_BACKOFF)
        self._requests: asyncio.Queue | None = None
        self._updates: asyncio.Queue = asyncio.Queue()
        self._closing = asyncio.Event()
        self._call = None
        self._task = asyncio.get_running_loop().create_task(self._run(), name="interact-stream")

    def set_candidates(self, candidates) -> None:
        self._send(self.state.set_candidates(candidates))

    def push(self, t: float, human, robot=None, *, robot_keypoints=None, robot_joints=None, candidates=None) -> None:
        message = observation(t, human, robot, robot_keypoints=robot_keypoints, robot_joints=robot_joints)
        self._send(self.state.record(message, candidates))

    def push_many(self, times, human, robot=None, *, robot_keypoints=None, robot_joints=None,
                  candidates=None) -> None:
        """`ForecastStream.push_many`: N observations in one message."""
        burst = observation_burst(times, human, robot, robot_keypoints=robot_keypoints, robot_joints=robot_joints)
        self._send(self.state.record_burst(burst, candidates))

    def _send(self, message: pb.StreamRequest) -> None:
        if self._requests is not None:
            self._requests.put_nowait(message)

    async def get(self, timeout: float | None = None) -> StreamUpdate | None:
        try:
            item = await asyncio.wait_for(self._updates.get(), timeout) if timeout != 0 else self._updates.get_nowait()
        except (asyncio.TimeoutError, asyncio.QueueEmpty):
            return None
        if item is _END or isinstance(item, ForecastError):
            self._updates.put_nowait(_END)
            if item is not _END:
                raise item
            return None
        return item

    def __aiter__(self):
        return self

    async def __anext__(self) -> StreamUpdate:
        update = await self.get()
        if update is None:
            raise StopAsyncIteration
        return update

    async def close(self, timeout_s: float = 5.0) -> None:
        self._closing.set()
        if self._requests is not None:
            self._requests.put_nowait(_END)
        try:
            await asyncio.wait_for(asyncio.shield(self._task), timeout_s)
        except asyncio.TimeoutError:
            if self._call is not None:
                self._call.cancel()
            self._task.cancel()

    async def __aenter__(self) -> "AsyncForecastStream":
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    @staticmethod
    async def _messages(requests: asyncio.Queue):
        while (message := await requests.get()) is not _END:
            yield message

    async def _run(self) -> None:
        try:
            while not self._closing.is_set():
                requests: asyncio.Queue = asyncio.Queue()
                for message in self.state.opening():
                    requests.put_nowait(message)
                self._requests = requests
                try:
                    self._call = self.transport.stream_call(self._messages(requests))
                    async for response in self._call:
                        if not self.connected.is_set():
                            self.connected.set()
                            self.reconnects = self._policy.connected()
                        update = self.state.update(response)
                        if update is not None:
                            self._updates.put_nowait(update)
                    error = make_error("UNAVAILABLE", "the server ended the stream")
                except grpc.RpcError as rpc_error:
                    error = error_from_rpc(rpc_error)
                finally:
                    self.connected.clear()
                    self._requests = None
                    requests.put_nowait(_END)
                if self._closing.is_set():
                    return
                pause = self._policy.failed(error)
                if isinstance(pause, ForecastError):
                    self._updates.put_nowait(pause)
                    return
                try:
                    await asyncio.wait_for(self._closing.wait(), pause)
                except asyncio.TimeoutError:
                    pass
        finally:
            self._updates.put_nowait(_END)
