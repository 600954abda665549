"""The `/ui` page: static files (no build step, nothing from a CDN) and the example episodes it replays.

    include_ui(app)   # in the app factory

`GET /ui/` is the page; `GET /ui/examples/` lists example episodes and `GET /ui/examples/{name}`
returns one as compact JSON (15 Hz, one flat row of coordinates per frame). Examples come from
`static/examples/*.json` (shipped), from `<model store>/<model>/<version>/examples/` (episodes a
model is published with) and from any folders named in `INTERACT_UI_EXAMPLES` (os.pathsep-separated).
A folder may hold compact JSON files or CoMaD episode folders (`data.json`, converted on request).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Callable

import numpy as np
from fastapi import APIRouter, FastAPI, HTTPException
from fastapi.responses import JSONResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles

STATIC = Path(__file__).resolve().parent / "static"
SHIPPED = STATIC / "examples"
ENV_EXAMPLES = "INTERACT_UI_EXAMPLES"
RATE_HZ = 15.0
RECORDED_HZ = 120.0
HUMAN_INDICES = [0, 1, 2, 3, 4, 5, 6, 9, 10]  # CoMaD H-R Person_1: 11 points -> the 9 joints
ROBOT_INDICES = [10, 11]  # CoMaD H-R Robot: 12 points -> the 2 end-effector keypoints


def _compact_from_comad(data_json: Path) -> dict:
    """A CoMaD H-R `data.json` (120 Hz) as the page's compact 15 Hz episode."""
    raw = json.loads(data_json.read_text())
    step = int(RECORDED_HZ / RATE_HZ)
    human = np.asarray(raw["Person_1"], dtype=float)[::step, HUMAN_INDICES]
    robot = np.asarray(raw["Robot"], dtype=float)[::step, ROBOT_INDICES]
    n = min(len(human), len(robot))
    name = "/".join(data_json.parent.parts[-3:])
    return {
        "name": name,
        "title": f"CoMaD {name} ({n} frames at {RATE_HZ:g} Hz)",
        "rate_hz": RATE_HZ,
        "human": np.round(human[:n].reshape(n, -1), 3).tolist(),
        "robot": np.round(robot[:n].reshape(n, -1), 3).tolist(),
    }


class Examples:
    """Example episodes by name; the first folder that has a name wins. `folders` is called on
    every request, so episodes added to the model store show up without a restart."""

    def __init__(self, folders: Callable[[], list[Path]]):
        self.folders = folders

    def _entries(self) -> dict[str, Path]:
        found: dict[str, Path] = {}
        for folder in self.folders():
            if not folder.is_dir():
                continue
            for path in sorted(folder.glob("*.json")):
                found.setdefault(path.stem, path)
            for data in sorted(folder.glob("**/data.json")):
                name = "-".join(data.parent.relative_to(folder).parts) or folder.name
                found.setdefault(name.replace(" ", "_"), data)
        return found

    def listing(self) -> list[dict]:
        return [{"name": name, "url": f"/ui/examples/{name}"} for name in self._entries()]

    def load(self, name: str) -> dict:
        path = self._entries().get(name)
        if path is None:
            raise HTTPException(404, f"no example episode named {name!r}")
        if path.name == "data.json":
            return _compact_from_comad(path)
        return json.loads(path.read_text())


def example_folders(model_store: Path | None = None) -> list[Path]:
    """Shipped examples, then the model store's, then those named in the environment."""
    store = sorted(Path(model_store).glob("*/*/examples")) if model_store is not None else []
    extra = [Path(p).expanduser() for p in os.environ.get(ENV_EXAMPLES, "").split(os.pathsep) if p]
    return [SHIPPED, *store, *extra]


def include_ui(app: FastAPI, folders: list[Path] | None = None) -> None:
    """Serve the page at `/ui/` and the example episodes at `/ui/examples/`."""

    def current_folders() -> list[Path]:
        if folders is not None:
            return folders
        service = getattr(app.state, "service", None)
        settings = getattr(service, "settings", None)
        return example_folders(getattr(settings, "model_store", None))

    examples = Examples(current_folders)
    router = APIRouter(tags=["ui"], include_in_schema=False)

    @router.get("/ui")
    async def ui_root() -> RedirectResponse:
        return RedirectResponse("/ui/")

    @router.get("/ui/examples/")
    async def list_examples() -> JSONResponse:
        return JSONResponse({"examples": examples.listing()})

    @router.get("/ui/examples/{name}")
    async def get_example(name: str) -> JSONResponse:
        return JSONResponse(examples.load(name.removesuffix(".json")))

    app.include_router(router)  # before the mount, which would otherwise answer /ui/examples/...
    app.mount("/ui", StaticFiles(directory=STATIC, html=True), name="ui")
