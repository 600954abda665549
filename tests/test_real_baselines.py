"""The closed-form forecasts of benchmarks/real_baselines.py do what their names say."""

import numpy as np

from benchmarks import real_baselines as rb


def _history(n=4):
    rng = np.random.default_rng(0)
    return np.cumsum(rng.standard_normal((n, 15, 9, 3)), axis=1), np.zeros((n, 15, 2, 3)), np.zeros((n, 3, 2, 3))


def test_toward_mean_spans_holding_the_last_pose_to_the_history_mean():
    human, robot, candidates = _history()
    held = rb.toward_mean(0.0)(human, robot, candidates)
    assert held.shape == (4, 3, 15, 9, 3)
    assert np.allclose(held, human[:, None, -1:])
    assert np.allclose(rb.toward_mean(1.0)(human, robot, candidates), human.mean(axis=1)[:, None, None])


def test_damped_velocity_starts_at_the_recent_velocity_and_fades():
    human, robot, candidates = _history()
    future = rb.damped_velocity(3, 0.2)(human, robot, candidates)[:, 0]
    velocity = (human[:, -1] - human[:, -4]) / 3
    steps = np.diff(np.concatenate([human[:, -1:], future], axis=1), axis=1)  # per-frame motion
    ratio = steps / velocity[:, None]
    assert np.allclose(ratio[:, 0], ratio[0, 0, 0, 0]) and 0.7 < ratio[0, 0, 0, 0] < 1.0  # one factor for all joints
    assert (np.diff(ratio[..., 0, 0], axis=1) < 0).all()  # each frame moves less than the one before


def test_a_slowing_reach_comes_to_rest_where_its_deceleration_stops_it():
    human = np.zeros((1, 15, 9, 3))
    human[0, -3:, 0, 0] = [0.0, 0.2, 0.3]  # joint 0 along x: 0.2 then 0.1 a frame, slowing by 0.1 a frame
    robot, candidates = np.zeros((1, 15, 2, 3)), np.zeros((1, 2, 2, 3))
    future = rb.stopping_reach(1, 0.2)(human, robot, candidates)[0, 0]  # [H, 9, 3]
    # at 0.1 a frame, slowing by 0.1 a frame: at rest one frame later, 0.1 - 0.1 / 2 = 0.05 farther on
    assert np.allclose(future[:, 0, 0], 0.35)
    assert np.allclose(future[:, 0, 1:], 0.0) and np.allclose(future[:, 1:], 0.0)  # still joints stay


def test_a_reach_that_is_not_slowing_carries_on_as_damped_velocity():
    human, robot, candidates = _history()
    human[:, -3:] = human[:, -4:-3] + np.arange(1, 4)[None, :, None, None] * 0.05  # steady for the last frames
    assert np.allclose(rb.stopping_reach(1, 0.2)(human, robot, candidates),
                       rb.damped_velocity(1, 0.2)(human, robot, candidates))
