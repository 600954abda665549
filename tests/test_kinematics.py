"""Franka forward kinematics: against an independent Panda model, against recorded CoMaD robot points,
and the validation a request goes through."""

from __future__ import annotations

import importlib.metadata
import json
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from server.errors import InvalidInput
from server.kinematics import ROBOT_KEYPOINT_OFFSETS_M, FrankaKinematics, urdf_path

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO / ".." / "shared"
COMAD_EPISODE = SHARED / "data" / "comad_snapshot" / "cabinet" / "HR" / "data.json"
FIT = Path(__file__).resolve().parent / "fixtures" / "comad_cabinet_robot_fit.json"

# Franka's published position limits (rad), checked independently of the bundled URDFs.
PUBLISHED_LIMITS = {
    "fr3": (
        [-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159],
        [2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159],
    ),
    "panda": (
        [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973],
        [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973],
    ),
}
READY = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])


@pytest.fixture(scope="module")
def fr3() -> FrankaKinematics:
    return FrankaKinematics("fr3")


@pytest.fixture(scope="module")
def panda() -> FrankaKinematics:
    return FrankaKinematics("panda")


def random_joints(kin: FrankaKinematics, n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(kin.lower, kin.upper, size=(n, 7))


def quaternion_about(axis, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    return np.concatenate([axis * np.sin(angle / 2), [np.cos(angle / 2)]])


def rotation_about(axis, angle: float) -> np.ndarray:
    return pin.exp3(np.asarray(axis, dtype=float) / np.linalg.norm(axis) * angle)


# --- the bundled models --------------------------------------------------------------------------


@pytest.mark.parametrize("robot", ["fr3", "panda"])
def test_bundled_urdf_has_the_published_limits_and_frames(robot):
    kin = FrankaKinematics(robot)
    lower, upper = PUBLISHED_LIMITS[robot]
    np.testing.assert_array_equal(kin.lower, lower)
    np.testing.assert_array_equal(kin.upper, upper)
    names = {frame.name for frame in kin.model.frames}
    assert {f"panda_link{i}" for i in range(9)} <= names
    assert "<mesh" not in urdf_path(robot).read_text()


def test_keypoints_lie_on_the_flange_z_axis(fr3):
    assert ROBOT_KEYPOINT_OFFSETS_M == (0.0584, 0.1984)
    q = random_joints(fr3, 50)
    position, _ = fr3.flange_pose_from_joints(q)
    keypoints = fr3.keypoints_from_joints(q)
    transforms = fr3.flange_transforms_from_joints(q)
    assert keypoints.shape == (50, 2, 3)
    for k, offset in enumerate(ROBOT_KEYPOINT_OFFSETS_M):
        np.testing.assert_allclose(keypoints[:, k], position + offset * transforms[:, :3, 2], atol=1e-12)


def test_offsets_match_the_training_contract():
    contract = pytest.importorskip("interact.contract")
    assert tuple(contract.ROBOT_KEYPOINT_OFFSETS_M) == ROBOT_KEYPOINT_OFFSETS_M


def test_single_configuration_and_empty_batch(fr3):
    assert fr3.keypoints_from_joints(READY).shape == (1, 2, 3)
    np.testing.assert_array_equal(fr3.keypoints_from_joints(READY), fr3.keypoints_from_joints([READY]))
    assert fr3.keypoints_from_joints(np.zeros((0, 7))).shape == (0, 2, 3)


def test_ready_pose_flange_position(fr3):
    # The flange at Franka's ready pose sits in the x-z plane, pointing straight down.
    transform = fr3.flange_transforms_from_joints(READY)[0]
    np.testing.assert_allclose(transform[:3, 3], [0.30689, 0.0, 0.59028], atol=1e-5)
    np.testing.assert_allclose(transform[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)


# --- against an independent model ----------------------------------------------------------------


def reference_panda_urdf() -> Path:
    """example-robot-data's panda.urdf (test-only dependency), wherever the installed version keeps it."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        dist = None
    if dist is not None:
        for file in dist.files or ():
            if str(file).endswith("panda_description/urdf/panda.urdf"):
                return Path(dist.locate_file(file))
    erd = pytest.importorskip("example_robot_data", reason="example-robot-data is not installed")
    return Path(erd.getModelPath("/panda_description/urdf/panda.urdf")) / "panda_description/urdf/panda.urdf"


@pytest.mark.parametrize("robot", ["fr3", "panda"])
def test_flange_matches_example_robot_data_panda(robot):
    kin = FrankaKinematics(robot)
    ref = pin.buildModelFromUrdf(str(reference_panda_urdf()))
    ref_data = ref.createData()
    ref_flange = ref.getFrameId("panda_link8")
    # The reference has two finger joints after the arm: map the arm joints by name.
    arm_idx = [ref.joints[ref.getJointId(f"panda_joint{i}")].idx_q for i in range(1, 8)]
    q = random_joints(kin, 1000, seed=1)
    ours = kin.flange_transforms_from_joints(q)
    for n in range(len(q)):
        q_ref = pin.neutral(ref)
        q_ref[arm_idx] = q[n]
        pin.forwardKinematics(ref, ref_data, q_ref)
        expected = pin.updateFramePlacement(ref, ref_data, ref_flange)
        assert np.abs(ours[n, :3, 3] - expected.translation).max() < 1e-6
        assert np.linalg.norm(pin.log3(expected.rotation.T @ ours[n, :3, :3])) < 1e-6


# --- against recorded robot points ---------------------------------------------------------------


def test_fit_reproduces_recorded_comad_robot_points(fr3):
    if not COMAD_EPISODE.is_file():
        pytest.skip(f"CoMaD snapshot not found at {COMAD_EPISODE.resolve()} (shared/ must sit next to the repo)")
    recorded = np.asarray(json.loads(COMAD_EPISODE.read_text())["Robot"], dtype=np.float64)
    fit = json.loads(FIT.read_text())
    q = np.asarray(fit["joint_positions"])
    base_pose = fit["base_pose_xyz_qxyzw"]
    assert fit["robot"] == "fr3" and q.shape == (len(recorded), 7)

    links = fr3.link_origins_from_joints(q, base_pose)  # also checks that every frame is within FR3 limits
    keypoints = fr3.keypoints_from_joints(q, base_pose)
    by_name = {f"panda_link{i}": links[:, i] for i in range(9)}
    by_name.update(keypoint0=keypoints[:, 0], keypoint1=keypoints[:, 1])
    predicted = np.stack([by_name[name] for name in fit["point_frames"]], axis=1)
    error = np.linalg.norm(predicted - recorded, axis=-1)
    assert error.max() < 1e-3, f"max error per point (m): {error.max(0)}"
    # The model's inputs are recorded points 10 and 11.
    assert np.linalg.norm(keypoints - recorded[:, [10, 11]], axis=-1).max() < 1e-3


# --- base pose -----------------------------------------------------------------------------------


def test_base_pose_moves_and_turns_the_keypoints(fr3):
    q = random_joints(fr3, 20, seed=2)
    local = fr3.keypoints_from_joints(q)
    translation = np.array([0.4, -1.2, 0.75])
    axis, angle = [0.2, -0.3, 1.0], 0.9
    quaternion = quaternion_about(axis, angle)
    expected = local @ rotation_about(axis, angle).T + translation
    np.testing.assert_allclose(fr3.keypoints_from_joints(q, np.concatenate([translation, quaternion])), expected, atol=1e-12)
    np.testing.assert_allclose(fr3.keypoints_from_joints(q, (translation, quaternion)), expected, atol=1e-12)
    # A pure translation shifts every point by the same vector.
    shifted = fr3.keypoints_from_joints(q, [*translation, 0, 0, 0, 1])
    np.testing.assert_allclose(shifted - local, np.broadcast_to(translation, local.shape), atol=1e-12)
    # A quarter turn about z maps the base's x axis to the world's y axis.
    turned = fr3.keypoints_from_joints(q, [0, 0, 0, *quaternion_about([0, 0, 1], np.pi / 2)])
    np.testing.assert_allclose(turned[..., 0], -local[..., 1], atol=1e-12)
    np.testing.assert_allclose(turned[..., 1], local[..., 0], atol=1e-12)
    np.testing.assert_allclose(turned[..., 2], local[..., 2], atol=1e-12)


def test_ee_pose_path_agrees_with_joint_path(fr3):
    q = random_joints(fr3, 30, seed=3)
    base_pose = [0.1, 0.2, 0.8, *quaternion_about([0, 0, 1], -0.7)]
    position, quaternion = fr3.flange_pose_from_joints(q)
    np.testing.assert_allclose(np.linalg.norm(quaternion, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(
        fr3.keypoints_from_ee_pose(position, quaternion, base_pose), fr3.keypoints_from_joints(q, base_pose), atol=1e-12
    )


def test_quaternions_are_normalised(fr3):
    q = random_joints(fr3, 5, seed=4)
    position, quaternion = fr3.flange_pose_from_joints(q)
    expected = fr3.keypoints_from_ee_pose(position, quaternion)
    np.testing.assert_allclose(fr3.keypoints_from_ee_pose(position, 3.7 * quaternion), expected, atol=1e-12)
    np.testing.assert_allclose(fr3.keypoints_from_ee_pose(position, -0.2 * quaternion), expected, atol=1e-12)
    base = [0.0, 0.0, 0.0, *quaternion_about([1, 0, 0], 0.3)]
    scaled = base[:3] + [5.0 * c for c in base[3:]]
    np.testing.assert_allclose(fr3.keypoints_from_joints(q, scaled), fr3.keypoints_from_joints(q, base), atol=1e-12)
    # Finite, but their squares overflow: the same rotation all the same, not a zero quaternion.
    np.testing.assert_allclose(fr3.keypoints_from_ee_pose(position, 1e300 * quaternion), expected, atol=1e-12)
    huge = base[:3] + [1e300 * c for c in base[3:]]
    np.testing.assert_allclose(fr3.keypoints_from_joints(q, huge), fr3.keypoints_from_joints(q, base), atol=1e-12)


# --- errors --------------------------------------------------------------------------------------


def test_out_of_limits_names_the_joint_value_and_limit(fr3, panda):
    q = READY.copy()
    q[3] = -0.1  # inside the Panda's q4 range, outside the FR3's
    panda.keypoints_from_joints(q)
    with pytest.raises(InvalidInput) as err:
        fr3.keypoints_from_joints(q)
    assert err.value.field == "joint_positions[3]"
    assert "panda_joint4" in err.value.reason and "-0.1" in err.value.reason
    assert "-3.0421" in err.value.reason and "-0.1518" in err.value.reason

    q = READY.copy()
    q[5] = 0.2  # q6: fine for a Panda, below the FR3's 0.5445
    panda.keypoints_from_joints(q)
    with pytest.raises(InvalidInput, match=r"panda_joint6 .* \[0\.5445, 4\.5169\]"):
        fr3.keypoints_from_joints(q)


def test_error_fields_carry_the_caller_prefix_and_row(fr3):
    batch = np.tile(READY, (4, 1))
    batch[2, 0] = 3.0
    with pytest.raises(InvalidInput) as err:
        fr3.keypoints_from_joints(batch, field="candidates[{i}].joint_positions")
    assert err.value.field == "candidates[2].joint_positions[0]"
    assert "panda_joint1" in err.value.reason
    with pytest.raises(InvalidInput) as err:
        fr3.keypoints_from_joints(batch)
    assert err.value.field == "joint_positions[2][0]"
    with pytest.raises(InvalidInput) as err:
        fr3.keypoints_from_joints(batch[2], field="candidates[2].joint_positions")
    assert err.value.field == "candidates[2].joint_positions[0]"
    assert str(err.value).startswith("candidates[2].joint_positions[0]: panda_joint1 = 3 rad")


@pytest.mark.parametrize(
    "bad",
    [np.zeros(6), np.zeros((3, 8)), np.zeros((2, 3, 7)), 1.0, ["a"] * 7, [[0.0] * 7, [0.0] * 6]],
    ids=["six", "eight-per-row", "3d", "scalar", "strings", "ragged"],
)
def test_wrong_shape_is_rejected(fr3, bad):
    with pytest.raises(InvalidInput) as err:
        fr3.keypoints_from_joints(bad, field="robot_state.joint_positions")
    assert err.value.field == "robot_state.joint_positions"


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_joints_are_rejected(fr3, value):
    batch = np.tile(READY, (3, 1))
    batch[1, 4] = value
    with pytest.raises(InvalidInput, match="must be finite") as err:
        fr3.keypoints_from_joints(batch)
    assert err.value.field == "joint_positions[1][4]"


def test_bad_ee_poses_are_rejected(fr3):
    position = np.zeros((2, 3))
    quaternion = np.array([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
    with pytest.raises(InvalidInput, match="norm") as err:
        fr3.keypoints_from_ee_pose(position, quaternion, field="plan")
    assert err.value.field == "plan.quaternion[1]"
    with pytest.raises(InvalidInput, match="norm"):
        fr3.keypoints_from_ee_pose(position, np.full((2, 4), 1e-9))
    with pytest.raises(InvalidInput) as err:
        fr3.keypoints_from_ee_pose(np.zeros((2, 2)), quaternion[:1].repeat(2, 0))
    assert err.value.field == "ee_pose.position"
    with pytest.raises(InvalidInput, match="rows"):
        fr3.keypoints_from_ee_pose(np.zeros((3, 3)), quaternion[:1].repeat(2, 0))
    with pytest.raises(InvalidInput, match="finite") as err:
        fr3.keypoints_from_ee_pose([[0.0, np.nan, 0.0]], [[0.0, 0.0, 0.0, 1.0]])
    assert err.value.field == "ee_pose.position[0][1]"


def test_bad_base_poses_are_rejected(fr3):
    with pytest.raises(InvalidInput, match="norm") as err:
        fr3.keypoints_from_joints(READY, [1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert err.value.field == "base_pose"
    with pytest.raises(InvalidInput, match="norm") as err:
        fr3.keypoints_from_joints(READY, ([1.0, 2.0, 0.0], [0.0, 0.0, 0.0, 0.0]), base_field="robot.base")
    assert err.value.field == "robot.base.quaternion"
    with pytest.raises(InvalidInput, match="7 numbers"):
        fr3.keypoints_from_joints(READY, [0.0, 0.0, 0.0, 1.0])
    with pytest.raises(InvalidInput, match="finite") as err:
        fr3.keypoints_from_joints(READY, [0.0, np.inf, 0.0, 0.0, 0.0, 0.0, 1.0])
    assert err.value.field == "base_pose[1]"


def test_unknown_robot():
    with pytest.raises(ValueError, match="fr3, panda"):
        FrankaKinematics("ur5")
