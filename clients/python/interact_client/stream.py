"""A `StreamForecast` session that survives dropped connections.

The planner pushes observations as its sensors deliver them and reads forecasts as they come back:

    with client.stream(candidates={"goal": goal}, max_rate_hz=15) as stream:
        stream.push(t, human_9x3, robot_keypoints=kp_2x3)
        update = stream.get(timeout=0.1)          # or: for update in stream: ...

The server forecasts from the history of *this* stream, so a reconnect alone would start from an
empty history and the planner would be blind for a second. The helper therefore keeps the last
second of observations and, after a drop, opens a new stream and sends settings, candidates and that
history again before anything new; answers to the re-sent part that the caller already has are not
delivered twice. A reader thread does the receiving and reconnecting, so `push` never blocks on the
network.
"""

from __future__ import annotations

import collections
import queue
import threading
import time
from dataclasses import dataclass

import grpc
import numpy as np

from . import wire_proto
from ._proto.interact.v1 import forecast_pb2 as pb
from .errors import ForecastError, make_error
from .grpc_transport import error_from_rpc
from .retry import RetryPolicy
from .types import ForecastResult, Pose, as_array, candidate_list

# A dropped stream is worth reopening for these; anything else (a bad request, unknown model) is not.
RECONNECT_CODES = frozenset({"UNAVAILABLE", "RESOURCE_EXHAUSTED", "CANCELLED", "ABORTED", "INTERNAL", "UNKNOWN"})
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


@dataclass(frozen=True)
class _Observation:
    t: float
    message: pb.Observation


def _status_name(code: int) -> str:
    return pb.StreamStatusCode.Name(code).removeprefix("STREAM_STATUS_")


class ForecastStream:
    """Observations in, forecasts out, over one gRPC `StreamForecast` call at a time."""

    def __init__(self, transport, *, candidates=None, model: str | None = None, version: int | None = None,
                 max_rate_hz: float = 0.0, max_gap_s: float = 0.0, robot_base_pose=None, keep_s: float = 1.0,
                 reconnect_timeout_s: float = 10.0, retry: RetryPolicy | None = None):
        self.transport = transport
        self.settings = pb.StreamSettings(
            model=model or "", version=int(version or 0), max_rate_hz=float(max_rate_hz), max_gap_s=float(max_gap_s)
        )
        if robot_base_pose is not None:
            self.settings.robot_base_pose.CopyFrom(wire_proto.pose(Pose.of(robot_base_pose, "robot_base_pose")))
        self.keep_s = float(keep_s)
        self.reconnect_timeout_s = float(reconnect_timeout_s)
        self.retry = retry or RetryPolicy(max_attempts=1_000_000, initial_backoff_s=0.05, max_backoff_s=0.5)
        self.reconnects = 0  # connections re-opened after a drop that the server answered on
        self.sent = 0
        self._lock = threading.Lock()
        self._history: collections.deque[_Observation] = collections.deque()
        self._candidates: pb.CandidateSet | None = None
        self._requests: queue.Queue | None = None
        self._replayed = 0  # messages at the head of the current connection that are re-sends
        self._answered_t = -float("inf")  # newest observation time already delivered
        self._updates: queue.Queue = queue.Queue()
        self._closing = threading.Event()
        self._call = None
        self.connected = threading.Event()
        if candidates is not None:
            self._candidates = self._candidate_set(candidates)
        self._thread = threading.Thread(target=self._run, name="interact-stream", daemon=True)
        self._thread.start()

    # --- the caller's side ----------------------------------------------------------------------

    @staticmethod
    def _candidate_set(candidates) -> pb.CandidateSet:
        return pb.CandidateSet(candidates=[wire_proto.candidate(c) for c in candidate_list(candidates)])

    def set_candidates(self, candidates) -> None:
        """Replace the candidate set; it applies to the next observation on."""
        message = self._candidate_set(candidates)
        with self._lock:
            self._candidates = message
            self._send(pb.StreamRequest(candidate_set=message))

    def push(self, t: float, human, robot=None, *, robot_keypoints=None, robot_joints=None, candidates=None) -> None:
        """Send one observation: human joints [9, 3] and robot keypoints [2, 3] or joint angles [7]
        (`robot` is either, told apart by shape). `candidates`, if given, replace the set first."""
        if robot is not None:
            if np.shape(robot) == (7,):
                robot_joints = robot
            else:
                robot_keypoints = robot
        observation = pb.Observation(t=float(t), human=wire_proto.tensor(as_array(human, (9, 3), "human")))
        if robot_keypoints is not None:
            observation.robot_keypoints.CopyFrom(wire_proto.tensor(as_array(robot_keypoints, (2, 3), "robot_keypoints")))
        elif robot_joints is not None:
            observation.robot_joint_positions.CopyFrom(wire_proto.tensor(as_array(robot_joints, (7,), "robot_joints")))
        else:
            raise ValueError("push: give the robot as keypoints [2, 3] or joint angles [7]")
        candidate_set = None if candidates is None else self._candidate_set(candidates)
        with self._lock:
            if self._history and float(t) <= self._history[-1].t:
                raise ValueError(f"push: t={t} is not after the previous observation (t={self._history[-1].t})")
            self._history.append(_Observation(float(t), observation))
            self._trim()
            if candidate_set is not None:
                self._candidates = candidate_set
            self._send(pb.StreamRequest(candidate_set=candidate_set, observation=observation))

    def _trim(self) -> None:
        """Keep the last `keep_s` of observations plus the one just before (the window's left edge)."""
        cut = self._history[-1].t - self.keep_s
        while len(self._history) > 1 and self._history[1].t <= cut:
            self._history.popleft()

    def _send(self, message: pb.StreamRequest) -> None:
        if self._requests is not None:  # while disconnected, the history is what gets sent later
            self._requests.put(message)
            self.sent += 1

    def get(self, timeout: float | None = None) -> StreamUpdate | None:
        """The next update, or None after `timeout` seconds or once the stream is closed.
        Raises the ForecastError that ended the stream, if one did."""
        try:
            item = self._updates.get(timeout=timeout)
        except queue.Empty:
            return None
        if item is _END:
            self._updates.put(_END)  # later calls see the end too
            return None
        if isinstance(item, ForecastError):
            self._updates.put(_END)
            raise item
        return item

    def latest(self, timeout: float | None = None) -> StreamUpdate | None:
        """The newest forecast received so far (older queued updates are dropped): for a planner
        that only ever acts on the freshest answer."""
        newest = None
        update = self.get(timeout=timeout)
        while update is not None:
            if update.ok:
                newest = update
            update = self.get(timeout=0)
        return newest

    def __iter__(self):
        while True:
            update = self.get()
            if update is None:
                return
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

    def _open(self) -> queue.Queue:
        """A fresh request queue holding settings, candidates and the kept history, in that order."""
        requests: queue.Queue = queue.Queue()
        with self._lock:
            first = pb.StreamRequest(settings=self.settings)
            if self._candidates is not None:
                first.candidate_set.CopyFrom(self._candidates)
            requests.put(first)
            for observation in self._history:
                requests.put(pb.StreamRequest(observation=observation.message))
            self._replayed = requests.qsize()
            self._requests = requests
        return requests

    @staticmethod
    def _messages(requests: queue.Queue):
        while True:
            message = requests.get()
            if message is _END:
                return
            yield message

    def _deliver(self, response: pb.StreamResponse) -> None:
        replay = response.message_index < self._replayed
        t = float(response.observation_t)
        status = _status_name(response.status.code)
        if replay and (status != "OK" or t <= self._answered_t):
            return  # the caller already has this, or it is about re-sent history filling up
        forecast = wire_proto.forecast_result(response.forecast) if status == "OK" else None
        if status == "OK":
            self._answered_t = max(self._answered_t, t)
        self._updates.put(StreamUpdate(
            status=status, observation_t=t, forecast=forecast, skipped=int(response.skipped),
            field=response.status.field, message=response.status.message, received_at=time.monotonic(),
        ))

    def _run(self) -> None:
        down_since = None
        attempt = 0
        answered_connections = 0
        try:
            while not self._closing.is_set():
                requests = self._open()
                error = None
                try:
                    self._call = self.transport.stream_call(self._messages(requests))
                    for response in self._call:
                        if not self.connected.is_set():
                            self.connected.set()
                            answered_connections += 1
                            self.reconnects = answered_connections - 1
                            down_since, attempt = None, 0
                        self._deliver(response)
                    if self._closing.is_set():
                        return
                    error = make_error("UNAVAILABLE", "the server ended the stream")
                except grpc.RpcError as rpc_error:
                    if self._closing.is_set():
                        return
                    error = error_from_rpc(rpc_error)
                finally:
                    self.connected.clear()
                    with self._lock:
                        self._requests = None
                    requests.put(_END)  # release the old request generator
                if error.code not in RECONNECT_CODES:
                    self._updates.put(error)
                    return
                down_since = down_since or time.monotonic()
                if time.monotonic() - down_since > self.reconnect_timeout_s:
                    self._updates.put(make_error(
                        error.code, f"no connection for {self.reconnect_timeout_s:.1f} s: {error.message}"
                    ))
                    return
                attempt += 1
                self._closing.wait(self.retry.backoff_s(attempt))
        finally:
            self._updates.put(_END)
