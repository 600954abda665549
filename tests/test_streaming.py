"""The stream history: resampling to the model's 15 Hz window, ordering rules, gaps, rate, latest wins."""

import json

import numpy as np
import pytest

from server.config import REPO_ROOT
from server.kinematics.franka import N_ARM_JOINTS
from server.model_card import parse_card
from server.grpc_api.history import (
    DUPLICATE_TIMESTAMP,
    INVALID_ARGUMENT,
    OUT_OF_ORDER,
    History,
    InsufficientHistory,
    LatestSlot,
    RateGate,
    Rejected,
    window_times,
)

# The bundled model's card: the window (15 frames at 15 Hz) these tests are written for.
CARD = parse_card(json.loads((REPO_ROOT / "model_store" / "interact" / "1" / "model.json").read_text()),
                  folder_name="interact", folder_version=1)


def card_history(**settings) -> History:
    return History.for_card(CARD, N_ARM_JOINTS, **settings)


def card_window_times(t_now: float) -> np.ndarray:
    return window_times(t_now, CARD.history_frames, CARD.rate_hz)


def linear_pose(t, shape, seed=0):
    """A pose moving linearly in time: linear interpolation must reproduce it exactly."""
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=shape), rng.normal(size=shape)
    return a + b * t


def feed(history, times, robot_kind="keypoints"):
    shape = (2, 3) if robot_kind == "keypoints" else (7,)
    for t in times:
        history.add(t, linear_pose(t, (9, 3)), linear_pose(t, shape, seed=1), robot_kind)


def test_regular_120hz_window_is_every_eighth_frame():
    rng = np.random.default_rng(3)
    human = rng.normal(size=(200, 9, 3))
    robot = rng.normal(size=(200, 2, 3))
    h = card_history()
    for i in range(200):
        h.add(i / 120, human[i], robot[i], "keypoints")
    w = h.window()
    assert w.t == pytest.approx(199 / 120)
    np.testing.assert_allclose(w.human, human[199 - 8 * np.arange(14, -1, -1)], atol=1e-12)
    np.testing.assert_allclose(w.robot, robot[199 - 8 * np.arange(14, -1, -1)], atol=1e-12)


def test_jittered_timestamps_interpolate_linear_motion_exactly():
    rng = np.random.default_rng(4)
    times = np.cumsum(rng.uniform(0.002, 0.03, size=200)) + 1000.0
    h = card_history()
    feed(h, times, "joint_positions")
    w = h.window()
    targets = card_window_times(times[-1])
    np.testing.assert_allclose(w.human, linear_pose(targets[:, None, None], (9, 3)), atol=1e-9)
    np.testing.assert_allclose(w.robot, linear_pose(targets[:, None], (7,), seed=1), atol=1e-9)
    assert w.robot.shape == (15, 7) and w.robot_kind == "joint_positions"


def test_window_needs_fourteen_fifteenths_of_a_second():
    h = card_history()
    feed(h, np.arange(112) / 120)  # covers 111/120 s < 14/15 s
    with pytest.raises(InsufficientHistory) as e:
        h.window()
    assert e.value.need_s == pytest.approx(14 / 15)
    feed(h, [112 / 120])
    assert h.window().human.shape == (15, 9, 3)


@pytest.mark.parametrize("epoch", [0.0, 1000.0, 1.7e9, 1.7e9 + 0.123])
def test_window_completes_on_time_whatever_the_clock_epoch(epoch):
    h = card_history()
    feed(h, epoch + np.arange(112) / 120)
    with pytest.raises(InsufficientHistory):
        h.window()
    feed(h, [epoch + 112 / 120])
    targets = card_window_times(epoch + 112 / 120)
    np.testing.assert_allclose(h.window().human, linear_pose(targets[:, None, None], (9, 3)), atol=1e-5)


def test_out_of_order_and_duplicate_are_rejected_without_changing_state():
    h = card_history()
    feed(h, np.arange(130) / 120)
    before = h.window()
    for t, code in [(129 / 120, DUPLICATE_TIMESTAMP), (100 / 120, OUT_OF_ORDER)]:
        with pytest.raises(Rejected) as e:
            h.add(t, np.zeros((9, 3)), np.zeros((2, 3)), "keypoints", prefix="observation")
        assert e.value.code == code and e.value.field == "observation.t"
    after = h.window()
    np.testing.assert_array_equal(before.human, after.human)
    assert after.t == before.t


@pytest.mark.parametrize("t", [1.7e12, 1.7e15, 1.7e18, 6.937240272474986e16, -1e308])
def test_a_time_no_clock_in_seconds_reaches_is_refused_and_the_history_goes_on(t):
    h = card_history()
    feed(h, 1.7e9 + np.arange(130) / 120)
    before = h.window()
    with pytest.raises(Rejected) as e:
        h.add(t, np.zeros((9, 3)), np.zeros((2, 3)), "keypoints", prefix="observation")
    assert (e.value.code, e.value.field) == (INVALID_ARGUMENT, "observation.t")
    assert "seconds" in e.value.message
    np.testing.assert_array_equal(h.window().human, before.human)
    feed(h, [1.7e9 + 130 / 120])  # the clock in seconds goes on
    assert h.window().t == 1.7e9 + 130 / 120


def test_gap_longer_than_limit_resets_history():
    h = card_history(max_gap_s=0.5)
    feed(h, np.arange(130) / 120)
    assert h.add(130 / 120 + 0.6, np.zeros((9, 3)), np.zeros((2, 3)), "keypoints") is True
    assert len(h) == 1
    with pytest.raises(InsufficientHistory):
        h.window()
    # A gap within the limit is interpolated across.
    assert h.add(h.last_t + 0.4, np.zeros((9, 3)), np.zeros((2, 3)), "keypoints") is False


@pytest.mark.parametrize(
    "human, robot, kind, field",
    [
        (np.zeros((8, 3)), np.zeros((2, 3)), "keypoints", "observation.human"),
        (np.full((9, 3), np.nan), np.zeros((2, 3)), "keypoints", "observation.human"),
        (np.zeros((9, 3)), np.zeros((6,)), "keypoints", "observation.robot_keypoints"),
        (np.zeros((9, 3)), np.zeros((2, 3)), "joint_positions", "observation.robot_joint_positions"),
        (np.zeros((9, 3)), np.array([0, 0, np.inf, 0, 0, 0, 0.0]), "joint_positions",
         "observation.robot_joint_positions"),
    ],
)
def test_malformed_observations_name_their_field(human, robot, kind, field):
    h = card_history()
    with pytest.raises(Rejected) as e:
        h.add(0.0, human, robot, kind, prefix="observation")
    assert e.value.code == INVALID_ARGUMENT and e.value.field == field
    assert len(h) == 0


def test_robot_representation_is_fixed_while_history_lasts():
    h = card_history()
    feed(h, np.arange(10) / 120)
    with pytest.raises(Rejected) as e:
        h.add(10 / 120, np.zeros((9, 3)), np.zeros(7), "joint_positions", prefix="observation")
    assert e.value.field == "observation.robot_joint_positions" and "keypoints" in e.value.message
    # After a gap the history restarts, and with it the choice of representation.
    assert h.add(5.0, np.zeros((9, 3)), np.zeros(7), "joint_positions") is True


def test_memory_stays_bounded_at_high_rates():
    h = card_history()
    feed(h, np.arange(20000) / 1000.0)
    assert len(h) <= 14 / 15 * 1000 + 2
    assert len(h._t) <= 4096
    w = h.window()
    targets = card_window_times(19.999)
    np.testing.assert_allclose(w.human, linear_pose(targets[:, None, None], (9, 3)), atol=1e-9)


def test_rate_gate_limits_by_observation_time():
    gate = RateGate(max_rate_hz=10)
    due = []
    for i in range(120):  # 1 s at 120 Hz
        t = i / 120
        if gate.due(t):
            gate.mark(t)
            due.append(i)
    assert due == list(range(0, 120, 12))
    every = RateGate(0)
    assert all(every.due(i / 120) for i in range(5))


def test_latest_slot_keeps_only_the_newest_and_counts_skips():
    slot = LatestSlot()
    assert not slot and slot.take() == (None, 0)
    assert slot.put(1) is False
    assert slot.put(2) is True
    assert slot.put(3) is True
    assert slot.take() == (3, 2)
    assert not slot and slot.take() == (None, 0)


def add_burst(history, times, robot_kind="keypoints"):
    """`check_burst` then `extend`, as the stream does for one ObservationBurst."""
    shape = (2, 3) if robot_kind == "keypoints" else (7,)
    t = np.asarray(times, np.float64)
    human = np.stack([linear_pose(x, (9, 3)) for x in t])
    robot = np.stack([linear_pose(x, shape, seed=1) for x in t])
    reset = history.check_burst(t, robot_kind)
    history.extend(t, human, robot, robot_kind, reset)
    return reset


@pytest.mark.parametrize("size", [1, 3, 8, 50])
def test_bursts_give_the_window_single_observations_give(size):
    one, many = card_history(), card_history()
    times = 1000.0 + np.arange(400) / 120
    feed(one, times)
    for a in range(0, len(times), size):
        add_burst(many, times[a: a + size])
    assert len(many) == len(one) and many.last_t == one.last_t
    w_one, w_many = one.window(), many.window()
    np.testing.assert_array_equal(w_many.human, w_one.human)
    np.testing.assert_array_equal(w_many.robot, w_one.robot)


def test_bad_bursts_are_rejected_by_field_without_changing_state():
    h = card_history(max_gap_s=0.5)
    feed(h, np.arange(130) / 120)
    before, last = h.window(), h.last_t
    cases = [  # (times, code, what the message says)
        ([last + 0.01, last + 0.01], INVALID_ARGUMENT, "t[1]"),  # repeats a time inside the burst
        ([last + 0.02, last + 0.01], INVALID_ARGUMENT, "t[1]"),  # goes back
        ([last + 0.01, last + 0.7], INVALID_ARGUMENT, "gap"),  # a gap inside the burst
        ([last, last + 0.01], DUPLICATE_TIMESTAMP, "repeats"),  # the first repeats the stream's last
        ([last - 0.1, last + 0.01], OUT_OF_ORDER, "older"),
    ]
    for times, code, says in cases:
        with pytest.raises(Rejected) as e:
            h.check_burst(np.asarray(times), "keypoints")
        assert (e.value.code, e.value.field) == (code, "observations.t") and says in e.value.message
    with pytest.raises(Rejected) as e:
        h.check_burst(np.asarray([last + 0.01]), "joint_positions")
    assert e.value.field == "observations.robot_joint_positions"
    after = h.window()
    assert h.last_t == last
    np.testing.assert_array_equal(after.human, before.human)


def test_a_burst_after_a_gap_restarts_the_history_with_itself():
    h = card_history(max_gap_s=0.5)
    feed(h, np.arange(130) / 120)
    assert add_burst(h, h.last_t + 0.6 + np.arange(20) / 120) is True
    assert len(h) == 20
    assert add_burst(h, h.last_t + 1 / 120 + np.arange(120) / 120) is False
    targets = card_window_times(h.last_t)
    np.testing.assert_allclose(h.window().human, linear_pose(targets[:, None, None], (9, 3)), atol=1e-9)


def test_memory_stays_bounded_with_long_bursts():
    h = card_history()
    times = np.arange(20000) / 1000.0
    for a in range(0, len(times), 1000):
        add_burst(h, times[a: a + 1000])
    assert len(h) <= 14 / 15 * 1000 + 2
    assert len(h._t) <= 4096
