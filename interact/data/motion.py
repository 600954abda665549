"""Motion primitives for synthetic data: minimum-jerk submovements and smooth noise.

Human point-to-point reaches follow the minimum-jerk profile (Flash & Hogan 1985): a bell-shaped speed
whose peak is 1.875 x distance / duration. A change of goal during a movement is modelled the way
Flash & Henis (1991) describe it, by superposing a second submovement from the old goal to the new one;
the path stays smooth (continuous velocity and acceleration) however the submovements overlap.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

MINJERK_PEAK_SPEED_FACTOR = 1.875  # peak speed = factor * distance / duration


def minjerk(tau: np.ndarray) -> np.ndarray:
    """The minimum-jerk position profile s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5, clipped to [0, 1]."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))


def reach_duration(distance: float, rng: np.random.Generator, base: float = 0.42, per_metre: float = 0.95) -> float:
    """A human reach time for ``distance`` metres: Fitts-like, with person-to-person variation.

    0.2 m takes about 0.6 s (peak 0.6 m/s); 0.6 m about 1.0 s (peak 1.1 m/s).
    """
    return float((base + per_metre * distance) * rng.uniform(0.85, 1.2))


@dataclass
class Channel:
    """A signal built from superposed minimum-jerk steps: value(t) = start + sum_k delta_k s((t - t_k) / D_k).

    Steps are kept relative to the *goal* of the previous step (not to where the signal is when the
    step begins), so ``goal`` is always where the signal ends up.
    """

    start: np.ndarray
    steps: list = field(default_factory=list)  # (t0, duration, delta)

    def __post_init__(self) -> None:
        self.start = np.asarray(self.start, dtype=np.float64)
        self.goal = self.start.copy()

    def move_to(self, target, t0: float, duration: float) -> None:
        """Start moving towards ``target`` at ``t0``, arriving ``duration`` later (unless redirected)."""
        target = np.asarray(target, dtype=np.float64)
        delta = target - self.goal
        if np.any(delta != 0):
            self.steps.append((float(t0), max(float(duration), 1e-3), delta))
        self.goal = target

    def at(self, t: np.ndarray) -> np.ndarray:
        """The signal at times ``t`` [T]: [T, *shape]."""
        t = np.asarray(t, dtype=np.float64)
        out = np.broadcast_to(self.start, t.shape + self.start.shape).copy()
        for t0, duration, delta in self.steps:
            s = minjerk((t - t0) / duration)
            out += s.reshape(s.shape + (1,) * self.start.ndim) * delta
        return out

    def value(self, t: float) -> np.ndarray:
        return self.at(np.array([t]))[0]


def smooth_noise(
    rng: np.random.Generator, t: np.ndarray, shape: tuple, amplitude: float, f_lo: float = 0.1, f_hi: float = 0.6
) -> np.ndarray:
    """Band-limited wander [T, *shape]: a few random sinusoids per component, RMS about ``amplitude``."""
    n = int(np.prod(shape)) if shape else 1
    k = 3
    freq = rng.uniform(f_lo, f_hi, (k, n))
    phase = rng.uniform(0, 2 * np.pi, (k, n))
    amp = rng.uniform(0.5, 1.0, (k, n))
    amp *= amplitude * np.sqrt(2.0 / (amp**2).sum(axis=0, keepdims=True))
    wave = (amp[None] * np.sin(2 * np.pi * freq[None] * t[:, None, None] + phase[None])).sum(axis=1)
    return wave.reshape((len(t),) + tuple(shape))
