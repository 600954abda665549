"""The forecasting service: the domain logic every protocol calls, and the runtime's lifecycle.

A protocol adapter (HTTP in ``server.http``, gRPC in ``server.grpc_api``) does three things only: decode
its wire format into plain Python/numpy values, call one method here, encode the answer. Everything
else (model lookup, validation, kinematics, queueing, deadlines, clearance, ranking, metrics and
statistics) happens here, the same for every protocol.

The calls, for an asyncio server (HTTP, ``grpc.aio``)::

    result = await service.forecast(document, protocol="grpc")          # -> ForecastResult
    model, outputs, timing = await service.infer(name, version, tensors, protocol="grpc")

(A thread-pool server would call ``Executor.run_blocking`` the same way; none is shipped.)
``document`` is the ``/v1/forecast`` request as a mapping (see ``parse``); values may be nested
lists or numpy arrays of the documented shapes. Errors are the exceptions of ``server.errors``
(``InvalidInput`` carries ``field`` and ``reason``); ``error_code(exc)`` names them for metrics and
``ForecastResult.to_document()`` gives the ``/v1/forecast`` response body.

Lifecycle: ``await service.start()`` starts the executor and loads and warms every model version in
a worker thread (``live`` is true meanwhile, ``ready`` only after); ``begin_shutdown()`` makes the
service unready and refuse new work; ``await service.close()`` finishes what is queued.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import threading
import time
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from server import validation as v
from server.admission import Admission
from server.config import Settings
from server.errors import InvalidInput, ModelNotFound, NotReady, error_code
from server.executor import ExecutionResult, Executor
from server.metrics import Metrics
from server.model_store import LoadState, ModelCard, ModelStore, ModelVersion, session_options
from server.stats import LatencyTracker

log = logging.getLogger("server.forecast")

REQUEST_FIELDS = (
    "model",
    "version",
    "human_history",
    "robot_history",
    "robot_base_pose",
    "candidates",
    "deadline_ms",
)
ROBOT_HISTORY_KINDS = ("keypoints", "joint_positions")
CANDIDATE_KINDS = ("keypoints", "joint_positions", "ee_pose")
N_ARM_JOINTS = 7
MAX_DEADLINE_MS = 60_000.0


# --- values ---------------------------------------------------------------------------------------------


@dataclass
class ForecastRequest:
    """A validated forecast request: world-frame float32 arrays in the model card's layout."""

    model: ModelVersion
    human_history: np.ndarray  # [T, J, 3]
    robot_history: np.ndarray  # [T, P, 3] keypoints
    candidates: np.ndarray  # [K, P, 3] keypoints at t + horizon
    candidate_ids: list[str]
    deadline: float | None  # time.monotonic() seconds

    def feeds(self) -> dict[str, np.ndarray]:
        """The graph's inputs, batch of one."""
        return {
            "human_history": self.human_history[None],
            "robot_history": self.robot_history[None],
            "candidates": self.candidates[None],
        }


@dataclass
class Timing:
    queue_ms: float
    compute_ms: float
    total_ms: float

    def to_document(self) -> dict[str, float]:
        return {
            "queue": round(self.queue_ms, 3),
            "compute": round(self.compute_ms, 3),
            "total": round(self.total_ms, 3),
        }


@dataclass
class ForecastResult:
    """Forecasts per candidate, in request order, with their clearances and the ranking."""

    model: str
    version: int
    rate_hz: float
    joints: list[str]
    candidate_ids: list[str]
    human_future: np.ndarray  # [K, H, J, 3] float32
    min_clearance_m: np.ndarray  # [K]
    min_clearance_time_s: np.ndarray  # [K]
    ranking: list[str]  # candidate ids, safest (largest clearance) first
    timing: Timing

    def to_document(self) -> dict[str, Any]:
        """The ``/v1/forecast`` response; arrays stay numpy (serialise with orjson OPT_SERIALIZE_NUMPY)."""
        clearance = self.min_clearance_m.tolist()
        when = self.min_clearance_time_s.tolist()
        return {
            "model": self.model,
            "version": self.version,
            "rate_hz": self.rate_hz,
            "joints": self.joints,
            "forecasts": [
                {
                    "id": cid,
                    "human_future": self.human_future[k],
                    "min_clearance_m": clearance[k],
                    "min_clearance_time_s": when[k],
                }
                for k, cid in enumerate(self.candidate_ids)
            ],
            "ranking": self.ranking,
            "timing_ms": self.timing.to_document(),
        }


def clearance(
    human_future: np.ndarray, robot_last: np.ndarray, candidates: np.ndarray, rate_hz: float
) -> tuple[np.ndarray, np.ndarray]:
    """Smallest human-robot distance per candidate over the horizon, and when it happens.

    The robot moves linearly from its last observed keypoints ``robot_last`` [P, 3] to each candidate's
    keypoints [K, P, 3], reaching them at the last forecast frame; frame h (1-based) is h / rate_hz
    seconds from now. Distances are between every forecast joint and every robot keypoint.
    Returns (metres [K], seconds [K]).
    """
    k, horizon, joints = human_future.shape[:3]
    # Coordinate-major float32: each step is one pass over a contiguous [K*H, J] array, about twice as
    # fast as broadcasting over a trailing axis of 3 (float32 is exact to ~1e-7 m at these distances).
    human = np.ascontiguousarray(np.moveaxis(human_future.astype(np.float32, copy=False), -1, 0))
    human = human.reshape(3, k * horizon, joints)  # [3, K*H, J]
    start = robot_last.astype(np.float32)  # [P, 3]
    step = candidates.astype(np.float32) - start  # [K, P, 3]
    fraction = np.arange(1, horizon + 1, dtype=np.float32) / horizon  # [H]
    squared = None
    for p in range(start.shape[0]):
        robot = start[p][:, None, None] + step[:, p, :].T[:, :, None] * fraction  # [3, K, H]
        gaps = human - robot.reshape(3, k * horizon, 1)
        gaps *= gaps
        nearest = gaps.sum(axis=0).min(axis=1)  # [K*H]: the closest joint to keypoint p
        squared = nearest if squared is None else np.minimum(squared, nearest)
    squared = squared.reshape(k, horizon)
    frame = squared.argmin(axis=1)
    return np.sqrt(squared[np.arange(k), frame].astype(np.float64)), (frame + 1) / float(rate_hz)


def ranking(ids: Sequence[str], clearance_m: np.ndarray) -> list[str]:
    """Ids by clearance, largest first; ties keep request order."""
    order = np.argsort(-clearance_m, kind="stable")
    return [ids[i] for i in order]


def warmup_feeds(card: ModelCard, candidates: int, seed: int = 0) -> dict[str, np.ndarray]:
    """A plausible scene (a person 1 m in front of the robot) for warm-up runs."""
    rng = np.random.default_rng(seed)
    history, joints, keypoints = card.history_frames, len(card.human_joints), len(card.robot_keypoints)
    person = np.array([1.0, 0.0, 1.2]) + 0.2 * rng.standard_normal((1, joints, 3))
    human = person + 0.01 * np.cumsum(rng.standard_normal((history, joints, 3)), axis=0)
    robot = np.array([0.4, 0.0, 1.0]) + 0.05 * np.cumsum(rng.standard_normal((history, keypoints, 3)), axis=0)
    goals = robot[-1] + 0.2 * rng.standard_normal((candidates, keypoints, 3))
    return {
        "human_history": human[None].astype(np.float32),
        "robot_history": robot[None].astype(np.float32),
        "candidates": goals[None].astype(np.float32),
    }


# --- the service ------------------------------------------------------------------------------------------


class ForecastService:
    """Model store + executor + kinematics + metrics behind one object that every protocol shares."""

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
        self.started_at = time.time()
        self._loaded = threading.Event()
        self._draining = False
        self._kinematics: dict[tuple, Any] = {}
        self._kinematics_lock = threading.Lock()
        self._default_base_pose = None
        if settings.robot_base_pose is not None:
            pose = np.asarray(settings.robot_base_pose, dtype=np.float64)
            self._default_base_pose = (pose[:3], pose[3:])
        self.metrics.bind(
            queue_depth=lambda: self.executor.queue_depth,
            in_flight=lambda: self.executor.in_flight,
            ready=lambda: self.ready,
        )
        self.store.add_listener(self.metrics.set_model_state)

    # --- lifecycle ---------------------------------------------------------------------------------------

    async def start(self) -> None:
        """Start the workers, then load and warm every model version off the event loop."""
        self.executor.start()
        await asyncio.to_thread(self.load_models)

    def load_models(self) -> None:
        """Discover, check, load and warm up every version (blocking). Broken versions are skipped."""
        try:
            for entry in self.store.discover():
                if entry.state is not LoadState.LOADING:
                    continue
                if self.store.load(entry):
                    self._warm_up(entry)
            self._prepare_kinematics()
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

    def _prepare_kinematics(self) -> None:
        """Build the arm model now rather than on the first joint-space request."""
        for entry in self.store.versions():
            if entry.state is LoadState.WARMING:
                try:
                    self.kinematics(entry.card, "robot_history")
                except InvalidInput as error:
                    log.warning("joint and pose inputs unavailable for %s: %s", entry.name, error.reason)

    def _warm_up(self, entry: ModelVersion) -> None:
        """A few runs at K=1 and K=max so first requests do not pay for allocations and kernel choice."""
        started = time.perf_counter()
        try:
            for k in sorted({1, self.settings.max_candidates}):
                feeds = warmup_feeds(entry.card, k)
                for _ in range(self.settings.warmup_runs):
                    entry.run(feeds)
        except Exception as error:
            log.error("model %s version %d failed its warm-up: %s", entry.name, entry.version, error)
            entry.set_state(LoadState.FAILED, f"warm-up failed: {error}")
            return
        log.info(
            "model %s version %d warmed up in %.0f ms", entry.name, entry.version, (time.perf_counter() - started) * 1e3
        )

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

    # --- model lookup --------------------------------------------------------------------------------------

    def resolve(self, name: str | None = None, version: int | str | None = None) -> ModelVersion:
        """The ready model version a request names (default model, latest version when omitted).

        Unknown names and versions, and failed versions: ``ModelNotFound``. A version still loading
        or warming, or a server shutting down: ``NotReady``.
        """
        if self._draining:
            raise NotReady("server is shutting down")
        if name is None or name == "":
            name = self.settings.default_model
        if not self._loaded.is_set() and not any(e.ready for e in self.store.versions(name)):
            raise NotReady(f"model {name!r} is still loading")
        entry = self.store.get(name, version, ready_only=False)
        if entry.state in (LoadState.LOADING, LoadState.WARMING):
            raise NotReady(f"model {name!r} version {entry.version} is {entry.state.value}")
        if entry.state is LoadState.FAILED:
            raise ModelNotFound(f"model {name!r} version {entry.version} failed to load: {entry.reason}")
        return entry

    def describe(self, name: str | None = None) -> list[dict[str, Any]]:
        """Model listings for ``/v1/models``: versions, states and public cards."""
        names = [name] if name is not None else self.store.names()
        out = []
        for model_name in names:
            entries = self.store.versions(model_name)
            if not entries:
                raise ModelNotFound(f"unknown model {model_name!r}; known: {', '.join(self.store.names()) or 'none'}")
            ready = [e.version for e in entries if e.ready]
            out.append(
                {
                    "name": model_name,
                    "latest": ready[-1] if ready else None,
                    "default": model_name == self.settings.default_model,
                    "versions": [
                        {
                            "version": e.version,
                            "state": e.state.value,
                            "reason": e.reason,
                            "card": e.card.public() if e.card is not None else None,
                        }
                        for e in entries
                    ],
                }
            )
        return out

    # --- /v1/forecast --------------------------------------------------------------------------------------

    def parse(
        self, document: Any, *, received: float | None = None, model: ModelVersion | None = None
    ) -> ForecastRequest:
        """Validate a forecast request document into arrays (see the HTTP schema for its layout).

        ``model`` skips the lookup when the caller already did ``request_model(document)``.
        Raises InvalidInput naming the field, ModelNotFound or NotReady. Pure: changes no state.
        """
        received = time.monotonic() if received is None else received
        model = self.request_model(document) if model is None else model
        v.obj(document, "", allowed=REQUEST_FIELDS, required=("human_history", "robot_history", "candidates"))
        card = model.card
        bound = self.settings.max_coordinate_m
        history, joints = card.history_frames, len(card.human_joints)

        deadline_ms = document.get("deadline_ms")
        if deadline_ms is None:
            deadline_s = self.settings.default_deadline_s
        else:
            deadline_s = v.positive_number(deadline_ms, "deadline_ms", maximum=MAX_DEADLINE_MS) / 1000.0

        human = v.array(
            document["human_history"],
            (history, joints, 3),
            "human_history",
            names=("frames", "joints", "coordinates (x, y, z)"),
            bound=bound,
        )
        base_pose = self._base_pose(document.get("robot_base_pose"))
        robot = self._robot_history(document["robot_history"], card, base_pose)
        ids, goals = self._candidates(document["candidates"], card, base_pose)
        return ForecastRequest(
            model=model,
            human_history=human,
            robot_history=robot,
            candidates=goals,
            candidate_ids=ids,
            deadline=None if deadline_s is None else received + deadline_s,
        )

    def request_model(self, document: Any) -> ModelVersion:
        """The model version a request document names (its ``model`` and ``version`` fields)."""
        if not isinstance(document, Mapping):
            raise InvalidInput("body", f"must be a JSON object, got {v.describe(document)}")
        name, version = document.get("model"), document.get("version")
        if name is not None and not isinstance(name, str):
            raise InvalidInput("model", f"must be a model name (a string), got {v.describe(name)}")
        if version is not None and not (
            (isinstance(version, int) and not isinstance(version, bool) and version >= 1)
            or (isinstance(version, str) and (version.isdigit() or version == "latest"))
        ):
            raise InvalidInput("version", f'must be a positive integer or "latest", got {version!r}')
        return self.resolve(name, version)

    def _base_pose(self, value: Any):
        if value is None:
            return self._default_base_pose
        return v.pose(value, "robot_base_pose", bound=self.settings.max_coordinate_m)

    def kinematics(self, card: ModelCard, field: str):
        """The arm's forward kinematics for this card's keypoints; InvalidInput if unavailable."""
        offsets = card.keypoint_offsets_m
        key = (self.settings.robot, offsets)
        with self._kinematics_lock:
            kinematics = self._kinematics.get(key)
            if kinematics is None:
                try:
                    from server.kinematics import FrankaKinematics
                except ImportError as error:  # pinocchio missing: keypoint inputs still work
                    raise InvalidInput(field, f"not supported by this server (no kinematics: {error})") from None
                if len(card.robot_keypoints) != 2 or offsets is None:
                    raise InvalidInput(
                        field, f"not supported for model {card.name!r}: its card gives no keypoint offsets"
                    )
                kinematics = FrankaKinematics(self.settings.robot, keypoint_offsets_m=offsets)
                self._kinematics[key] = kinematics
        return kinematics

    def _bounded(self, keypoints: np.ndarray, field: str) -> np.ndarray:
        """Kinematics outputs obey the same coordinate bound as keypoints given directly."""
        bound = self.settings.max_coordinate_m
        if not np.all(np.abs(keypoints) <= bound):
            raise InvalidInput(
                field, f"puts the robot beyond the {bound:g} m bound on coordinates (check robot_base_pose)"
            )
        return np.ascontiguousarray(keypoints, dtype=np.float32)

    def _robot_history(self, value: Any, card: ModelCard, base_pose) -> np.ndarray:
        history, keypoints = card.history_frames, len(card.robot_keypoints)
        v.obj(value, "robot_history", allowed=ROBOT_HISTORY_KINDS)
        kind = v.one_of(value, "robot_history", ROBOT_HISTORY_KINDS)
        field = f"robot_history.{kind}"
        if kind == "keypoints":
            return v.array(
                value["keypoints"],
                (history, keypoints, 3),
                field,
                names=("frames", "keypoints", "coordinates (x, y, z)"),
                bound=self.settings.max_coordinate_m,
            )
        q = v.array(
            value["joint_positions"],
            (history, N_ARM_JOINTS),
            field,
            names=("frames", "joint positions (rad)"),
            dtype=np.float64,
        )
        return self._keypoints_from_joints(q, card, base_pose, field)

    def _keypoints_from_joints(self, q: np.ndarray, card: ModelCard, base_pose, field: str) -> np.ndarray:
        """[T, 7] joint positions (checked) -> [T, P, 3] keypoints in the world frame, bounded."""
        points = self.kinematics(card, field).keypoints_from_joints(q, base_pose, field=field, base_field="robot_base_pose")
        return self._bounded(points, field)

    def _candidates(self, value: Any, card: ModelCard, base_pose) -> tuple[list[str], np.ndarray]:
        keypoints = len(card.robot_keypoints)
        limit = self.settings.max_candidates
        if not isinstance(value, (list, tuple)):
            raise InvalidInput("candidates", f"must be a list of candidate objects, got {v.describe(value)}")
        if not value:
            raise InvalidInput("candidates", "must hold at least one candidate")
        if len(value) > limit:
            raise InvalidInput("candidates", f"holds {len(value)} candidates; this server takes at most {limit}")
        ids: list[str] = []
        seen: dict[str, int] = {}
        groups: dict[str, list[int]] = {kind: [] for kind in CANDIDATE_KINDS}
        for i, candidate in enumerate(value):
            field = f"candidates[{i}]"
            cid = candidate.get("id") if type(candidate) is dict and len(candidate) == 2 else None
            common = type(cid) is str and 0 < len(cid) <= v.MAX_ID_LENGTH and candidate.get("keypoints") is not None
            if not common:  # the usual {"id", "keypoints"} candidate needs none of these checks
                v.obj(candidate, field, allowed=("id", *CANDIDATE_KINDS), required=("id",))
                cid = v.identifier(candidate["id"], f"{field}.id")
            if cid in seen:
                raise InvalidInput(f"{field}.id", f"duplicate id {cid!r} (also candidates[{seen[cid]}].id)")
            seen[cid] = i
            ids.append(cid)
            groups["keypoints" if common else v.one_of(candidate, field, CANDIDATE_KINDS)].append(i)

        out = np.empty((len(value), keypoints, 3), dtype=np.float32)
        bound = self.settings.max_coordinate_m
        names = ("keypoints", "coordinates (x, y, z)")
        if groups["keypoints"]:
            rows = groups["keypoints"]

            def one(i: int) -> np.ndarray:
                return v.array(
                    value[i]["keypoints"], (keypoints, 3), f"candidates[{i}].keypoints", names=names, bound=bound
                )

            out[rows] = _all_or_first_error(
                lambda: v.array([value[i]["keypoints"] for i in rows], (len(rows), keypoints, 3), "", bound=bound),
                rows,
                one,
            )
        if groups["joint_positions"]:
            rows = groups["joint_positions"]
            kinematics = self.kinematics(card, f"candidates[{rows[0]}].joint_positions")

            def one(i: int) -> np.ndarray:
                field = f"candidates[{i}].joint_positions"
                q = v.array(
                    value[i]["joint_positions"],
                    (N_ARM_JOINTS,),
                    field,
                    names=("joint positions (rad)",),
                    dtype=np.float64,
                )
                points = kinematics.keypoints_from_joints(q, base_pose, field=field, base_field="robot_base_pose")
                return self._bounded(points[0], field)

            def batch() -> np.ndarray:
                q = v.array(
                    [value[i]["joint_positions"] for i in rows], (len(rows), N_ARM_JOINTS), "", dtype=np.float64
                )
                return self._bounded(kinematics.keypoints_from_joints(q, base_pose), "")

            out[rows] = _all_or_first_error(batch, rows, one)
        if groups["ee_pose"]:
            rows = groups["ee_pose"]
            kinematics = self.kinematics(card, f"candidates[{rows[0]}].ee_pose")
            poses = [v.pose(value[i]["ee_pose"], f"candidates[{i}].ee_pose", bound=bound) for i in rows]
            points = kinematics.keypoints_from_ee_pose(
                np.stack([p for p, _ in poses]), np.stack([q for _, q in poses]), base_pose, field="candidates.ee_pose"
            )
            for row, i in enumerate(rows):
                out[i] = self._bounded(points[row], f"candidates[{i}].ee_pose")
        return ids, out

    async def forecast(self, document: Any, *, protocol: str, received: float | None = None) -> ForecastResult:
        """Parse, run and score one request, recording its metrics whatever the outcome."""
        received = time.monotonic() if received is None else received
        model = None
        try:
            model = self.request_model(document)
            request = self.parse(document, received=received, model=model)
        except BaseException as error:
            self._record_failure(error, model, protocol, received)
            raise
        return await self._compute(request, protocol, received)

    async def forecast_checked(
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
    ) -> ForecastResult:
        """``forecast`` for arrays already checked, as a stream holds them: a history resampled from
        checked observations ([T, J, 3]; robot [T, P, 3] keypoints or [T, 7] joint positions) and
        candidates parsed on arrival ([K, P, 3] float32). Only the kinematics' output is checked again;
        ``base_pose`` as ``v.pose`` returns it (None: the server's default)."""
        received = time.monotonic()
        model = None
        try:
            model = self.resolve(name, version)
            if robot_kind == "joint_positions":
                pose = self._default_base_pose if base_pose is None else base_pose
                robot = self._keypoints_from_joints(robot_history, model.card, pose, "robot_history.joint_positions")
            else:
                robot = np.ascontiguousarray(robot_history, dtype=np.float32)
            deadline_s = self.settings.default_deadline_s
            request = ForecastRequest(
                model=model,
                human_history=np.ascontiguousarray(human_history, dtype=np.float32),
                robot_history=robot,
                candidates=candidates,
                candidate_ids=candidate_ids,
                deadline=None if deadline_s is None else received + deadline_s,
            )
        except BaseException as error:
            self._record_failure(error, model, protocol, received)
            raise
        return await self._compute(request, protocol, received)

    async def _compute(self, request: ForecastRequest, protocol: str, received: float) -> ForecastResult:
        try:
            alone = self._alone if protocol == "http" else None
            execution = await self.executor.run(request.model, request.feeds(), deadline=request.deadline, alone=alone)
            result = self._finish(request, execution, received)
        except BaseException as error:
            self._record_failure(error, request.model, protocol, received)
            raise
        self._record_success(result, execution, protocol)
        return result

    def _finish(self, request: ForecastRequest, execution: ExecutionResult, received: float) -> ForecastResult:
        card = request.model.card
        future = execution.outputs["human_future"][0]  # [K, H, J, 3]
        distance, when = clearance(future, request.robot_history[-1], request.candidates, card.rate_hz)
        return ForecastResult(
            model=request.model.name,
            version=request.model.version,
            rate_hz=card.rate_hz,
            joints=card.human_joints,
            candidate_ids=request.candidate_ids,
            human_future=np.ascontiguousarray(future),
            min_clearance_m=distance,
            min_clearance_time_s=when,
            ranking=ranking(request.candidate_ids, distance),
            timing=Timing(
                queue_ms=execution.queue_s * 1e3,
                compute_ms=execution.compute_s * 1e3,
                total_ms=(time.monotonic() - received) * 1e3,
            ),
        )

    # --- KServe v2 tensors ------------------------------------------------------------------------------

    def check_tensors(
        self, model: ModelVersion, tensors: Mapping[str, np.ndarray], outputs: Sequence[str] | None = None
    ) -> dict[str, np.ndarray]:
        """KServe inputs checked against the card: every declared input, types, shapes, batch, K, values;
        and the requested output names, if any."""
        card = model.card
        declared = {spec.name: spec for spec in card.inputs}
        known_outputs = [spec.name for spec in card.outputs]
        for i, name in enumerate(outputs or ()):
            if name not in known_outputs:
                raise InvalidInput(
                    f"outputs[{i}].name", f"unknown output {name!r}; the model has {', '.join(known_outputs)}"
                )
        for name in tensors:
            if name not in declared:
                raise InvalidInput(f"inputs.{name}", f"unknown input; model {card.name!r} takes {', '.join(declared)}")
        batch = None
        feeds = {}
        for spec in card.inputs:
            field = f"inputs.{spec.name}"
            if spec.name not in tensors:
                raise InvalidInput(field, f"is required (shape {list(spec.shape)}, {spec.datatype})")
            tensor = np.asarray(tensors[spec.name])
            if tensor.dtype != spec.dtype:
                raise InvalidInput(f"{field}.datatype", f"is {tensor.dtype}, the model takes {spec.datatype}")
            shape = tuple(tensor.shape)
            if len(shape) != len(spec.shape) or any(d != -1 and d != n for d, n in zip(spec.shape, shape)):
                raise InvalidInput(f"{field}.shape", f"is {list(shape)}, the model takes {list(spec.shape)}")
            if batch is None:
                batch = shape[0]
            elif shape[0] != batch:
                raise InvalidInput(f"{field}.shape", f"has batch {shape[0]}, other inputs have {batch}")
            if spec.name == "candidates" and not 1 <= shape[1] <= self.settings.max_candidates:
                raise InvalidInput(
                    f"{field}.shape", f"has {shape[1]} candidates; 1 to {self.settings.max_candidates} allowed"
                )
            feeds[spec.name] = v.array(tensor, shape, field, bound=self.settings.max_coordinate_m)
        if not 1 <= batch <= self.settings.max_batch:
            raise InvalidInput("inputs", f"batch of {batch}; 1 to {self.settings.max_batch} allowed")
        return feeds

    async def infer(
        self,
        name: str,
        version: Any,
        tensors: Mapping[str, np.ndarray],
        *,
        protocol: str,
        outputs: Sequence[str] | None = None,
        deadline_s: float | None = None,
        received: float | None = None,
    ) -> tuple[ModelVersion, dict[str, np.ndarray], Timing]:
        """Run the graph on raw tensors (the KServe v2 infer call); metrics recorded.

        ``tensors`` maps the card's input names to arrays of its dtype ([B, ...], batch-first);
        ``outputs`` lists requested output names (checked before computing). Returns the model
        version, every output, and timing.
        """
        received = time.monotonic() if received is None else received
        model = None
        try:
            model = self.resolve(name, version)
            feeds = self.check_tensors(model, tensors, outputs)
            deadline_s = self.settings.default_deadline_s if deadline_s is None else deadline_s
            deadline = None if deadline_s is None else received + deadline_s
            alone = self._alone if protocol == "http" else None
            execution = await self.executor.run(model, feeds, deadline=deadline, alone=alone)
        except BaseException as error:
            self._record_failure(error, model, protocol, received)
            raise
        return model, execution.outputs, self._record_tensor_success(model, feeds, execution, protocol, received)

    # --- recording ---------------------------------------------------------------------------------------

    def record_failure(
        self, error: BaseException, protocol: str, received: float, model: ModelVersion | None = None
    ) -> None:
        """Count a request that failed before reaching this service (e.g. a body that is not JSON)."""
        self._record_failure(error, model, protocol, received)

    def _record_failure(self, error: BaseException, model: ModelVersion | None, protocol: str, received: float) -> None:
        if isinstance(error, asyncio.CancelledError):
            code = "cancelled"
        else:
            code = error_code(error)
        name, version = (model.name, str(model.version)) if model is not None else ("", "")
        total = time.monotonic() - received
        self.metrics.observe_request(model=name, version=version, protocol=protocol, code=code, total_s=total)
        self.stats.record(model=name, version=version, protocol=protocol, ok=False, total_s=total)

    def _record_success(self, result: ForecastResult, execution: ExecutionResult, protocol: str) -> None:
        version = str(result.version)
        total = result.timing.total_ms / 1e3
        k = len(result.candidate_ids)
        self.metrics.observe_request(
            model=result.model,
            version=version,
            protocol=protocol,
            code="ok",
            total_s=total,
            queue_s=execution.queue_s,
            compute_s=execution.compute_s,
            candidates=k,
        )
        self.stats.record(
            model=result.model,
            version=version,
            protocol=protocol,
            ok=True,
            total_s=total,
            queue_s=execution.queue_s,
            compute_s=execution.compute_s,
            candidates=k,
        )

    def _record_tensor_success(
        self,
        model: ModelVersion,
        feeds: Mapping[str, np.ndarray],
        execution: ExecutionResult,
        protocol: str,
        received: float,
    ) -> Timing:
        total = time.monotonic() - received
        candidates = feeds["candidates"]
        k = int(candidates.shape[0] * candidates.shape[1])
        version = str(model.version)
        self.metrics.observe_request(
            model=model.name,
            version=version,
            protocol=protocol,
            code="ok",
            total_s=total,
            queue_s=execution.queue_s,
            compute_s=execution.compute_s,
            candidates=k,
        )
        self.stats.record(
            model=model.name,
            version=version,
            protocol=protocol,
            ok=True,
            total_s=total,
            queue_s=execution.queue_s,
            compute_s=execution.compute_s,
            candidates=k,
        )
        return Timing(execution.queue_s * 1e3, execution.compute_s * 1e3, total * 1e3)


def _all_or_first_error(batch, rows: Sequence[int], one) -> np.ndarray:
    """Check a group of candidates in one vectorised call; on failure, find the first bad one by itself."""
    try:
        return batch()
    except InvalidInput:
        for i in rows:
            one(i)
        raise
