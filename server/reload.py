"""Model repository changes while serving: load, reload and unload versions without a failed request.

``INTERACT_MODEL_CONTROL`` picks who may change what is served (Triton's model control modes):

- ``none`` (default): what was loaded at start-up stays; the repository index can still be read.
- ``explicit``: ``POST /v2/repository/models/{name}/load`` and ``.../unload`` (token-protected when
  authentication is on) change the served versions.
- ``poll``: the store is looked at every ``INTERACT_MODEL_POLL_S`` seconds and changed models are
  reloaded as by an explicit load; the explicit calls work too.

A load of one model goes over its version folders. A new or changed version is read, checked
(card, sha256, tensors), and warmed up as a fresh object beside whatever serves now; only then does
it replace the old one, in a single step (``ModelStore.install``). Requests already running on the
old version finish on its session, new ones get the new version: no request fails for the swap. A
version that fails to load leaves the version it would have replaced serving and says why in its
``reason`` (``/v1/models``), the log and ``interact_model_reloads_total{result="failed"}``. A version
whose folder has gone is unloaded. A poll that finds the store missing or empty changes nothing (a
mount that blinked should not unload every model).
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from typing import Any

from server.errors import ModelNotFound, ServiceError
from server.core import Forecaster
from server.core.warmup import warm_up
from server.model_store import LoadState, ModelVersion, fingerprint, valid_model_name

log = logging.getLogger("server.reload")

# The repository index speaks Triton's state names.
INDEX_STATES = {
    LoadState.READY: "READY",
    LoadState.LOADING: "LOADING",
    LoadState.WARMING: "LOADING",
    LoadState.FAILED: "UNAVAILABLE",
    LoadState.UNAVAILABLE: "UNAVAILABLE",
}


class ModelControlDisabled(ServiceError, code="model_control_disabled", http=403, grpc="PERMISSION_DENIED"):
    """Load and unload calls are off (``model_control=none``)."""


class LoadFailed(ServiceError, code="load_failed", http=400, grpc="FAILED_PRECONDITION"):
    """Some versions of the model did not load (the others serve): 400, as Triton answers."""

    def __init__(self, name: str, message: str, versions: list[dict[str, Any]]):
        super().__init__(message)
        self.name = name
        self.versions = versions

    def details(self) -> dict:
        return {"name": self.name, "versions": self.versions}


class ModelReloader:
    """Serialises repository changes (one at a time) and does them off the event loop."""

    def __init__(self, service: Forecaster):
        self.service = service
        self.store = service.store
        self.settings = service.settings
        self._lock = threading.Lock()

    @property
    def explicit_allowed(self) -> bool:
        return self.settings.model_control in ("explicit", "poll")

    # --- the repository index --------------------------------------------------------------------

    def index(self, ready_only: bool = False) -> list[dict[str, Any]]:
        """Every version on disk or known to the server, with its state (Triton's index layout)."""
        rows: dict[tuple[str, int], dict[str, Any]] = {}
        for key in self.store.folders():
            rows[key] = {"name": key[0], "version": str(key[1]), "state": "UNAVAILABLE", "reason": "not loaded"}
        for entry in [*self.store.unloaded(), *self.store.versions()]:
            row = {"name": entry.name, "version": str(entry.version), "state": INDEX_STATES[entry.state]}
            if entry.state is not LoadState.READY or entry.reason:
                row["reason"] = entry.reason or entry.state.value
            rows[entry.key] = row
        out = [rows[key] for key in sorted(rows)]
        return [row for row in out if row["state"] == "READY"] if ready_only else out

    # --- load and unload -------------------------------------------------------------------------

    async def load(self, name: str) -> list[dict[str, Any]]:
        """Load (or reload) every version folder of ``name``; LoadFailed if any of them failed."""
        self._check_allowed()
        return await asyncio.to_thread(self.load_blocking, name)

    async def unload(self, name: str) -> list[dict[str, Any]]:
        self._check_allowed()
        return await asyncio.to_thread(self.unload_blocking, name)

    def _check_allowed(self) -> None:
        if not self.explicit_allowed:
            raise ModelControlDisabled(
                "model loading and unloading are off on this server (model_control=none); "
                "start it with INTERACT_MODEL_CONTROL=explicit or poll"
            )

    def load_blocking(self, name: str, *, only_changed: bool = False) -> list[dict[str, Any]]:
        """Bring one model in line with its folders (see the module docstring)."""
        _check_name(name)
        with self._lock:
            folders = self.store.folders(name)
            if not folders:
                raise ModelNotFound(f"model {name!r} has no version folders in the model store")
            results = []
            for (_, version), path in folders.items():
                results.append(self._load_version(name, version, path, only_changed))
            for entry in self.store.versions(name):
                if entry.key not in folders:
                    results.append(self._remove(entry, "version folder removed"))
        failed = [r for r in results if r["result"] == "failed"]
        if failed:
            detail = "; ".join(f"version {r['version']}: {r['reason']}" for r in failed)
            raise LoadFailed(name, f"model {name!r}: {detail}", results)
        return results

    def unload_blocking(self, name: str) -> list[dict[str, Any]]:
        _check_name(name)
        with self._lock:
            entries = self.store.versions(name)
            if not entries:
                raise ModelNotFound(f"model {name!r} is not loaded")
            return [self._remove(entry, "unloaded") for entry in entries]

    def _load_version(self, name: str, version: int, path, only_changed: bool) -> dict[str, Any]:
        current = self.store.entry(name, version)
        row = {"name": name, "version": version}
        if current is not None and current.state in (LoadState.LOADING, LoadState.WARMING):
            return {**row, "result": "loading", "state": current.state.value}  # start-up load still busy
        if current is not None and current.state in (LoadState.READY, LoadState.FAILED):
            if current.fingerprint == fingerprint(path) and (only_changed or current.ready):
                return {**row, "result": "unchanged", "state": current.state.value}
        started = time.perf_counter()
        candidate = self.store.candidate(name, version, path)
        if self.store.load(candidate):
            self._warm_up(candidate)
        self.service.metrics.reload_duration.observe(time.perf_counter() - started)
        if candidate.state is LoadState.WARMING:
            candidate.state = LoadState.READY
            self.store.install(candidate)
            self.service.metrics.reloads.labels(name, "ok").inc()
            log.info("model %s version %d %s", name, version, "reloaded" if current is not None else "loaded")
            return {**row, "result": "ok", "state": "ready"}
        self.service.metrics.reloads.labels(name, "failed").inc()
        if current is not None and current.ready:
            # Keep serving what worked; say why the new files were refused.
            current.fingerprint = candidate.fingerprint  # do not retry the same files on every poll
            current.set_state(
                LoadState.READY,
                f"reload refused ({candidate.reason}); serving the version loaded at "
                f"{time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime(current.loaded_at or 0))}",
            )
            log.error("model %s version %d: new files refused, previous load keeps serving", name, version)
            return {**row, "result": "failed", "state": "ready", "reason": candidate.reason}
        self.store.install(candidate)  # FAILED, with its reason, for /v1/models and the metric
        return {**row, "result": "failed", "state": "failed", "reason": candidate.reason}

    def _remove(self, entry: ModelVersion, reason: str) -> dict[str, Any]:
        row = {"name": entry.name, "version": entry.version}
        if entry.state is LoadState.READY:
            self.store.unload(entry.name, entry.version, reason)
            self.service.metrics.reloads.labels(entry.name, "unloaded").inc()
            log.info("model %s version %d unloaded (%s)", entry.name, entry.version, reason)
            return {**row, "result": "unloaded", "state": LoadState.UNAVAILABLE.value}
        if entry.state is LoadState.FAILED:
            self.store.forget(entry.name, entry.version)
            return {**row, "result": "forgotten", "state": LoadState.UNAVAILABLE.value}
        return {**row, "result": "loading", "state": entry.state.value}

    def _warm_up(self, entry: ModelVersion) -> None:
        """The start-up warm-up, so the first requests on the new version are fast."""
        warm_up(entry, self.settings.max_candidates, max(1, self.settings.warmup_runs), self.service.robot)

    # --- watching the store ----------------------------------------------------------------------

    def poll_once(self) -> list[dict[str, Any]]:
        """Reload every model whose folders changed since they were read; unload removed ones."""
        if not self.service.loaded:
            return []
        folders = self.store.folders()
        if not folders:
            log.error("model store %s is missing or empty; keeping every loaded model", self.store.root)
            return []
        on_disk = {name for name, _ in folders}
        known = {entry.name for entry in self.store.versions()}
        results = []
        for name in sorted(on_disk | known):
            if name not in on_disk:
                with self._lock:
                    results += [self._remove(entry, "model folder removed") for entry in self.store.versions(name)]
                continue
            if not self._changed(name, folders):
                continue
            try:
                results += self.load_blocking(name, only_changed=True)
            except LoadFailed as failed:
                results += failed.versions
            except ModelNotFound:
                pass  # the folder went away between the listing and the load
        return results

    def _changed(self, name: str, folders: dict) -> bool:
        mine = {key: path for key, path in folders.items() if key[0] == name}
        registered = {e.key: e for e in self.store.versions(name)}
        if set(mine) != set(registered):
            return True
        return any(registered[key].fingerprint != fingerprint(path) for key, path in mine.items())

    async def poll_forever(self, interval_s: float) -> None:
        """The file watch of ``model_control=poll`` (a task on the event loop; the work in a thread)."""
        while True:
            await asyncio.sleep(interval_s)
            try:
                results = await asyncio.to_thread(self.poll_once)
            except Exception:
                log.exception("model store poll failed")
                continue
            finally:
                self.service.metrics.store_polls.inc()
            changed = [r for r in results if r.get("result") not in ("unchanged", "loading")]
            if changed:
                log.info("model store poll: %s", ", ".join(f"{r['name']}/{r['version']} {r['result']}" for r in changed))


def _check_name(name: str) -> None:
    if not valid_model_name(name):
        raise ModelNotFound(f"{name!r} is not a model name")
