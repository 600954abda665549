"""CoMaD loading and writing: the real snapshot, the HH y-up conversion, task filters."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from interact.contract import HUMAN_JOINTS
from interact.data import comad
from interact.data.comad import Episode, iter_episodes, load_episode, write_episode

REPO = Path(__file__).resolve().parents[1]
SNAPSHOT = REPO.parent / "shared" / "data" / "comad_snapshot"
needs_snapshot = pytest.mark.skipif(not (SNAPSHOT / "cabinet" / "HR" / "data.json").exists(), reason="no snapshot")


@needs_snapshot
def test_snapshot_shapes_and_frame():
    ep = load_episode(SNAPSHOT / "cabinet" / "HR")
    assert (ep.kind, ep.task, ep.rate_hz) == ("HR", "cabinet", 120.0)
    assert ep.human.shape == (360, 9, 3) and ep.human.dtype == np.float32
    assert ep.other.shape == (360, 2, 3)
    assert ep.teleop.shape == (360, 2, 3)
    assert ep.partner_human is None
    assert ep.subjects == {"Person_1": 3}
    # z-up: back top at standing height, above the hands
    back_z = ep.human[:, 0, 2].mean()
    assert 1.2 < back_z < 1.6
    assert back_z > ep.human[:, 7:9, 2].mean() + 0.2
    # robot keypoints on the approach axis, 0.14 m apart; tele-operator wrist-hand about 0.067 m
    assert np.allclose(np.linalg.norm(ep.other[:, 1] - ep.other[:, 0], axis=-1), 0.14, atol=1e-5)
    assert abs(np.linalg.norm(ep.teleop[:, 1] - ep.teleop[:, 0], axis=-1).mean() - 0.067) < 0.005


@needs_snapshot
def test_snapshot_picks_the_published_indices():
    raw = json.loads((SNAPSHOT / "cabinet" / "HR" / "data.json").read_text())
    ep = load_episode(SNAPSHOT / "cabinet" / "HR", keep_markers=True)
    person = np.asarray(raw["Person_1"], np.float32)
    robot = np.asarray(raw["Robot"], np.float32)
    assert np.array_equal(ep.human, person[:, [0, 1, 2, 3, 4, 5, 6, 9, 10]])
    assert np.array_equal(ep.other, robot[:, [10, 11]])
    assert ep.markers["Robot"].shape == (360, 12, 3)


@needs_snapshot
def test_shipped_mapping_matches_the_dataset():
    ours = json.loads(comad.mapping_json_path().read_text())
    theirs = json.loads((SNAPSHOT / "mapping.json").read_text())
    assert ours == theirs
    assert tuple(sorted(theirs, key=theirs.get)) == comad.HH_MARKERS
    assert [comad.HH_MARKERS[i] for i in comad.HH_JOINT_INDICES] == list(HUMAN_JOINTS)


def _hh_episode(n=50, seed=0, name="ep0", task="handover") -> Episode:
    rng = np.random.default_rng(seed)
    base = np.array([0.0, 0.0, 1.4]) + 0.3 * rng.standard_normal((1, 9, 3))
    human = base + 0.01 * np.cumsum(rng.standard_normal((n, 9, 3)), axis=0)
    partner = human + np.array([0.0, 1.2, 0.0])
    return Episode(
        human=human, other=partner[:, 7:9], kind="HH", task=task, name=name, partner_human=partner,
        subjects={"Person_1": 4, "Person_2": 9},
    )  # fmt: skip


def test_hh_round_trip_and_y_up_on_disk(tmp_path):
    ep = _hh_episode()
    path = write_episode(tmp_path / "train" / "handover" / "HH" / "ep0", ep)
    raw = json.loads((path / "data.json").read_text())
    p1 = np.asarray(raw["Person_1"], np.float32)
    assert p1.shape == (50, 25, 3)
    # on disk the file is Motive's y-up frame: height is the second coordinate, x is mirrored
    back = p1[:, comad.HH_MARKERS.index("BackTop")]
    assert np.allclose(back[:, 1], ep.human[:, 0, 2])
    assert np.allclose(back[:, 0], -ep.human[:, 0, 0])
    assert np.allclose(back[:, 2], ep.human[:, 0, 1])
    # markers outside the contract are written as missing
    assert np.all(p1[:, comad.HH_MARKERS.index("HeadTop")] == 0)
    back_in = load_episode(path)
    assert (back_in.kind, back_in.task, back_in.name) == ("HH", "handover", "ep0")
    assert np.array_equal(back_in.human, ep.human)
    assert np.array_equal(back_in.partner_human, ep.partner_human)
    assert np.array_equal(back_in.other, ep.partner_human[:, 7:9])
    assert back_in.subjects == {"Person_1": 4, "Person_2": 9}
    assert back_in.teleop is None


def test_axis_map_is_a_rotation_and_its_own_inverse():
    basis = np.eye(3)
    matrix = comad.yup_to_zup(basis).T
    assert np.isclose(np.linalg.det(matrix), 1.0)
    # Motive's up (+y) becomes +z
    assert np.allclose(comad.yup_to_zup(np.array([0.0, 1.0, 0.0])), [0, 0, 1])
    points = np.random.default_rng(1).standard_normal((7, 3))
    assert np.array_equal(comad.zup_to_yup(comad.yup_to_zup(points)), points)


def test_hr_round_trip(tmp_path):
    n = 40
    rng = np.random.default_rng(2)
    human = np.array([0.0, 1.0, 1.2]) + 0.2 * rng.standard_normal((n, 9, 3))
    other = np.zeros((n, 2, 3))
    other[:, 0] = [0.5, 0.2, 1.0]
    other[:, 1] = [0.5, 0.2, 1.14]
    teleop = other - np.array([1.0, 1.0, 0.0])
    ep = Episode(human=human, other=other, kind="HR", task="cabinet", name="e1", teleop=teleop)
    path = write_episode(tmp_path / "test" / "cabinet" / "HR" / "e1", ep)
    raw = json.loads((path / "data.json").read_text())
    assert np.asarray(raw["Person_1"]).shape == (n, 11, 3)
    assert np.asarray(raw["Robot"]).shape == (n, 12, 3)
    back = load_episode(path)
    assert np.array_equal(back.human, ep.human)
    assert np.array_equal(back.other, ep.other)
    assert np.array_equal(back.teleop, ep.teleop)
    assert back.subjects == {"Person_1": 0}


def test_iter_episodes_honours_tasks(tmp_path):
    for task in ("handover", "react", "tabletop"):
        for k in range(2):
            write_episode(tmp_path / "train" / task / "HH" / f"{task}_{k}", _hh_episode(name=f"{task}_{k}", task=task))
    all_eps = list(iter_episodes(tmp_path, "train", "HH"))
    assert sorted({e.task for e in all_eps}) == ["handover", "react", "tabletop"]
    assert len(all_eps) == 6
    only = list(iter_episodes(tmp_path, "train", "HH", tasks="react"))
    assert {e.task for e in only} == {"react"} and len(only) == 2
    two = list(iter_episodes(tmp_path, "train", "HH", tasks=["react", "handover"]))
    assert [e.task for e in two] == ["react", "react", "handover", "handover"]
    with pytest.raises(FileNotFoundError):
        list(iter_episodes(tmp_path, "train", "HH", tasks="cabinet"))
    with pytest.raises(FileNotFoundError):
        list(iter_episodes(tmp_path, "train", "HR"))


def test_kind_mismatch_is_an_error(tmp_path):
    path = write_episode(tmp_path / "train" / "handover" / "HH" / "x", _hh_episode())
    with pytest.raises(ValueError):
        load_episode(path, kind="HR")
