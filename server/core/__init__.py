"""The forecasting core: typed requests, one validator, kinematics, execution, scoring, recording.

Nothing here knows JSON or protobuf; ``server.http`` and ``server.grpc_api`` decode into
``server.core.types`` and encode what the service returns.
"""

from server.core.service import Forecaster
from server.core.types import ForecastResult, Timing

__all__ = ["ForecastResult", "Forecaster", "Timing"]
