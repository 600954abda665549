"""The peer: the forecasting service a user would write in an afternoon, for the benchmark to beat.

    python benchmarks/peer_service.py --port 8100

FastAPI with pydantic request models, the torch model in eager mode, one forward pass per candidate,
answers built with ``tolist()``. It takes the same ``POST /v1/forecast`` body as the real service
(keypoint candidates) and answers with the same forecasts, so one load generator drives both. The
weights are those of the bundled model (``checkpoints/<model>-<version>.pt``), or while that file is
missing a model of the same architecture built from the card's config: a forward pass costs the same
whatever the weights. torch gets one thread: on this 2-core machine that is its fastest setting, so
the peer is measured at its best.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
import uvicorn
from fastapi import FastAPI
from pydantic import BaseModel

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


class RobotHistory(BaseModel):
    keypoints: list[list[list[float]]]


class Candidate(BaseModel):
    id: str
    keypoints: list[list[float]]


class ForecastRequest(BaseModel):
    human_history: list[list[list[float]]]
    robot_history: RobotHistory
    candidates: list[Candidate]


def load_model(name: str, version: int) -> torch.nn.Module:
    """The bundled model's torch twin: its checkpoint, else its architecture from the card."""
    checkpoint = REPO / "checkpoints" / f"{name}-{version}.pt"
    if checkpoint.exists():
        from interact.checkpoint import load_checkpoint

        model, _ = load_checkpoint(checkpoint)
        return model.eval()
    from interact.model import InteRACT, ModelConfig

    card = json.loads((REPO / "model_store" / name / str(version) / "model.json").read_text())
    torch.manual_seed(0)
    return InteRACT(ModelConfig(**card["config"])).eval()


def create_app(model: torch.nn.Module) -> FastAPI:
    app = FastAPI(title="peer forecaster")

    @app.get("/health")
    def health() -> dict:
        return {"ok": True}

    @app.post("/v1/forecast")
    def forecast(request: ForecastRequest) -> dict:
        human = torch.tensor(request.human_history, dtype=torch.float32)[None]
        robot = torch.tensor(request.robot_history.keypoints, dtype=torch.float32)[None]
        forecasts = []
        with torch.inference_mode():
            for candidate in request.candidates:
                goal = torch.tensor(candidate.keypoints, dtype=torch.float32)[None, None]
                future = model(human, robot, goal)[0, 0]
                forecasts.append({"id": candidate.id, "human_future": future.tolist()})
        return {"forecasts": forecasts}

    return app


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8100)
    parser.add_argument("--model", default="interact")
    parser.add_argument("--version", type=int, default=1)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    app = create_app(load_model(args.model, args.version))
    uvicorn.run(app, host=args.host, port=args.port, log_level="warning", access_log=False)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
