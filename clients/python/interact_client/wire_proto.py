"""The gRPC messages of `interact.v1`, to and from the client's dataclasses."""

from __future__ import annotations

import numpy as np

from forecast_proto.interact.v1 import forecast_pb2 as pb
from .types import (
    CandidateForecast, Candidate, ForecastRequest, ForecastResult, JointCandidate, KeypointCandidate,
    ModelInfo, Pose, PoseCandidate, Timing,
)


def tensor(array) -> pb.Tensor:
    array = np.asarray(array, dtype=np.float32)
    return pb.Tensor(shape=list(array.shape), data=array.ravel().tolist())


def array(t: pb.Tensor, shape: tuple[int, ...] | None = None) -> np.ndarray:
    values = np.asarray(t.data, dtype=np.float64)
    return values.reshape(tuple(t.shape) if t.shape else shape or values.shape)


def pose(p: Pose) -> pb.Pose:
    return pb.Pose(position=list(p.position), quaternion=list(p.quaternion))


def candidate(c: Candidate) -> pb.Candidate:
    if isinstance(c, KeypointCandidate):
        return pb.Candidate(id=c.id, keypoints=tensor(c.keypoints))
    if isinstance(c, JointCandidate):
        return pb.Candidate(id=c.id, joint_positions=tensor(c.joint_positions))
    if isinstance(c, PoseCandidate):
        return pb.Candidate(id=c.id, ee_pose=pose(c.ee_pose))
    raise TypeError(f"unknown candidate type {type(c).__name__}")


def request_message(request: ForecastRequest) -> pb.ForecastRequest:
    robot = pb.RobotHistory(**{request.robot_history.kind: tensor(request.robot_history.values)})
    message = pb.ForecastRequest(
        model=request.model or "",
        version=request.version or 0,
        human_history=tensor(request.human_history),
        robot_history=robot,
        candidates=[candidate(c) for c in request.candidates],
    )
    if request.robot_base_pose is not None:
        message.robot_base_pose.CopyFrom(pose(request.robot_base_pose))
    if request.robot:
        message.robot = request.robot
    if request.safety_margin_m is not None:
        message.safety_margin_m = request.safety_margin_m
    return message


def forecast_result(m: pb.ForecastResponse, round_trip_ms: float = 0.0, attempts: int = 1) -> ForecastResult:
    frame = (-1, len(m.joints), 3)  # a forecast without a shape: frames of the answer's own joints
    return ForecastResult(
        model=m.model,
        version=int(m.version),
        rate_hz=float(m.rate_hz),
        joints=tuple(m.joints),
        forecasts=tuple(
            CandidateForecast(
                id=f.id,
                human_future=array(f.human_future, frame),
                min_clearance_m=float(f.min_clearance_m),
                min_clearance_time_s=float(f.min_clearance_time_s),
                arm_min_clearance_m=float(f.arm_min_clearance_m) if f.HasField("arm_min_clearance_m") else None,
                arm_min_clearance_time_s=(
                    float(f.arm_min_clearance_time_s) if f.HasField("arm_min_clearance_time_s") else None
                ),
                arm_closest_link=f.arm_closest_link or None,
                unsafe=bool(f.unsafe) if f.HasField("unsafe") else None,
            )
            for f in m.forecasts
        ),
        ranking=tuple(m.ranking),
        timing=Timing(m.timing.queue_ms, m.timing.compute_ms, m.timing.total_ms),
        round_trip_ms=round_trip_ms,
        attempts=attempts,
        robot=m.robot or None,
        filled_points=m.filled_points,
    )


def model_info(m: pb.ModelInfo) -> ModelInfo:
    return ModelInfo(
        name=m.name,
        version=int(m.version),
        versions=tuple(int(v) for v in m.versions) or (int(m.version),),
        conditional=bool(m.conditional),
        ready=bool(m.ready),
        description=m.description,
        rate_hz=float(m.rate_hz),
        history_frames=int(m.history_frames),
        horizon_frames=int(m.horizon_frames),
        human_joints=tuple(m.human_joints),
        robot_keypoints=tuple(m.robot_keypoints),
    )
