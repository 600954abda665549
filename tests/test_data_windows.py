"""Windows: counts, missing-marker rejection, phases, role swap, time scaling, splits."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from interact.data.comad import Episode, load_episode
from interact.data.windows import (
    concat,
    downsample,
    episode_windows,
    make_windows,
    n_windows,
    role_swap,
    split_counts,
    split_episodes,
    time_scaled,
)

REPO = Path(__file__).resolve().parents[1]
SNAPSHOT = REPO.parent / "shared" / "data" / "comad_snapshot"
needs_snapshot = pytest.mark.skipif(not (SNAPSHOT / "cabinet" / "HR" / "data.json").exists(), reason="no snapshot")


def _episode(n=240, kind="HH", task="handover", name="ep", seed=0) -> Episode:
    rng = np.random.default_rng(seed)
    human = np.array([0.0, 0.0, 1.3]) + 0.2 * rng.standard_normal((1, 9, 3)) + 0.001 * np.arange(n)[:, None, None]
    partner = human + np.array([0.0, 1.0, 0.0])
    if kind == "HH":
        return Episode(human=human, other=partner[:, 7:9], kind=kind, task=task, name=name, partner_human=partner)
    teleop = partner[:, 7:9] - 1.0
    return Episode(human=human, other=partner[:, 7:9], kind=kind, task=task, name=name, teleop=teleop)


@needs_snapshot
def test_snapshot_window_count():
    ep = load_episode(SNAPSHOT / "cabinet" / "HR")
    low = downsample(ep)
    assert len(low) == 45 and low.rate_hz == 15.0
    w = episode_windows(ep)
    assert len(w) == 16 == n_windows(360)
    assert w.human.shape == (16, 30, 9, 3) and w.other.shape == (16, 30, 2, 3)
    assert w.has_teleop.all() and w.other_is_robot.all()
    assert w.task_names == ("cabinet",)
    # stride 1 at 15 Hz: window k starts at capture frame 8 k
    assert np.array_equal(w.human[3, 0], ep.human[24])
    assert np.array_equal(w.human[3, 29], ep.human[24 + 29 * 8])
    assert np.array_equal(w.teleop[0], ep.teleop[0:240:8])


def test_phases_give_disjoint_streams():
    ep = _episode(n=240)
    w = episode_windows(ep, phases=range(8))
    assert len(w) == 8 * 1  # 240 frames -> 30 per phase -> one window each
    firsts = w.human[:, 0, 0, 2]
    assert len(np.unique(firsts)) == 8
    assert sorted(w.phase.tolist()) == list(range(8))


def test_missing_marker_rejects_windows():
    ep = _episode(n=8 * 60)  # 60 frames at 15 Hz -> 31 windows
    assert len(episode_windows(ep)) == 31
    ep.human[8 * 40, 3] = 0.0  # one joint missing in one 15 Hz frame (frame 40)
    w = episode_windows(ep)
    # windows [s, s+30) containing frame 40: s in 11..30 -> 20 windows dropped
    assert len(w) == 11
    assert w.start.max() <= 10
    # a zero in a single coordinate is not a missing marker
    ep2 = _episode(n=8 * 60)
    ep2.human[8 * 40, 3, 0] = 0.0
    assert len(episode_windows(ep2)) == 31
    # missing in the other agent drops windows too
    ep3 = _episode(n=8 * 60)
    ep3.other[8 * 5, 1] = 0.0
    assert len(episode_windows(ep3)) == 31 - 6


def test_missing_teleop_only_clears_the_flag():
    ep = _episode(n=8 * 60, kind="HR")
    ep.teleop[8 * 50] = 0.0
    w = episode_windows(ep)
    assert len(w) == 31
    assert (~w.has_teleop).sum() == 10  # windows s = 21..30 contain frame 50
    assert np.all(w.teleop[~w.has_teleop] == 0)


def test_role_swap():
    ep = _episode()
    sw = role_swap(ep)
    assert np.array_equal(sw.human, ep.partner_human)
    assert np.array_equal(sw.other, ep.human[:, 7:9])
    assert np.array_equal(sw.partner_human, ep.human)
    assert sw.name != ep.name
    w = make_windows([ep], role_swapped=True)
    plain = make_windows([ep])
    assert len(w) == 2 * len(plain)
    assert len(w.episode_names) == 2
    with pytest.raises(ValueError):
        role_swap(_episode(kind="HR"))
    # HR episodes are never swapped
    assert len(make_windows([_episode(kind="HR")], role_swapped=True)) == len(plain)


def test_concat_remaps_codes():
    a = episode_windows(_episode(task="handover", name="a"))
    b = episode_windows(_episode(task="react", name="b", seed=1))
    c = episode_windows(_episode(task="handover", name="c", seed=2))
    w = concat([a, b, c])
    assert len(w) == len(a) + len(b) + len(c)
    assert set(w.task_names) == {"handover", "react"}
    assert [w.task_of(i) for i in (0, len(a), len(a) + len(b))] == ["handover", "react", "handover"]
    assert len(set(w.episode_names)) == 3
    assert len(w.where_task("react")) == len(b)


def test_split_counts():
    assert split_counts(10) == (8, 1, 1)
    assert split_counts(20) == (16, 2, 2)
    assert split_counts(3) == (1, 1, 1)
    assert split_counts(1) == (1, 0, 0)
    assert split_counts(2) == (1, 0, 1)
    assert split_counts(2, (8, 1, 0)) == (1, 1, 0)
    assert split_counts(9, (8, 1, 0)) == (8, 1, 0)
    assert split_counts(5) == (3, 1, 1)
    assert sum(split_counts(37)) == 37


def test_split_is_deterministic_and_disjoint_by_episode():
    eps = [_episode(task=t, name=f"{t}_{k}", seed=k) for t in ("handover", "react") for k in range(20)]
    s1 = split_episodes(eps, seed=3)
    s2 = split_episodes(list(reversed(eps)), seed=3)
    keys = {k: [e.key for e in v] for k, v in s1.items()}
    assert keys == {k: [e.key for e in v] for k, v in s2.items()}
    assert len(keys["train"]) == 32 and len(keys["val"]) == 4 and len(keys["test"]) == 4
    assert not (set(keys["train"]) & set(keys["val"]) or set(keys["train"]) & set(keys["test"]))
    assert not set(keys["val"]) & set(keys["test"])
    for split in s1.values():  # each task contributes 8:1:1
        tasks = [e.task for e in split]
        assert tasks.count("handover") == tasks.count("react")
    other_seed = split_episodes(eps, seed=4)
    assert [e.key for e in other_seed["test"]] != keys["test"]
    # windows of a split never share an episode with another split
    wtrain, wtest = make_windows(s1["train"]), make_windows(s1["test"])
    assert not set(wtrain.episode_names) & set(wtest.episode_names)


def test_memory_layout_is_compact():
    w = make_windows([_episode(n=8 * 200, name=f"e{k}", seed=k) for k in range(5)])
    per_window = w.nbytes / len(w)
    assert per_window < 5000  # 30 * 39 * 4 B = 4680 B of floats plus a few codes
    assert w.human.flags["C_CONTIGUOUS"]


def test_torch_view():
    torch = pytest.importorskip("torch")
    from interact.data.torch_dataset import WindowDataset

    w = make_windows([_episode(n=8 * 40, kind="HR")])
    ds = WindowDataset(w)
    batch = torch.utils.data.default_collate([ds[0], ds[1]])
    assert batch["human_history"].shape == (2, 15, 9, 3) and batch["human_future"].shape == (2, 15, 9, 3)
    assert batch["other_future"].shape == (2, 15, 2, 3) and batch["has_teleop"].all()
    assert torch.equal(batch["human_future"][0], torch.from_numpy(w.human[0, 15:]))


def test_time_scaled_plays_every_agent_faster_and_keeps_gaps():
    ep = _episode(n=241, kind="HR", task="cabinet")
    ep.human[100:102, 3] = 0.0  # a marker gap of 2 capture frames
    fast = time_scaled(ep, 2.0)
    assert len(fast.human) == 121 and fast.rate_hz == ep.rate_hz and fast.name != ep.name
    # frame k of the fast episode is frame 2k of the recording, for the person, the robot and the tele-operator
    np.testing.assert_allclose(fast.human[10], ep.human[20])
    np.testing.assert_allclose(fast.other[60], ep.other[120])
    np.testing.assert_allclose(fast.teleop[7], ep.teleop[14])
    # the same motion in half the time: twice the speed per frame
    step = np.linalg.norm(fast.human[1:, 0] - fast.human[:-1, 0], axis=-1).mean()
    assert step == pytest.approx(2 * np.linalg.norm(ep.human[1:, 0] - ep.human[:-1, 0], axis=-1).mean(), rel=1e-4)
    assert np.all(fast.human[50, 3] == 0) and np.all(fast.human[51, 3] != 0)
    slow = time_scaled(ep, 0.75)  # slower: frames between recorded ones are interpolated
    np.testing.assert_allclose(slow.human[1, 0], 0.25 * ep.human[0, 0] + 0.75 * ep.human[1, 0], rtol=1e-6)
    # read between a recorded frame and a missing one (99.75), a point is missing, not half-way to the origin
    assert np.all(slow.human[133, 3] == 0) and np.all(slow.human[132, 3] != 0)
    with pytest.raises(ValueError, match="speed"):
        time_scaled(ep, 0.0)
