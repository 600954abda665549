"""Robot-side client for the InteRACT forecasting service (HTTP and gRPC).

    from interact_client import ForecastClient
    with ForecastClient.http("http://127.0.0.1:8000") as client:
        result = client.forecast(human_history, robot_history, {"goal": goal_keypoints})
        print(result.ranking, result["goal"].min_clearance_m)

Needs numpy, httpx and grpcio only; plotting needs the `[plot]` extra (matplotlib).
"""

from .client import AsyncForecastClient, ForecastClient
from .errors import (
    DeadlineExceeded, ForecastError, InvalidRequest, NotFound, Overloaded, Unauthenticated, Unavailable,
)
from .retry import NO_RETRY, RetryPolicy
from .stream import AsyncForecastStream, ForecastStream, StreamUpdate
from .types import (
    HUMAN_JOINTS, ROBOT_KEYPOINTS, Candidate, CandidateForecast, ForecastRequest, ForecastResult, Health,
    JointCandidate, KeypointCandidate, ModelInfo, Pose, PoseCandidate, RobotHistory, Timing,
)

__version__ = "0.1.0"

__all__ = [
    "AsyncForecastClient", "ForecastClient", "ForecastStream", "AsyncForecastStream", "StreamUpdate", "RetryPolicy", "NO_RETRY",
    "ForecastError", "InvalidRequest", "NotFound", "Overloaded", "Unavailable", "DeadlineExceeded",
    "Unauthenticated", "Candidate", "KeypointCandidate", "JointCandidate", "PoseCandidate", "Pose",
    "RobotHistory", "ForecastRequest", "ForecastResult", "CandidateForecast", "Timing", "ModelInfo", "Health",
    "HUMAN_JOINTS", "ROBOT_KEYPOINTS",
]
