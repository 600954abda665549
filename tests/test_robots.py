"""Robot descriptions as data: the bundled folders, the loader's checks, and an arm built from any
folder (its vectorised capsule kinematics against Pinocchio's frames)."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from server.core.robot import RobotKinematics
from server.errors import InvalidInput
from server.kinematics import ROBOT_KEYPOINT_OFFSETS_M, ArmKinematics, FrankaKinematics
from server.robots import DescriptionError, bundled, discover, load_description

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "robots"
CARD = Path(__file__).resolve().parents[1] / "model_store" / "interact" / "1" / "model.json"


def test_bundled_descriptions_are_the_franka_arms_with_the_cards_keypoints():
    robots = bundled()
    assert set(robots) == {"fr3", "panda"}
    card_offsets = json.loads(CARD.read_text())["contract"]["robot_keypoint_offsets_m"]
    for description in robots.values():
        assert description.keypoint_offsets_m == ROBOT_KEYPOINT_OFFSETS_M == tuple(card_offsets)
        assert description.flange_frame == "panda_link8" and description.dof == 7
        assert "panda_link4" in description.links and description.sources["capsules"]


@pytest.mark.parametrize("robot", ["fr3", "panda", "ur5e"])
def test_capsules_follow_pinocchio_frames(robot):
    folder = FIXTURES / robot if robot == "ur5e" else None
    arm = ArmKinematics(load_description(folder)) if folder else FrankaKinematics(robot)
    q = np.random.default_rng(4).uniform(arm.lower, arm.upper, size=(40, arm.dof))
    base = ([0.3, -0.2, 0.8], [0.0, 0.0, np.sin(0.4), np.cos(0.4)])
    segments = arm.capsule_segments(q, base)
    world = pin.SE3(pin.Quaternion(np.cos(0.4), 0.0, 0.0, np.sin(0.4)).toRotationMatrix(), np.array(base[0]))
    for n in range(len(q)):
        pin.framesForwardKinematics(arm.model, arm.data, q[n])
        for c, capsule in enumerate(arm.description.capsules):
            placement = world * arm.data.oMf[arm.model.getFrameId(capsule.frame)]
            np.testing.assert_allclose(segments[n, c, 0], placement.act(np.array(capsule.start)), atol=1e-12)
            np.testing.assert_allclose(segments[n, c, 1], placement.act(np.array(capsule.end)), atol=1e-12)


def test_inverse_kinematics_reaches_poses_from_a_nearby_seed():
    arm = FrankaKinematics("fr3")
    rng = np.random.default_rng(5)
    goals = np.clip(rng.uniform(arm.lower, arm.upper, size=(10, 7)), arm.lower + 0.2, arm.upper - 0.2)
    positions, quaternions = arm.flange_pose_from_joints(goals)
    for goal, position, quaternion in zip(goals, positions, quaternions):
        seed = np.clip(goal + rng.uniform(-0.3, 0.3, 7), arm.lower, arm.upper)
        q = arm.joints_for_flange_pose(position, quaternion, seed)
        assert np.all(q >= arm.lower) and np.all(q <= arm.upper)
        reached, turned = arm.flange_pose_from_joints(q)
        assert np.abs(reached[0] - position).max() < 1e-3
        assert abs(abs(float(turned[0] @ quaternion)) - 1.0) < 1e-5
        np.testing.assert_array_equal(arm.joints_for_flange_pose(position, quaternion, seed), q)  # cached
    with pytest.raises(InvalidInput, match="out of reach") as error:
        arm.joints_for_flange_pose([1.5, 0.0, 0.3], [1.0, 0.0, 0.0, 0.0], goals[0], field="candidates[3].ee_pose")
    assert error.value.field == "candidates[3].ee_pose"


def _copy(tmp_path: Path, name: str = "ur5e") -> Path:
    folder = tmp_path / name
    shutil.copytree(FIXTURES / "ur5e", folder)
    return folder


def _edit(folder: Path, **changes) -> None:
    path = folder / "robot.json"
    document = json.loads(path.read_text())
    for key, value in changes.items():
        if value is None:
            document.pop(key)
        else:
            document[key] = value
    path.write_text(json.dumps(document))


@pytest.mark.parametrize(
    "changes, words",
    [
        ({"flange_frame": None}, "flange_frame is required"),
        ({"joints": "all"}, "joints must be a list"),
        ({"urdf": "../elsewhere.urdf"}, "must be a file in the folder"),
        ({"name": "other"}, "folder's name"),
        ({"keypoints": {"names": ["a"], "axis": [0, 0, 2], "offsets_m": [0.1]}}, "unit vector"),
        ({"capsules": [{"link": "l", "frame": "flange", "from": [0, 0, 0], "to": [0, 0, 1], "radius_m": -1}]},
         "capsules[0].radius_m must be positive"),
        ({"colour": "blue"}, "unknown keys"),
    ],
)
def test_bad_descriptions_are_refused_naming_the_key(tmp_path, changes, words):
    folder = _copy(tmp_path)
    _edit(folder, **changes)
    with pytest.raises(DescriptionError, match=re.escape(words)):
        load_description(folder)


@pytest.mark.parametrize(
    "changes, words",
    [
        ({"flange_frame": "tool0"}, "flange_frame 'tool0' is not a frame"),
        ({"joints": ["shoulder_pan_joint"]}, "must be the description's joints"),
        ({"capsules": [{"link": "l", "frame": "nowhere", "from": [0, 0, 0], "to": [0, 0, 1], "radius_m": 0.1}]},
         "'nowhere' is not a frame"),
    ],
)
def test_descriptions_that_disagree_with_their_urdf_are_refused(tmp_path, changes, words):
    folder = _copy(tmp_path)
    _edit(folder, **changes)
    with pytest.raises(ValueError, match=re.escape(words)):
        ArmKinematics(load_description(folder))


def test_configured_folders_add_robots_and_the_default_must_be_known(tmp_path):
    assert set(discover([FIXTURES])) == {"ur5e"}
    more = tmp_path / "more"
    more.mkdir()
    _copy(more)  # a later folder's robot of the same name replaces the earlier one
    robots = RobotKinematics("ur5e", 100.0, f"{FIXTURES}, {more}")
    assert robots.description("ur5e").folder == more / "ur5e"
    assert {"fr3", "panda", "ur5e"} <= set(robots.names())
    with pytest.raises(InvalidInput, match="unknown robot 'kuka'"):
        robots.description("kuka")
    with pytest.raises(ValueError, match="unknown robot 'kuka'"):
        RobotKinematics("kuka", 100.0)
    with pytest.raises(DescriptionError, match="not a robot description folder"):
        RobotKinematics("fr3", 100.0, str(tmp_path / "missing"))


def test_capsule_distances_against_brute_force():
    from server.core.arm import capsule_distances

    rng = np.random.default_rng(6)
    links, points, frames = 5, 4, 7
    ends = rng.normal(size=(links, 2, 3, frames))
    ends[2, 1] = ends[2, 0]  # a capsule whose ends coincide: a sphere
    radii = rng.uniform(0.02, 0.3, size=links)
    human = rng.normal(size=(3, points, frames))
    human[:, 0, 0] = ends[1, 0, :, 0]  # a joint on a segment's end: inside by the radius
    got = capsule_distances(human, ends, radii)
    for j in range(points):
        for l in range(links):
            for n in range(frames):
                a, b, p = ends[l, 0, :, n], ends[l, 1, :, n], human[:, j, n]
                t = 0.0 if np.allclose(a, b) else np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
                assert got[j, l, n] == pytest.approx(np.linalg.norm(p - a - t * (b - a)) - radii[l], abs=1e-9)
    assert got[0, 1, 0] == pytest.approx(-radii[1])
