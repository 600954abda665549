"""The linear forecasters and the regime gate of benchmarks/linear_priors.py do what they say."""

import numpy as np

from benchmarks import linear_priors as lp


def _scenes(n, rng, velocity_scale=0.02):
    """Windows [n, 30, 9, 3] in which every joint moves at its own constant velocity, from a shoulder line
    that faces a random way (so the person's frame differs from window to window)."""
    start = rng.standard_normal((n, 1, 9, 3))
    heading = rng.uniform(0, 2 * np.pi, n)
    start[:, 0, 1, :2] = start[:, 0, 0, :2] + 0.2 * np.stack([np.cos(heading), np.sin(heading)], -1)
    start[:, 0, 2, :2] = start[:, 0, 0, :2] - 0.2 * np.stack([np.cos(heading), np.sin(heading)], -1)
    velocity = velocity_scale * rng.standard_normal((n, 1, 9, 3))
    velocity[:, :, 1:3] = velocity[:, :, :1]  # the shoulders move with the back: the heading stays
    return start + velocity * np.arange(30)[None, :, None, None]


def _turn(points, angle):
    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return points @ R.T


def test_a_fit_on_steady_motion_carries_it_on_in_both_frames():
    rng = np.random.default_rng(0)
    train, test = _scenes(400, rng), _scenes(5, rng)
    robot, candidates = np.zeros((5, 15, 2, 3)), np.zeros((5, 2, 2, 3))
    for frame in ("equivariant", "person"):
        forecast = lp.linear_forecaster(lp.fit_linear([train], 1e-6, frame), frame)(test[:, :15], robot, candidates)
        assert forecast.shape == (5, 2, 15, 9, 3)
        assert np.allclose(forecast[:, 0], test[:, 15:], atol=1e-5), frame


def test_the_equivariant_forecast_of_a_turned_scene_is_the_forecast_turned():
    rng = np.random.default_rng(1)
    weights = lp.fit_linear([np.cumsum(0.01 * rng.standard_normal((300, 30, 9, 3)), axis=1)], 1.0)
    forecast = lp.linear_forecaster(weights)
    history = np.cumsum(0.01 * rng.standard_normal((3, 15, 9, 3)), axis=1)
    robot, candidates = np.zeros((3, 15, 2, 3)), np.zeros((3, 1, 2, 3))
    turned = forecast(_turn(history, 0.7), robot, candidates)
    assert np.allclose(turned, _turn(forecast(history, robot, candidates), 0.7), atol=1e-9)
    assert not np.allclose(forecast(history, robot, candidates)[:, 0], history[:, -1:])  # it does forecast motion


def test_the_gate_tells_its_two_sources_apart_whatever_the_heading():
    rng = np.random.default_rng(2)
    low, high = _scenes(300, rng), _scenes(300, rng)
    low[:, :, 5:9, 2] = low[:, :, :1, 2] - 0.5  # wrists and hands below the back: one source
    high[:, :, 5:9, 2] = high[:, :, :1, 2] + 0.3  # above it: the other
    gate = lp.RegimeGate(low, high)
    test_low, test_high = _scenes(50, rng), _scenes(50, rng)
    test_low[:, :, 5:9, 2] = test_low[:, :, :1, 2] - 0.5
    test_high[:, :, 5:9, 2] = test_high[:, :, :1, 2] + 0.3
    assert (gate(test_low) > 0.9).all() and (gate(test_high) < 0.1).all()
    assert np.allclose(gate(_turn(test_low, 1.3)), gate(test_low))  # its features do not see the heading
