"""One StreamForecast call: the client's messages in, forecasts and statuses out.

Two tasks share the session. The reader applies each client message as it arrives (settings,
candidate set, an observation or a burst of them), so the state is always the newest; when an
observation is due a forecast it leaves a job in a one-place slot (a burst: its newest observation),
and it wakes the responder only when it left a job or a status. The responder sends queued statuses and computes the job in the slot. A job that arrives
while a forecast is computing replaces any job still waiting (latest wins, counted in ``skipped``),
so a stream never queues stale work and one slow stream never holds up another: each forecast is one
await on the shared executor.

Bad messages (bytes that are not a StreamRequest too) get a status response and change nothing;
the stream goes on.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections import deque
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from server import validation as v
from server.errors import InvalidInput, ModelNotFound, NotReady, ServiceError
from server.core import Forecaster
from server.core.checks import MAX_SAFETY_MARGIN_M
from server.core.types import ArmGoals, CandidatesGiven
from server.grpc_api import convert
from server.grpc_api.interceptors import MalformedMessage
from forecast_proto.interact.v1 import forecast_pb2 as pb
from server.grpc_api.metrics import StreamMetrics
from server.model_card import ModelCard
from server.grpc_api.history import (
    MAX_TIME_S,
    History,
    InsufficientHistory,
    LatestSlot,
    RateGate,
    Rejected,
    Window,
    time_error,
)

log = logging.getLogger("server.grpc.stream")

Code = pb.StreamStatusCode
MAX_GAP_LIMIT_S = 10.0
MAX_BURST = 1200  # observations in one ObservationBurst: 10 s at 120 Hz
OUTBOX_LIMIT = 256  # statuses waiting for the client; past it the reader waits (back-pressure)
CANDIDATES_FIELD = "candidate_set.candidates"
ROBOT_KINDS = {"robot_keypoints": "keypoints", "robot_joint_positions": "joint_positions"}
STATUS_LABELS = {value: name.removeprefix("STREAM_STATUS_").lower() for name, value in Code.items()}


@dataclass(frozen=True)
class StreamConfig:
    """The stream's settings once checked: which model, how often, how long a gap may be."""

    model: str | None  # None: the server's default
    version: int | None  # None: the latest
    card: ModelCard
    max_rate_hz: float
    max_gap_s: float
    base_pose: Any = None  # checked (``RequestChecks.base_pose``); None: the server's default
    robot: str | None = None  # a known robot description; None: the server's default
    safety_margin_m: float | None = None


@dataclass(frozen=True)
class CandidateSet:
    """The candidates as sent (to check them again under new settings), and as the model takes them."""

    given: CandidatesGiven
    ids: list[str]
    keypoints: np.ndarray  # [K, P, 3] float32, world frame
    goals: ArmGoals | None = None  # what they say of the arm's joints


@dataclass(frozen=True)
class _Job:
    index: int
    window: Window
    config: StreamConfig
    candidates: CandidateSet


def _window_of(card: ModelCard) -> tuple:
    return (card.rate_hz, card.history_frames, len(card.human_joints), len(card.robot_keypoints))


class StreamSession:
    """The state of one stream; see the module docstring for how its two tasks share it."""

    def __init__(self, service: Forecaster, metrics: StreamMetrics, default_max_gap_s: float):
        self.service = service
        self.metrics = metrics
        self.default_max_gap_s = default_max_gap_s
        # The default model must be servable to open a stream (NotReady / ModelNotFound otherwise).
        self.config = StreamConfig(None, None, service.resolve(None, None).card, 0.0, default_max_gap_s, None)
        self.history = self._history_for(self.config)
        self.gate = RateGate(0.0)
        self.candidates: CandidateSet | None = None
        self.slot: LatestSlot[_Job] = LatestSlot()
        self.outbox: deque[pb.StreamResponse] = deque()
        self._wake = asyncio.Event()
        self._room = asyncio.Event()
        self._room.set()
        self.messages = 0
        self.closing = False

    def close(self) -> None:
        """End the stream soon (server shutdown): the forecast being computed is the last."""
        self.closing = True
        self._wake.set()

    # --- the reader -------------------------------------------------------------------------------

    async def read(self, requests: AsyncIterator[pb.StreamRequest]) -> None:
        """Apply every client message in order until the client stops sending."""
        try:
            async for request in requests:
                self.handle(self.messages, request)
                self.messages += 1
                if self.outbox or self.slot:  # most observations leave nothing to send: no wake-up for those
                    self._wake.set()
                while len(self.outbox) >= OUTBOX_LIMIT:
                    self._room.clear()
                    await self._room.wait()
        finally:
            self._wake.set()

    def handle(self, index: int, request: pb.StreamRequest) -> None:
        """Check every part of one message, then apply them all, or none and answer with a status."""
        if isinstance(request, MalformedMessage):
            self._status(Code.STREAM_STATUS_INVALID_ARGUMENT, "", "not a valid StreamRequest message; ignored",
                         index, 0.0)
            return
        burst = request.HasField("observations")
        time_field = "observations.t" if burst else "observation.t"
        if request.HasField("observation"):
            t = request.observation.t
        else:  # a burst is answered for its newest observation
            t = request.observations.t[-1] if burst and request.observations.t else 0.0
        try:
            if burst and request.HasField("observation"):
                raise InvalidInput("observations", "send observation or observations in one message, not both")
            config = self._settings(request.settings) if request.HasField("settings") else self.config
            candidates = self._candidate_set(request.candidate_set, config) if request.HasField("candidate_set") else None
            if candidates is None and config is not self.config and self.candidates is not None:
                candidates = self._recheck(self.candidates, config)
            history = self.history
            if config is not self.config and (
                _window_of(config.card) != _window_of(self.config.card) or self._dof(config) != self._dof(self.config)
            ):
                history = self._history_for(config)
            observation = self._observation(request.observation, config) if request.HasField("observation") else None
            reset = False
            if observation is not None:
                # _observation checked the arrays against the card this history is made for
                reset = history.check_time(observation[0], observation[3], prefix="observation", max_gap_s=config.max_gap_s)
            elif burst:
                observation = self._burst(request.observations, config)
                reset = history.check_burst(observation[0], observation[3], max_gap_s=config.max_gap_s)
        except Rejected as rejected:
            self._status(Code.Value(f"STREAM_STATUS_{rejected.code}"),
                         rejected.field, rejected.message, index, t)
            return
        except (InvalidInput, ModelNotFound, NotReady) as error:
            self._error_status(error, index, t)
            return
        except Exception:  # a fault of the server's, not the client's: this message only, not the stream
            log.exception("stream message %d failed", index)
            self._status(Code.STREAM_STATUS_INTERNAL, "", "internal error", index, t)
            return

        if config is not self.config:
            self.config = config
            self.history = history
            self.history.max_gap_s = config.max_gap_s
            self.gate.max_rate_hz = config.max_rate_hz
        if candidates is not None:
            self.candidates = candidates
        if observation is not None:
            if burst:
                self.history.extend(*observation, reset=reset)
            else:
                self.history.add(*observation, reset=reset)
            if reset:
                self._status(Code.STREAM_STATUS_HISTORY_RESET, time_field,
                             f"more than {config.max_gap_s:g} s since the previous observation: history restarted",
                             index, t)
            self._observed(index, t, time_field)

    def _settings(self, settings: pb.StreamSettings) -> StreamConfig:
        version = convert.version_of(settings.version, "settings.version")
        for name in ("max_rate_hz", "max_gap_s"):
            value = getattr(settings, name)
            if not math.isfinite(value) or value < 0:
                raise InvalidInput(f"settings.{name}", f"must be a finite number >= 0, got {value!r}")
        if settings.max_gap_s > MAX_GAP_LIMIT_S:
            raise InvalidInput("settings.max_gap_s", f"must be at most {MAX_GAP_LIMIT_S:g} s, got {settings.max_gap_s!r}")
        base_pose = None
        if settings.HasField("robot_base_pose"):
            given = convert.pose_given(settings.robot_base_pose)
            base_pose = self.service.checks.base_pose(given, "settings.robot_base_pose")
        model = self.service.resolve(settings.model or None, version)
        robot = self.service.checks.robot_name(settings.robot or None, "settings.robot")
        margin = None
        if settings.HasField("safety_margin_m"):
            margin = v.positive_number(settings.safety_margin_m, "settings.safety_margin_m", maximum=MAX_SAFETY_MARGIN_M)
        return StreamConfig(
            model=settings.model or None,
            version=version,
            card=model.card,
            max_rate_hz=settings.max_rate_hz,
            max_gap_s=settings.max_gap_s or self.default_max_gap_s,
            base_pose=base_pose,
            robot=robot,
            safety_margin_m=margin,
        )

    def _candidate_set(self, candidate_set: pb.CandidateSet, config: StreamConfig) -> CandidateSet:
        return self._checked(convert.candidates_given(candidate_set.candidates, CANDIDATES_FIELD), config)

    def _recheck(self, candidates: CandidateSet, config: StreamConfig) -> CandidateSet:
        """The stream's candidates under new settings (another model, another base pose)."""
        try:
            return self._checked(candidates.given, config)
        except InvalidInput as error:
            if not error.field.startswith("candidate_set"):
                raise
            raise InvalidInput(error.field, f"{error.reason} under these settings; send a candidate set with them") from None

    def _checked(self, given: CandidatesGiven, config: StreamConfig) -> CandidateSet:
        """Candidates checked once, on arrival, by the unary request's own checks (same reasons)."""
        base_pose = self.service.checks.base_pose(None) if config.base_pose is None else config.base_pose
        checked = self.service.checks.candidate_set(
            given, config.card, base_pose, field=CANDIDATES_FIELD, base_field="settings.robot_base_pose",
            robot=config.robot,
        )
        return CandidateSet(given, checked.ids, checked.keypoints, checked.goals)

    def _observation(self, observation: pb.Observation, config: StreamConfig):
        """(t, human, robot, robot kind): shapes and values checked like a unary request's."""
        usual = self._usual_observation(observation, config)
        if usual is not None:
            return usual
        return (observation.t, *self._arrays(observation, config, "observation"))

    def _burst(self, burst: pb.ObservationBurst, config: StreamConfig):
        """(t [N], human [N, J, 3], robot [N, ...], robot kind) of a burst, each array checked as
        `_observation` checks one observation's; the times are checked against the history after."""
        t = np.array(burst.t, dtype=np.float64)
        if not 0 < len(t) <= MAX_BURST:
            raise InvalidInput("observations.t", f"holds {len(t)} times; a burst has 1 to {MAX_BURST} observations")
        if not np.abs(t).max() <= MAX_TIME_S:  # NaN compares false
            i = int(np.flatnonzero(~(np.abs(t) <= MAX_TIME_S))[0])
            raise InvalidInput(f"observations.t[{i}]", time_error(float(t[i])))
        return (t, *self._arrays(burst, config, "observations", len(t)))

    def _arrays(self, message, config: StreamConfig, prefix: str, count: int | None = None):
        """(human, robot, robot kind) of an Observation, or of an ObservationBurst of ``count``
        observations (one more leading axis), checked against the model's card, as float64."""
        card, bound = config.card, self.service.settings.max_coordinate_m
        lead, axes = ((), ()) if count is None else ((count,), ("observations",))
        human_shape = (*lead, len(card.human_joints), 3)
        if not message.HasField("human"):
            raise InvalidInput(f"{prefix}.human", f"is required (shape {list(human_shape)})")
        human = v.array(
            convert.tensor_to_array(message.human, f"{prefix}.human"), human_shape, f"{prefix}.human",
            names=(*axes, "joints", "coordinates (x, y, z)"), bound=bound, dtype=np.float64,
        )
        which = message.WhichOneof("robot")
        if which is None:
            raise InvalidInput(prefix, "give exactly one of robot_keypoints, robot_joint_positions")
        field = f"{prefix}.{which}"
        robot = convert.tensor_to_array(getattr(message, which), field)
        if which == "robot_keypoints":
            robot = v.array(robot, (*lead, len(card.robot_keypoints), 3), field,
                            names=(*axes, "keypoints", "coordinates (x, y, z)"), bound=bound, dtype=np.float64)
        else:
            robot = v.array(robot, (*lead, self._dof(config)), field, names=(*axes, "joint positions (rad)"),
                            dtype=np.float64)
        return human, robot, ROBOT_KINDS[which]

    def _usual_observation(self, observation: pb.Observation, config: StreamConfig):
        """`_observation` in one pass for what nearly every message is (tensors of the exact shape,
        every value finite and within bound), else None: the full check then names what is wrong.
        Arrays are float64, as the history keeps them."""
        card = config.card
        which = observation.WhichOneof("robot")
        if which is None:
            return None
        human, robot = observation.human, getattr(observation, which)
        joints, keypoints = len(card.human_joints), which == "robot_keypoints"
        if human.shape != [joints, 3] or robot.shape != ([len(card.robot_keypoints), 3] if keypoints else [self._dof(config)]):
            return None
        human_data, robot_data = human.data[:], robot.data[:]  # lists: numpy reads them twice as fast
        if len(human_data) != 3 * joints or len(robot_data) != math.prod(robot.shape):
            return None
        bound = self.service.settings.max_coordinate_m
        if keypoints:  # one reduction checks both (NaN fails it too)
            values = np.array(human_data + robot_data, dtype=np.float64)
            if not np.abs(values).max() <= bound:
                return None
            human_values, robot_values = values[: 3 * joints], values[3 * joints:]
        else:
            human_values, robot_values = np.array(human_data, np.float64), np.array(robot_data, np.float64)
            if not (np.abs(human_values).max() <= bound and np.isfinite(robot_values).all()):
                return None
        return observation.t, human_values.reshape(joints, 3), robot_values.reshape(tuple(robot.shape)), ROBOT_KINDS[which]

    def _observed(self, index: int, t: float, field: str) -> None:
        """A new observation is in (``field``: where its time was sent): answer it now if it is due (at
        most ``max_rate_hz``)."""
        if not self.gate.due(t):
            return
        self.gate.mark(t)
        try:
            window = self.history.window()
        except InsufficientHistory as short:
            self._status(Code.STREAM_STATUS_INSUFFICIENT_HISTORY, field,
                         f"{short.have_s:.3f} s of history since the stream (re)started; the model needs "
                         f"{short.need_s:.3f} s ({self.history.frames} frames at {self.history.rate_hz:g} Hz)",
                         index, t)
            return
        if self.candidates is None:
            self._status(Code.STREAM_STATUS_NO_CANDIDATES, "candidate_set",
                         "a forecast is due but no candidate set has been sent", index, t)
            return
        if self.slot.put(_Job(index, window, self.config, self.candidates)):
            self.metrics.skipped.inc()

    def _history_for(self, config: StreamConfig) -> History:
        return History.for_card(config.card, self._dof(config), config.max_gap_s)

    def _dof(self, config: StreamConfig) -> int:
        """How many joint angles an observation of the stream's robot carries."""
        return self.service.robot.description(config.robot).dof

    # --- the responder ----------------------------------------------------------------------------

    async def responses(self, reader: asyncio.Task) -> AsyncIterator[pb.StreamResponse]:
        """Statuses first, then the newest due forecast; ends once the reader is done and all is sent."""
        while not self.closing:
            if self.outbox:
                response = self.outbox.popleft()
                self._room.set()
                yield response
                continue
            if self.slot:
                job, skipped = self.slot.take()
                yield await self._forecast(job, skipped)
                continue
            if reader.done():
                reader.result()  # a failed reader fails the call
                return
            self._wake.clear()
            await self._wake.wait()

    async def _forecast(self, job: _Job, skipped: int) -> pb.StreamResponse:
        config, window, candidates, t = job.config, job.window, job.candidates, job.window.t
        try:
            result = await self.service.forecast_window(
                config.model, config.version, window.human, window.robot_kind, window.robot,
                candidates.ids, candidates.keypoints, config.base_pose, protocol="grpc",
                goals=candidates.goals, robot=config.robot, safety_margin_m=config.safety_margin_m,
                candidates_field=CANDIDATES_FIELD, filled_points=window.filled_points,
            )
        except ServiceError as error:
            return self._error_response(error, job.index, t, skipped)
        except Exception:
            log.exception("stream forecast failed")
            return self._response(Code.STREAM_STATUS_INTERNAL, "", "internal error", job.index, t, skipped)
        self.metrics.responses.labels("ok").inc()
        return pb.StreamResponse(
            status=pb.StreamStatus(code=Code.STREAM_STATUS_OK),
            message_index=job.index,
            observation_t=t,
            skipped=skipped,
            forecast=convert.result_to_response(result),
        )

    # --- statuses ---------------------------------------------------------------------------------

    def _status(self, code: int, field: str, message: str, index: int, t: float) -> None:
        self.outbox.append(self._response(code, field, message, index, t))

    def _error_status(self, error: ServiceError, index: int, t: float) -> None:
        self.outbox.append(self._error_response(error, index, t))

    def _error_response(self, error: ServiceError, index: int, t: float, skipped: int = 0) -> pb.StreamResponse:
        code = Code.Value(f"STREAM_STATUS_{error.grpc_status}")
        if isinstance(error, InvalidInput):
            field, message = error.field, error.reason
        else:
            # Only the settings name a model, so an unknown one is always their fault.
            field = "settings.model" if isinstance(error, ModelNotFound) else ""
            message = error.message
        return self._response(code, field, message, index, t, skipped)

    def _response(self, code: int, field: str, message: str, index: int, t: float, skipped: int = 0) -> pb.StreamResponse:
        self.metrics.responses.labels(STATUS_LABELS[code]).inc()
        return pb.StreamResponse(
            status=pb.StreamStatus(code=code, field=field, message=message),
            message_index=index,
            observation_t=t,
            skipped=skipped,
        )
