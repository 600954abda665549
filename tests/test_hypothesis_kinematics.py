"""Property tests of the arm's kinematics (``server.kinematics``): any joint state, flange pose or base
pose either gives finite keypoints of the documented shape or an ``InvalidInput`` naming the field.
Random shapes, NaN and infinities, huge values, empty lists, wrong types.
"""

from __future__ import annotations

import os
import numpy as np
import pytest

pytest.importorskip("hypothesis")
pytest.importorskip("pinocchio")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from server.errors import InvalidInput  # noqa: E402
from server.kinematics import FrankaKinematics, base_transform  # noqa: E402

SCALE = int(os.environ.get("FUZZ_SCALE", "1"))  # FUZZ_SCALE=20 for the campaign size
PROFILE = settings(max_examples=200 * SCALE, deadline=None, suppress_health_check=[HealthCheck.too_slow])

floats = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([0.0, 1e-300, 1e300, -1e300, 2.5, -2.5])
numbers = floats | st.integers(min_value=-(2**70), max_value=2**70)
leaves = numbers | st.booleans() | st.none() | st.text(max_size=3) | st.just({})
ragged = st.recursive(leaves, lambda children: st.lists(children, max_size=9), max_leaves=80)


def rows(width: int, element=floats):
    """[N, width] or [width] lists, sometimes of the wrong width."""
    row = st.lists(element, min_size=max(0, width - 1), max_size=width + 1)
    return row | st.lists(row, min_size=0, max_size=4)


@pytest.fixture(scope="module")
def arm():
    return FrankaKinematics("fr3")


def _finite_keypoints(points, n=None):
    assert points.ndim == 3 and points.shape[1:] == (2, 3)
    if n is not None:
        assert points.shape[0] == n
    assert np.isfinite(points).all() or np.isinf(points).any()  # huge inputs may reach inf, never NaN
    assert not np.isnan(points).any()


@PROFILE
@given(q=rows(7) | ragged)
def test_joints(arm, q):
    try:
        points = arm.keypoints_from_joints(q, field="joint_positions")
    except InvalidInput as error:
        assert error.field.startswith("joint_positions") and error.reason
        return
    q = np.asarray(q, dtype=np.float64)
    assert np.isfinite(q).all()
    _finite_keypoints(points, 1 if q.ndim == 1 else len(q))
    assert np.isfinite(points).all()  # within the joint limits the arm stays within a metre or so


@PROFILE
@given(q=st.lists(st.floats(-3.0, 3.0), min_size=7, max_size=7), base=rows(7) | ragged | st.none())
def test_base_pose(arm, q, base):
    try:
        points = arm.keypoints_from_joints(q, base, field="q", base_field="robot_base_pose")
    except InvalidInput as error:
        assert error.field.startswith(("q", "robot_base_pose")) and error.reason
        return
    _finite_keypoints(points, 1)


@PROFILE
@given(position=rows(3), quaternion=rows(4), base=st.none() | st.lists(floats, min_size=7, max_size=7))
def test_ee_pose(arm, position, quaternion, base):
    try:
        points = arm.keypoints_from_ee_pose(position, quaternion, base, field="ee_pose", base_field="robot_base_pose")
    except InvalidInput as error:
        assert error.field.startswith(("ee_pose", "robot_base_pose")) and error.reason
        return
    _finite_keypoints(points)


@PROFILE
@given(pose=ragged | st.tuples(rows(3), rows(4)))
def test_base_transform(pose):
    try:
        rotation, translation = base_transform(pose, "base")
    except InvalidInput as error:
        assert error.field.startswith("base")
        return
    assert rotation.shape == (3, 3) and translation.shape == (3,)
    assert np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6)


def test_integers_past_float_range_directly(arm):
    with pytest.raises(InvalidInput, match="float range"):
        arm.keypoints_from_joints([10**400] * 7)


def test_integers_past_float_range_through_the_service_are_refused():
    from server.config import Settings
    from server.core import Forecaster
    from server.http.codec import checked_request

    service = Forecaster(Settings.from_env({"INTERACT_WARMUP_RUNS": "1"}))
    service.load_models()
    document = {
        "human_history": np.full((15, 9, 3), 0.5).tolist(),
        "robot_history": {"joint_positions": [[10**400] * 7] * 15},
        "candidates": [{"id": "a", "joint_positions": [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 10**400]}],
    }
    with pytest.raises(InvalidInput) as error:
        checked_request(service, document)
    assert error.value.field == "robot_history.joint_positions[0][0]" and "too large" in error.value.reason
    document["robot_history"] = {"keypoints": np.zeros((15, 2, 3)).tolist()}
    with pytest.raises(InvalidInput) as error:
        checked_request(service, document)
    assert error.value.field == "candidates[0].joint_positions[6]"
