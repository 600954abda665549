"""The forecasting service every protocol calls: resolve -> check -> execute -> score -> record.

Adapters decode their wire format into ``server.core.types`` and call ``forecast`` (a request),
``forecast_window`` (a stream's resampled history) or ``infer`` (KServe tensors); errors are the
``server.errors`` types, which carry their own codes. Lifecycle: ``await start()`` starts the
executor and loads and warms every model version off the event loop (``live`` meanwhile, ``ready``
only after); ``begin_shutdown()`` refuses new work; ``await close()`` finishes what is queued.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import threading
import time
from typing import Any, Mapping, Sequence

import numpy as np

from server.admission import Admission
from server.config import Settings
from server.core import lost_points
from server.core.checks import RequestChecks
from server.core.record import Recorder
from server.core.robot import RobotKinematics
from server.core.scoring import score
from server.core.tensors import check_tensors
from server.core.types import ArmGoals, ForecastQuery, ForecastRequest, ForecastResult, Timing
from server.core.warmup import warm_up
from server.errors import ModelNotFound, NotReady
from server.executor import Executor
from server.metrics import Metrics
from server.model_store import LoadState, ModelStore, ModelVersion, session_options
from server.stats import LatencyTracker

log = logging.getLogger("server.forecast")  # the name log readers filter on


class Forecaster:
    """Model store, executor, checks, kinematics and recording behind one object all protocols share."""

    def __init__(
        self,
        settings: Settings,
        *,
        store: ModelStore | None = None,
        executor: Executor | None = None,
        metrics: Metrics | None = None,
        stats: LatencyTracker | None = None,
    ):
        self.settings = settings
        self.store = store or ModelStore(
            settings.model_store,
            options_factory=functools.partial(session_options, settings.ort_intra_threads, settings.ort_inter_threads),
        )
        self.metrics = metrics or Metrics()
        self.executor = executor or Executor(
            workers=settings.workers,
            max_queue=settings.max_queue,
            retry_after_s=settings.retry_after_s,
            max_batch=settings.batch_max_rows,
            batch_delay_s=settings.batch_max_delay_us / 1e6,
            on_batch=self.metrics.observe_batch,
        )
        # One count of inference requests in progress for HTTP and gRPC (``server.admission``).
        self.admission = Admission(self.executor, settings.inflight_limit)
        # HTTP requests alone in the process compute on the loop (``Executor.run``). Not gRPC calls:
        # grpc.aio hands them to the application one at a time, through its poller thread, so a call
        # cannot see the ones arriving behind it, and calls would be served one by one on the loop.
        self._alone = self.admission.alone if settings.inline_when_alone else None
        self.stats = stats or LatencyTracker(settings.stats_window_s, settings.stats_window_requests)
        self.recorder = Recorder(self.metrics, self.stats)
        self.robot = RobotKinematics(settings.robot, settings.max_coordinate_m, settings.robot_paths)
        self.checks = RequestChecks(settings, self.robot)
        self.started_at = time.time()
        self._loaded = threading.Event()
        self._draining = False
        self.metrics.bind(
            queue_depth=lambda: self.executor.queue_depth,
            in_flight=lambda: self.executor.in_flight,
            ready=lambda: self.ready,
        )
        self.store.add_listener(self.metrics.set_model_state)

    # --- lifecycle -----------------------------------------------------------------------------------

    async def start(self) -> None:
        """Start the workers, then load and warm every model version off the event loop."""
        self.executor.start()
        await asyncio.to_thread(self.load_models)

    def load_models(self) -> None:
        """Discover, check, load and warm up every version (blocking). Broken versions are skipped."""
        try:
            for entry in self.store.discover():
                if entry.state is LoadState.LOADING and self.store.load(entry):
                    warm_up(entry, self.settings.max_candidates, self.settings.warmup_runs, self.robot)
            if self.settings.warmup_delay_s:
                time.sleep(self.settings.warmup_delay_s)
            for entry in self.store.versions():
                if entry.state is LoadState.WARMING:
                    entry.set_state(LoadState.READY)
        finally:
            self._loaded.set()
        ready = [f"{e.name}/{e.version}" for e in self.store.versions() if e.ready]
        failed = [f"{e.name}/{e.version}" for e in self.store.versions() if e.state is LoadState.FAILED]
        log.info("models ready: %s%s", ", ".join(ready) or "none", f"; refused: {', '.join(failed)}" if failed else "")
        if not any(e.name == self.settings.default_model and e.ready for e in self.store.versions()):
            log.warning("default model %r has no ready version", self.settings.default_model)

    @property
    def live(self) -> bool:
        return not self.executor.closed

    @property
    def loaded(self) -> bool:
        """Loading and warm-up have finished (whatever their outcome)."""
        return self._loaded.is_set()

    @property
    def draining(self) -> bool:
        return self._draining

    @property
    def ready(self) -> bool:
        """Warm, not shutting down, and at least one model version ready."""
        return self._loaded.is_set() and not self._draining and any(e.ready for e in self.store.versions())

    def begin_shutdown(self) -> None:
        """Unready at once (safe to call from a signal handler); new requests get NotReady."""
        self._draining = True

    async def close(self, timeout: float | None = None) -> bool:
        """Finish queued and running work and stop the workers."""
        self._draining = True
        return await asyncio.to_thread(self.executor.close, timeout)

    # --- model versions --------------------------------------------------------------------------------

    def resolve(
        self, name: str | None = None, version: int | str | None = None, *, serving: bool = True,
        failed_card: bool = False,
    ) -> ModelVersion:
        """The model version a request names (default model, latest ready version when omitted).

        ``serving``: a version that takes requests now (NotReady while loading, warming or shutting
        down). Otherwise the version whose card describes the model (metadata): the one named, else
        the latest ready, else the latest; NotReady only until its card is read.
        Unknown names and versions, and versions that failed to load: ModelNotFound; with
        ``failed_card`` (KServe metadata), a failed version whose card was read is described.
        """
        name = name or self.settings.default_model
        if serving:
            if self._draining:
                raise NotReady("server is shutting down")
            if not self._loaded.is_set() and not any(e.ready for e in self.store.versions(name)):
                raise NotReady(f"model {name!r} is still loading")
        entry = self.store.get(name, version, ready_only=False)
        if entry.state is LoadState.FAILED and (serving or not failed_card or entry.card is None):
            raise ModelNotFound(f"model {name!r} version {entry.version} failed to load: {entry.reason}")
        if (serving and entry.state in (LoadState.LOADING, LoadState.WARMING)) or entry.card is None:
            raise NotReady(f"model {name!r} version {entry.version} is {entry.state.value}")
        return entry

    # --- forecasts ---------------------------------------------------------------------------------------

    async def forecast(
        self, query: ForecastQuery, *, protocol: str, received: float | None = None, model: ModelVersion | None = None
    ) -> ForecastResult:
        """Check, run and score one request, recording its outcome whatever it is.

        ``model`` skips the lookup when the adapter already resolved ``query.model``/``query.version``.
        """
        received = time.monotonic() if received is None else received
        try:
            model = model or self.resolve(query.model, query.version)
            request = self.checks.request(query, model, received)
        except BaseException as error:
            self.recorder.failure(error, protocol, received, model)
            raise
        return await self._run(request, protocol, received)

    async def forecast_window(
        self,
        name: str | None,
        version: int | None,
        human_history: np.ndarray,
        robot_kind: str,
        robot_history: np.ndarray,
        candidate_ids: list[str],
        candidates: np.ndarray,
        base_pose=None,
        *,
        protocol: str,
        goals: ArmGoals | None = None,
        robot: str | None = None,
        safety_margin_m: float | None = None,
        candidates_field: str = "candidates",
        filled_points: int = 0,
    ) -> ForecastResult:
        """``forecast`` for arrays already checked, as a stream holds them: a history resampled from
        checked observations ([T, J, 3]; robot [T, P, 3] keypoints or [T, D] joint positions), after
        ``filled_points`` lost points were filled (``History.window``), and candidates checked on
        arrival ([K, P, 3] float32, and ``goals``, what they say of the arm's joints). Only the
        kinematics' output is checked here; ``base_pose`` as ``RequestChecks.base_pose`` returns it
        (None: the server's default); ``robot`` a known name (None: the server's default)."""
        received = time.monotonic()
        model = None
        try:
            model = self.resolve(name, version)
            robot = robot or self.robot.robot
            pose = self.checks.default_base_pose if base_pose is None else base_pose
            arm = None
            # the stream filled its lost points before resampling; what is still lost was lost all along
            human_history, _ = lost_points.fill(
                human_history, "observation.human", model.card.human_joints, frames="observation of the model's window")
            if robot_kind == "joint_positions":
                keypoints = self.robot.from_joints(
                    robot_history, model.card, pose, "robot_history.joint_positions", robot=robot
                )
                arm = self.checks.arm_state(model.card, robot_history[-1], goals, pose, robot, candidates_field)
            else:
                keypoints = np.ascontiguousarray(robot_history, dtype=np.float32)
            deadline_s = self.settings.default_deadline_s
            request = ForecastRequest(
                model=model,
                human_history=np.ascontiguousarray(human_history, dtype=np.float32),
                robot_history=keypoints,
                candidates=candidates,
                candidate_ids=candidate_ids,
                deadline=None if deadline_s is None else received + deadline_s,
                arm=arm,
                safety_margin_m=safety_margin_m,
                robot=robot,
                filled_points=filled_points,
            )
        except BaseException as error:
            self.recorder.failure(error, protocol, received, model)
            raise
        return await self._run(request, protocol, received)

    async def _run(self, request: ForecastRequest, protocol: str, received: float) -> ForecastResult:
        try:
            alone = self._alone if protocol == "http" else None
            execution = await self.executor.run(request.model, request.feeds(), deadline=request.deadline, alone=alone)
            result = score(request, execution.outputs["human_future"][0], execution.queue_s, execution.compute_s, received)
        except BaseException as error:
            self.recorder.failure(error, protocol, received, request.model)
            raise
        timing = result.timing
        self.recorder.success(
            request.model, protocol, timing.total_ms / 1e3, execution.queue_s, execution.compute_s,
            len(request.candidate_ids), request.filled_points,
        )
        return result

    # --- KServe tensors ------------------------------------------------------------------------------------

    async def infer(
        self,
        name: str | None,
        version: Any,
        tensors: Mapping[str, np.ndarray],
        *,
        protocol: str,
        outputs: Sequence[str] | None = None,
        deadline_s: float | None = None,
        received: float | None = None,
    ) -> tuple[ModelVersion, dict[str, np.ndarray], Timing]:
        """Run the graph on raw tensors (the KServe v2 infer call), recording the outcome.

        ``tensors`` maps the card's input names to arrays of its dtype ([B, ...], batch-first);
        ``outputs`` lists requested output names (checked before computing).
        """
        received = time.monotonic() if received is None else received
        model = None
        try:
            model = self.resolve(name, version)
            feeds = check_tensors(model.card, tensors, outputs, self.settings)
            deadline_s = self.settings.default_deadline_s if deadline_s is None else deadline_s
            deadline = None if deadline_s is None else received + deadline_s
            alone = self._alone if protocol == "http" else None
            execution = await self.executor.run(model, feeds, deadline=deadline, alone=alone)
        except BaseException as error:
            self.recorder.failure(error, protocol, received, model)
            raise
        total = time.monotonic() - received
        candidates = feeds["candidates"]
        k = int(candidates.shape[0] * candidates.shape[1])
        self.recorder.success(model, protocol, total, execution.queue_s, execution.compute_s, k)
        return model, execution.outputs, Timing(execution.queue_s * 1e3, execution.compute_s * 1e3, total * 1e3)

    def record_failure(
        self, error: BaseException, protocol: str, received: float, model: ModelVersion | None = None
    ) -> None:
        """Count a request that failed before reaching this service (e.g. a body that is not JSON)."""
        self.recorder.failure(error, protocol, received, model)
