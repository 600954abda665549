"""The procedural generator: determinism, the on-disk round trip, plausibility, and that the partner's
goal tells where the person goes (so conditioning on it is meaningful)."""

from __future__ import annotations

import numpy as np
import pytest

from interact.data.comad import iter_episodes, load_episode, write_episode
from interact.data.generate import HH_TASKS, HR_TASKS, Options, generate_dataset, generate_episode, generate_episodes
from interact.data.windows import make_windows

# the people and the robot as simulated: without the recorder's stalls (tested on their own below),
# whose catch-up jumps are not motion and blur the operator's lead
FAST = Options(duration_s=(8.0, 12.0), stall_prob=0.0)


@pytest.fixture(scope="module")
def hh():
    return {task: generate_episodes("HH", task, n_per_task=6, seed=11, options=FAST) for task in HH_TASKS}


@pytest.fixture(scope="module")
def hr():
    return {task: generate_episodes("HR", task, n_per_task=6, seed=11, options=FAST) for task in HR_TASKS}


def test_seeded_determinism():
    a = generate_episode("HR", "cabinet", seed=3, index=2)
    b = generate_episode("HR", "cabinet", seed=3, index=2)
    c = generate_episode("HR", "cabinet", seed=4, index=2)
    for name in ("human", "other", "teleop"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    assert a.info == b.info
    assert len(a) != len(c) or not np.array_equal(a.human, c.human)
    d = generate_episode("HH", "handover", seed=3, index=0)
    e = generate_episode("HH", "handover", seed=3, index=0)
    assert np.array_equal(d.partner_human, e.partner_human)


@pytest.mark.parametrize("kind,task", [("HH", "handover"), ("HR", "cart")])
def test_written_episodes_load_back_identically(tmp_path, kind, task):
    ep = generate_episode(kind, task, seed=5, index=1)
    path = write_episode(tmp_path / "train" / task / kind / ep.name, ep)
    back = load_episode(path, keep_markers=True)
    assert (back.kind, back.task, back.name, back.subjects) == (ep.kind, ep.task, ep.name, ep.subjects)
    for name in ("human", "other", "teleop", "partner_human"):
        mine, theirs = getattr(ep, name), getattr(back, name)
        assert (mine is None and theirs is None) or np.array_equal(mine, theirs), name
    for key, array in ep.markers.items():
        assert np.array_equal(back.markers[key], array), key
    assert back.info == ep.info


def test_shapes_frames_and_geometry(hh, hr):
    for task, episodes in {**hh, **hr}.items():
        for ep in episodes:
            assert 8.0 <= ep.duration_s <= 12.0 and ep.rate_hz == 120.0
            ok = ~np.all(ep.human == 0, axis=-1).any(axis=1)  # frames without a dropout
            human = ep.human[ok]
            assert 1.2 < np.median(human[:, 0, 2]) < 1.65, task  # z-up, standing
            assert np.median(human[:, 0, 2] - human[:, 7:9, 2].mean(axis=1)) > 0.25
            wrist_hand = np.linalg.norm(human[:, 5:7] - human[:, 7:9], axis=-1)
            assert 0.05 < np.median(wrist_hand) < 0.09
            elbow_wrist = np.linalg.norm(human[:, 3:5] - human[:, 5:7], axis=-1)
            assert 0.2 < np.median(elbow_wrist) < 0.3
    for episodes in hr.values():
        for ep in episodes:
            assert np.allclose(np.linalg.norm(ep.other[:, 1] - ep.other[:, 0], axis=-1), 0.14, atol=1e-4)
            robot = ep.markers["Robot"]
            assert robot.shape == (len(ep), 12, 3)
            assert np.allclose(robot[:, 0], robot[:, 1]) and np.allclose(robot[:, 8], robot[:, 10])
            assert np.allclose(np.linalg.norm(robot[:, 2] - robot[:, 0], axis=-1), 0.316, atol=1e-4)  # link3
            teleop_gap = np.linalg.norm(ep.teleop[:, 1] - ep.teleop[:, 0], axis=-1)
            assert abs(teleop_gap.mean() - 0.067) < 0.004
            assert ep.markers["Person_1"].shape == (len(ep), 11, 3)
    for episodes in hh.values():
        for ep in episodes:
            assert ep.markers["Person_1"].shape == (len(ep), 25, 3)
            assert ep.partner_human.shape == ep.human.shape


def test_hand_speeds_are_human(hh, hr):
    peaks = []
    for episodes in list(hh.values()) + list(hr.values()):
        for ep in episodes:
            low = make_windows([ep]).human  # 15 Hz windows without dropouts
            speed = np.linalg.norm(np.diff(low[:, :, 7:9], axis=1), axis=-1) * 15.0
            peaks.append(np.percentile(speed, 99))
            assert speed.max() < 2.5
    assert 0.5 < np.median(peaks) < 1.6


def test_teleop_leads_the_robot_by_a_fixed_transform(hr):
    ep = hr["cabinet"][0]
    grasp, hand = ep.other[:, 1].astype(np.float64), ep.teleop[:, 1].astype(np.float64)
    errors = []
    for lag in range(0, 80, 4):
        diff = grasp[lag:] - hand[: len(hand) - lag]
        errors.append(np.linalg.norm(diff - diff.mean(0), axis=1).mean())
    best = int(np.argmin(errors)) * 4
    assert 30 <= best <= 56  # the operator is 0.3-0.45 s ahead
    assert min(errors) < 0.02


def _nearest(objects, point):
    return int(np.argmin(np.linalg.norm(np.asarray(objects) - point, axis=-1)))


def _closest_hand(human_frame, objects):
    hands = human_frame[7:9]
    d = np.linalg.norm(np.asarray(objects)[:, None] - hands[None], axis=-1)
    return hands[np.unravel_index(np.argmin(d), d.shape)[1]]


def test_partner_goal_predicts_the_persons_choice(hh, hr):
    """Where the partner ends up tells which object the person takes: never the same one, and a
    classifier that looks only at the partner ('take the free object nearest to you') is right far
    above chance (1/2 with two objects, 1/3 with three)."""
    hits = trials = chance = 0
    for kind, episodes in [("HH", hh["tabletop"]), ("HR", hr["tabletop"]), ("HR", hr["cabinet"])]:
        for ep in episodes:
            for cycle in ep.info["cycles"]:
                if cycle.get("person_goal") is None:
                    continue
                t_person = int(cycle["person_arrive"] * 120)
                t_partner = int(cycle["partner_arrive" if kind == "HH" else "robot_arrive"] * 120)
                if max(t_person, t_partner) >= len(ep):
                    continue
                objects = np.asarray(cycle["objects_pos"])
                if kind == "HH":
                    partner_point = _closest_hand(ep.partner_human[t_partner], objects)
                else:
                    partner_point = ep.other[t_partner, 1]
                partner_goal = _nearest(objects, partner_point)
                person_goal = _nearest(objects, _closest_hand(ep.human[t_person], objects))
                assert person_goal != partner_goal
                free = [k for k in range(len(objects)) if k != partner_goal]
                start = int(cycle["person_start"] * 120)
                hands = ep.human[start, 7:9]
                guess = min(free, key=lambda k: np.linalg.norm(hands - objects[k], axis=-1).min())
                hits += guess == person_goal
                chance += 1.0 / len(objects)
                trials += 1
    assert trials >= 15
    assert hits / trials > 0.8 and hits / trials > chance / trials + 0.3


def test_cabinet_person_waits_when_the_robot_takes_the_near_object(hr):
    waits = takes = 0
    for ep in hr["cabinet"]:
        for cycle in ep.info["cycles"]:
            if cycle["robot_goal"] == 1:
                assert cycle["person_goal"] == 0
                takes += 1
            else:
                assert cycle["person_goal"] in (None, 1)
                waits += 1
    assert takes and waits


def test_handover_receiver_goes_to_the_givers_point(hh):
    gaps, spread = [], []
    for ep in hh["handover"]:
        for cycle in ep.info["cycles"]:
            t_swap = int(cycle["swap"] * 120)
            if t_swap >= len(ep):
                continue
            person, partner = (ep.human, ep.partner_human)
            receiver = partner if cycle["giver"] == "person" else person
            meet = np.asarray(cycle["meet_pos"])
            hand = receiver[t_swap, 7:9]
            gaps.append(np.linalg.norm(hand - meet, axis=-1).min())
            spread.append(meet)
    assert len(gaps) >= 8
    assert np.median(gaps) < 0.1  # the receiver's hand is at the giver's chosen point...
    spread = np.asarray(spread)
    assert np.linalg.norm(spread - spread.mean(0), axis=1).mean() > 0.15  # ...which varies a lot


def test_hr_handover_the_persons_hand_meets_the_gripper_where_the_robot_goes(hr):
    gaps, spread, lead = [], [], []
    for ep in hr["handover"]:
        for cycle in ep.info["cycles"]:
            t_swap = int(cycle["swap"] * 120)
            if t_swap >= len(ep):
                continue
            meet = np.asarray(cycle["meet_pos"])
            gaps.append(np.linalg.norm(ep.human[t_swap, 7:9] - ep.other[t_swap, 1], axis=-1).min())
            spread.append(meet)
            lead.append(cycle["person_start"] - cycle["robot_go"])
    assert len(gaps) >= 6
    assert np.median(gaps) < 0.12  # the hand is at the gripper at the hand-over...
    spread = np.asarray(spread)
    assert np.linalg.norm(spread - spread.mean(0), axis=1).mean() > 0.1  # ...whose place varies
    assert np.median(lead) > 0.1  # and the person mostly follows the robot's move, not the other way


@pytest.mark.parametrize("kind", ["HH", "HR"])
def test_stirrer_moves_away_from_the_pourer(hh, hr, kind):
    agree = total = 0
    for ep in (hh if kind == "HH" else hr)["react"]:
        stirrer = ep.human if ep.info.get("stirrer", "person") == "person" else ep.partner_human
        pot = np.asarray(ep.info["pot_pos"])
        for cycle in ep.info["cycles"]:
            t0, t1 = int(cycle["stirrer_react"] * 120), int((cycle["stirrer_react"] + 0.9) * 120)
            if t1 >= len(ep):
                continue
            pour = np.asarray(cycle["pour_pos"])
            toward_pourer = (pour - pot)[:2] / np.linalg.norm((pour - pot)[:2])
            shift = stirrer[t1, 0, :2] - stirrer[t0, 0, :2]  # the back top: lean and step
            hand = stirrer[t1, 7:9, :2].mean(0) - stirrer[t0, 7:9, :2].mean(0)
            agree += (shift @ toward_pourer < 0) and (hand @ toward_pourer < 0)
            total += 1
    assert total >= 5 and agree / total > 0.8


def test_dataset_layout_and_speed(tmp_path):
    summary = generate_dataset(tmp_path, episodes_per_task=3, seed=1, workers=1, options=FAST)
    n_tasks = len(HH_TASKS) + len(HR_TASKS)
    assert summary["episodes"] == 3 * n_tasks and summary["test"] == n_tasks
    assert summary["seconds"] < 20
    hr_test = list(iter_episodes(tmp_path, "test", "HR"))
    assert sorted(e.task for e in hr_test) == sorted(HR_TASKS)
    cabinet = list(iter_episodes(tmp_path, "train", "HR", tasks="cabinet"))
    assert len(cabinet) == 2 and all(e.task == "cabinet" and e.teleop is not None for e in cabinet)
    again = generate_episode("HR", "cabinet", seed=1, index=0, options=FAST)
    assert np.array_equal(cabinet[0].human, again.human)
    w = make_windows(cabinet)
    assert len(w) > 100 and w.has_teleop.mean() > 0.9


def test_recordings_stall_like_comads_and_the_statistics_see_it():
    from interact.data.motion_stats import pooled, sequence_stats

    stalled = generate_episode("HR", "cabinet", seed=5, index=0, options=Options(duration_s=(8.0, 9.0), stall_prob=1.0))
    smooth = generate_episode("HR", "cabinet", seed=5, index=0, options=Options(duration_s=(8.0, 9.0), stall_prob=0.0))
    held = np.all(stalled.human[1:] == stalled.human[:-1], axis=-1).all(-1)
    # whole frames held, robot and tele-operator with the person, for 10-20 capture frames at a time
    assert 0.15 < held.mean() < 0.6
    assert np.array_equal(held, np.all(stalled.other[1:] == stalled.other[:-1], axis=-1).all(-1))
    assert stalled.info["generator"]["held_frames"] == int(held.sum())
    assert not np.all(smooth.human[1:] == smooth.human[:-1], axis=-1).any()
    s, m = pooled([sequence_stats(stalled.human, 120.0)]), pooled([sequence_stats(smooth.human, 120.0)])
    assert s["held_fraction"] > 0.15 and m["held_fraction"] == 0.0
    assert 0.2 < m["upper_arm"] < 0.4 and 0.25 < m["shoulder_width"] < 0.45


def test_the_turn_statistic_tells_a_hand_that_comes_back_from_one_that_carries_on():
    from interact.data.motion_stats import pooled, sequence_stats

    t = np.arange(0, 20, 1 / 120)

    def hands_along_x(x):
        joints = np.zeros((len(t), 9, 3))
        joints[:, :, 2] = 1.0
        joints[:, :, 0] += x[:, None]
        return joints

    there_and_back = pooled([sequence_stats(hands_along_x(0.3 * np.sin(np.pi * t)), 120.0)])  # a 2 s period
    straight_on = pooled([sequence_stats(hands_along_x(0.2 * t), 120.0)])
    still = pooled([sequence_stats(hands_along_x(0.0 * t), 120.0)])
    assert there_and_back["turn_cosine_p50"] == pytest.approx(-1.0, abs=1e-6)
    assert straight_on["turn_cosine_p50"] == pytest.approx(1.0, abs=1e-6)
    assert np.isnan(still["turn_cosine_p50"])  # no second that travels far enough to have a direction
