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


def reach_duration(distance: float, rng: np.random.Generator, base: float = 0.3, per_metre: float = 0.75) -> float:
    """A human reach time for ``distance`` metres: Fitts-like, with person-to-person variation.

    0.2 m takes about 0.45 s (peak 0.83 m/s); 0.6 m about 0.75 s (peak 1.5 m/s): as fast as the
    recorded reaches (wrist speed p90 about 1-1.3 m/s in the mocap clips, more in CoMaD).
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


def excursions(rng: np.random.Generator, t: np.ndarray, rate_hz: float, reach_m: tuple[float, float],
               shape: tuple = (3,), vertical: float = 0.6) -> np.ndarray:
    """Occasional movements away from a plan and back, [T, *shape]: at random times (``rate_hz`` on
    average) the offset goes by min-jerk to a random displacement of ``reach_m`` metres (its vertical
    part scaled by ``vertical``), stays 0.1-0.8 s and returns, at human reach speeds. Recorded people
    gesture, adjust and shift their weight this way between (and during) the task's actions."""
    channel = Channel(np.zeros(shape))
    if rate_hz <= 0 or len(t) == 0:
        return channel.at(t)
    now, end = float(t[0]) + rng.exponential(1.0 / rate_hz), float(t[-1])
    while now < end:
        direction = rng.normal(size=shape)
        if shape == (3,):
            direction[2] *= vertical
        direction /= max(float(np.linalg.norm(direction)), 1e-9)
        offset = direction * rng.uniform(*reach_m)
        out_d = reach_duration(float(np.linalg.norm(offset)), rng)
        channel.move_to(offset, now, out_d)
        back = now + out_d + rng.uniform(0.1, 0.8)
        back_d = reach_duration(float(np.linalg.norm(offset)), rng)
        channel.move_to(np.zeros(shape), back, back_d)
        now = back + back_d + rng.exponential(1.0 / rate_hz)
    return channel.at(t)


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
