"""The model store: ``<store>/<model>/<version>/{model.json, model.onnx}`` folders, checked and loaded.

The card (``model.json``) is the contract between training and serving. Before a version is served its
card is checked for the fields the server relies on, the graph's bytes are checked against the card's
sha256, and the graph's own inputs and outputs are checked against the card's tensors. A version that
fails any check is refused with one log line and a recorded reason; the other versions keep serving.
Only JSON and ONNX are read: nothing is ever unpickled.

Each version has a load state (loading, warming, ready, failed; unavailable once unloaded) that health
checks, ``/v1/models`` and the load-state metric report. "Latest" is the highest version that is ready.

Reloading (``server.reload``) never changes a serving version in place: it loads a fresh
``ModelVersion`` next to it (``candidate`` + ``load``), warms it, and ``install``s it in one step under
the store's lock; requests already holding the old version finish on the old session.
"""

from __future__ import annotations

import enum
import hashlib
import logging
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Mapping

import numpy as np
import onnxruntime as ort
import orjson

from server.errors import ModelNotFound
from server.model_card import DATATYPES, CardError, ModelCard, TensorSpec, parse_card

log = logging.getLogger("server.model_store")

CARD_FILE = "model.json"
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")

class LoadState(str, enum.Enum):
    """Where a model version is in its life. Only READY versions take requests."""

    LOADING = "loading"
    WARMING = "warming"
    READY = "ready"
    FAILED = "failed"
    UNAVAILABLE = "unavailable"  # unloaded (by a repository call, or its folder went away)


@dataclass
class ModelVersion:
    """One ``<model>/<version>`` folder: its state, and once loaded its card and session.

    ``run(feeds)`` is what the executor calls: it takes arrays for the card's inputs (batch-first, so
    several requests can later share one call) and feeds the graph only the inputs it declares.
    """

    name: str
    version: int
    path: Path
    state: LoadState = LoadState.LOADING
    reason: str | None = None
    card: ModelCard | None = None
    session: ort.InferenceSession | None = None
    graph_inputs: tuple[str, ...] = ()
    output_names: tuple[str, ...] = ()
    loaded_at: float | None = None
    fingerprint: tuple = ()  # the folder's files (name, size, mtime) when it was last read
    _listeners: list[Callable[["ModelVersion"], None]] = field(default_factory=list, repr=False)

    @property
    def key(self) -> tuple[str, int]:
        return (self.name, self.version)

    @property
    def ready(self) -> bool:
        return self.state is LoadState.READY

    def run(self, feeds: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """One ONNX Runtime call (blocking; releases the GIL). Inputs the graph does not take are dropped."""
        outputs = self.session.run(self.output_names, {name: feeds[name] for name in self.graph_inputs})
        return dict(zip(self.output_names, outputs))

    def set_state(self, state: LoadState, reason: str | None = None) -> None:
        self.state = state
        self.reason = reason
        for listener in self._listeners:
            listener(self)


def session_options(intra_threads: int = 1, inter_threads: int = 1) -> ort.SessionOptions:
    """Session options with explicit thread counts (ORT's default takes every core per session)."""
    options = ort.SessionOptions()
    options.intra_op_num_threads = intra_threads
    options.inter_op_num_threads = inter_threads
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.log_severity_level = 3
    return options


def _check_graph_against_card(session: ort.InferenceSession, card: ModelCard) -> tuple[str, ...]:
    """The graph's own tensors must agree with the card. Returns the inputs the graph takes.

    Exporters drop inputs a graph does not use (a marginal model ignores the robot), so the graph may
    take fewer inputs than the card declares, never more; every output the card declares must exist.
    """
    declared_inputs = {s.name: s for s in card.inputs}
    graph_inputs = []
    for node in session.get_inputs():
        spec = declared_inputs.get(node.name)
        if spec is None:
            raise CardError(f"graph input {node.name!r} is not declared in the card")
        _compare(node, spec, "input")
        graph_inputs.append(node.name)
    graph_outputs = {node.name: node for node in session.get_outputs()}
    for spec in card.outputs:
        if spec.name not in graph_outputs:
            raise CardError(f"card output {spec.name!r} is not an output of the graph")
        _compare(graph_outputs[spec.name], spec, "output")
    return tuple(graph_inputs)


def _compare(node, spec: TensorSpec, kind: str) -> None:
    expected_type = DATATYPES[spec.datatype][1]
    if node.type != expected_type:
        raise CardError(f"graph {kind} {node.name!r} is {node.type}, the card says {spec.datatype}")
    if len(node.shape) != len(spec.shape):
        raise CardError(f"graph {kind} {node.name!r} has rank {len(node.shape)}, the card says {len(spec.shape)}")
    for axis, (actual, declared) in enumerate(zip(node.shape, spec.shape)):
        # The graph's axis is a number (fixed) or a name / None (dynamic).
        if isinstance(actual, int) and declared != -1 and actual != declared:
            raise CardError(f"graph {kind} {node.name!r} axis {axis} is {actual}, the card says {declared}")
        if isinstance(actual, int) and declared == -1 and actual > 0:
            raise CardError(f"graph {kind} {node.name!r} axis {axis} is fixed at {actual}, the card says dynamic")


# --- the store ---------------------------------------------------------------------------------------


class ModelStore:
    """All model versions under one root folder, their states and sessions.

    ``discover()`` lists the folders (state LOADING); ``load(version)`` checks and loads one (state
    WARMING on success, FAILED with a reason otherwise); the runtime warms it up and marks it READY.
    ``get(name, version)`` is the lookup every request makes. Thread-safe: loading runs in a worker
    thread while requests are served.
    """

    def __init__(
        self,
        root: Path,
        *,
        options_factory: Callable[[], ort.SessionOptions] = session_options,
        providers: Iterable[str] = ("CPUExecutionProvider",),
    ):
        self.root = Path(root)
        self._options_factory = options_factory
        self._providers = list(providers)
        self._versions: dict[tuple[str, int], ModelVersion] = {}
        self._unloaded: dict[tuple[str, int], ModelVersion] = {}
        # ``versions()`` answers, by model name (None: all), kept until the next change: every request
        # looks its model up, and sorting on each lookup was a measurable share of the event loop's time.
        self._listings: dict[str | None, tuple[ModelVersion, ...]] = {}
        self._lock = threading.Lock()
        self._listeners: list[Callable[[ModelVersion], None]] = []

    def add_listener(self, listener: Callable[[ModelVersion], None]) -> None:
        """``listener(version)`` is called on every state change (e.g. to update a metric)."""
        self._listeners.append(listener)
        for version in self.versions():
            version._listeners.append(listener)
            listener(version)

    # --- discovery and loading ----------------------------------------------------------------------

    def discover(self) -> list[ModelVersion]:
        """Register every ``<model>/<version>`` folder found; returns them, by name then version."""
        if not self.root.is_dir():
            log.error("model store %s does not exist or is not a folder", self.root)
            return []
        found = []
        for model_dir in sorted(p for p in self.root.iterdir() if p.is_dir() and not p.name.startswith(".")):
            if not _NAME_RE.match(model_dir.name):
                log.warning("model store: skipping %s: not a valid model name", model_dir)
                continue
            for version_dir in sorted(p for p in model_dir.iterdir() if p.is_dir()):
                if not version_dir.name.isdigit() or int(version_dir.name) < 1:
                    log.warning("model store: skipping %s: a version folder is a positive integer", version_dir)
                    continue
                key = (model_dir.name, int(version_dir.name))
                with self._lock:
                    entry = self._versions.get(key)
                    if entry is None:
                        entry = ModelVersion(name=key[0], version=key[1], path=version_dir)
                        entry._listeners.extend(self._listeners)
                        self._versions[key] = entry
                        self._listings.clear()
                found.append(entry)
        for entry in found:
            entry.set_state(entry.state, entry.reason)  # tell listeners about new entries
        return found

    def load(self, entry: ModelVersion) -> bool:
        """Check and load one version. True if it loaded; otherwise it is FAILED with a reason."""
        started = time.perf_counter()
        entry.fingerprint = fingerprint(entry.path)  # before reading: a change while loading shows up later
        try:
            card, session, graph_inputs = self._load(entry)
        except (CardError, OSError) as error:
            reason = str(error) or type(error).__name__
            log.error("model %s version %d refused: %s (%s)", entry.name, entry.version, reason, entry.path)
            entry.set_state(LoadState.FAILED, reason)
            return False
        except Exception as error:  # anything unforeseen still refuses only this version
            reason = f"{type(error).__name__}: {error}"
            log.error("model %s version %d refused: %s (%s)", entry.name, entry.version, reason, entry.path)
            entry.set_state(LoadState.FAILED, reason)
            return False
        entry.card = card
        entry.session = session
        entry.graph_inputs = graph_inputs
        entry.output_names = tuple(spec.name for spec in card.outputs)
        entry.loaded_at = time.time()
        unused = [s.name for s in card.inputs if s.name not in graph_inputs]
        log.info(
            "model %s version %d loaded in %.0f ms (variant %s%s)",
            entry.name,
            entry.version,
            (time.perf_counter() - started) * 1e3,
            card.variant,
            f"; graph ignores {', '.join(unused)}" if unused else "",
        )
        entry.set_state(LoadState.WARMING)
        return True

    def _load(self, entry: ModelVersion) -> tuple[ModelCard, ort.InferenceSession, tuple[str, ...]]:
        card_path = entry.path / CARD_FILE
        if not card_path.is_file():
            raise CardError(f"no {CARD_FILE}")
        try:
            document = orjson.loads(card_path.read_bytes())
        except orjson.JSONDecodeError as error:
            raise CardError(f"{CARD_FILE} is not valid JSON: {error}") from None
        card = parse_card(document, folder_name=entry.name, folder_version=entry.version)
        graph_path = entry.path / card.graph_file
        if not graph_path.is_file():
            raise CardError(f"graph file {card.graph_file} is missing")
        # Hash the very bytes the session is built from, so what runs is what was checked.
        graph_bytes = graph_path.read_bytes()
        digest = hashlib.sha256(graph_bytes).hexdigest()
        if digest != card.graph_sha256:
            raise CardError(f"graph sha256 {digest} does not match the card's {card.graph_sha256}")
        declared_bytes = card.document["graph"].get("bytes")
        if isinstance(declared_bytes, int) and declared_bytes != len(graph_bytes):
            raise CardError(f"graph is {len(graph_bytes)} bytes, the card says {declared_bytes}")
        try:
            session = ort.InferenceSession(graph_bytes, self._options_factory(), providers=self._providers)
        except Exception as error:
            raise CardError(f"ONNX Runtime cannot load the graph: {error}") from None
        graph_inputs = _check_graph_against_card(session, card)
        return card, session, graph_inputs

    # --- reloading -----------------------------------------------------------------------------------

    def folders(self, name: str | None = None) -> dict[tuple[str, int], Path]:
        """The ``<model>/<version>`` folders on disk now (of one model if ``name``), without registering."""
        found: dict[tuple[str, int], Path] = {}
        if not self.root.is_dir():
            return found
        try:
            models = [self.root / name] if name is not None else list(self.root.iterdir())
            for model_dir in models:
                if model_dir.name.startswith(".") or not _NAME_RE.match(model_dir.name) or not model_dir.is_dir():
                    continue
                for version_dir in model_dir.iterdir():
                    if version_dir.is_dir() and version_dir.name.isdigit() and int(version_dir.name) >= 1:
                        found[(model_dir.name, int(version_dir.name))] = version_dir
        except OSError as error:  # a folder vanished while being listed: report what was seen
            log.warning("model store: listing %s: %s", self.root, error)
        return dict(sorted(found.items()))

    def entry(self, name: str, version: int) -> ModelVersion | None:
        """The registered version (any state), or None."""
        with self._lock:
            return self._versions.get((name, version))

    def candidate(self, name: str, version: int, path: Path) -> ModelVersion:
        """A fresh, unregistered version to load and warm before it replaces anything."""
        return ModelVersion(name=name, version=version, path=path)

    def install(self, entry: ModelVersion) -> ModelVersion | None:
        """Make ``entry`` the registered version for its key, in one step; returns the one it replaced."""
        with self._lock:
            old = self._versions.get(entry.key)
            entry._listeners[:] = self._listeners
            self._versions[entry.key] = entry
            self._listings.clear()
            self._unloaded.pop(entry.key, None)
        entry.set_state(entry.state, entry.reason)
        return old

    def unload(self, name: str, version: int, reason: str = "unloaded") -> ModelVersion | None:
        """Stop serving a version: it leaves the lookup at once (requests holding it finish) and is
        remembered as unavailable for the repository index. Returns the version removed."""
        with self._lock:
            old = self._versions.pop((name, version), None)
            if old is None:
                return None
            self._listings.clear()
            record = ModelVersion(name=name, version=version, path=old.path, state=LoadState.UNAVAILABLE)
            record._listeners[:] = self._listeners
            self._unloaded[(name, version)] = record
        record.set_state(LoadState.UNAVAILABLE, reason)
        return old

    def forget(self, name: str, version: int) -> None:
        """Drop every record of a version whose folder is gone and that never served."""
        with self._lock:
            self._versions.pop((name, version), None)
            self._unloaded.pop((name, version), None)
            self._listings.clear()

    def unloaded(self) -> list[ModelVersion]:
        """Versions unloaded and not loaded again, by name then version."""
        with self._lock:
            return sorted(self._unloaded.values(), key=lambda v: v.key)

    # --- lookup -------------------------------------------------------------------------------------

    def versions(self, name: str | None = None) -> list[ModelVersion]:
        """Every known version (of one model if ``name``), by name then version."""
        with self._lock:
            listing = self._listings.get(name)
            if listing is None:
                entries = sorted(self._versions.values(), key=lambda v: v.key)
                listing = tuple(v for v in entries if name is None or v.name == name)
                if listing or name is None:  # names from requests that match nothing are not kept
                    self._listings[name] = listing
        return list(listing)

    def names(self) -> list[str]:
        return sorted({v.name for v in self.versions()})

    def get(self, name: str, version: int | str | None = None, *, ready_only: bool = True) -> ModelVersion:
        """The version to serve: an exact version, or the latest ready one. ModelNotFound otherwise.

        ``version`` may be an int, a decimal string, "", None or "latest".
        """
        entries = self.versions(name)
        if not entries:
            raise ModelNotFound(f"unknown model {name!r}; known: {', '.join(self.names()) or 'none'}")
        if version is None or version == "" or version == "latest":
            # The latest *ready* version, whatever newer ones are doing (a newer version that failed,
            # or is still loading, must not take the model out of service). With ``ready_only``
            # off and nothing ready, the latest version of any state, so the caller can say why.
            ready = [v for v in entries if v.ready]
            if ready:
                return ready[-1]
            if ready_only:
                states = ", ".join(f"{v.version}: {v.state.value}" for v in entries)
                raise ModelNotFound(f"model {name!r} has no ready version ({states})")
            return entries[-1]
        number = parse_version(version)
        for entry in entries:
            if entry.version == number:
                if ready_only and not entry.ready:
                    detail = f": {entry.reason}" if entry.reason else ""
                    raise ModelNotFound(f"model {name!r} version {number} is {entry.state.value}{detail}")
                return entry
        known = ", ".join(str(v.version) for v in entries)
        raise ModelNotFound(f"model {name!r} has no version {number}; versions: {known}")


def valid_model_name(name: object) -> bool:
    """A name a model folder may have (and so a name worth looking up)."""
    return isinstance(name, str) and _NAME_RE.fullmatch(name) is not None


def fingerprint(path: Path) -> tuple:
    """What a version folder holds now: (file name, size, mtime) of each file; () if it is gone."""
    try:
        return tuple(
            sorted((p.name, st.st_size, st.st_mtime_ns) for p in Path(path).iterdir() if p.is_file() for st in [p.stat()])
        )
    except OSError:
        return ()


def parse_version(version: int | str) -> int:
    """A version number from an int or a decimal string; ModelNotFound for anything else."""
    if isinstance(version, bool):
        raise ModelNotFound(f"version must be a positive integer, got {version!r}")
    if isinstance(version, int):
        number = version
    elif isinstance(version, str) and version.isdigit():
        number = int(version)
    else:
        raise ModelNotFound(f"version must be a positive integer or 'latest', got {version!r}")
    if number < 1:
        raise ModelNotFound(f"version must be a positive integer, got {number}")
    return number
