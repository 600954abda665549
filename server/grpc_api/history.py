"""Per-stream state for planners that send observations at their own sensor rate.

The model wants a fixed window, as its card says: ``history_frames`` frames at ``rate_hz``, oldest
first, ending at the newest observation (15 frames at 15 Hz for the bundled models). Sensors run at
10-1000 Hz with jitter, so each stream keeps a short, time-stamped history and resamples it by
linear interpolation at ``t_now - k / rate_hz`` (k = frames - 1 .. 0) whenever a forecast is due,
after filling the points a tracker lost ([0, 0, 0]) from the observations where they were tracked.
Pure numpy; a rejection's code is the name of the stream status it is answered with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import numpy as np

from server.core import lost_points

DEFAULT_MAX_GAP_S = 0.5
# Timestamps closer than this count as the same instant (float rounding of client clocks).
TIME_EPS_S = 1e-9
# The largest |t| taken. Any clock counting seconds stays far inside it (Unix time is 1.8e9), and
# float64 still tells a 1 kHz sensor's steps apart there (`tolerance` is 0.98 ms at 1e12 s). Unix time
# in milli-, micro- or nanoseconds, or a garbage value, lies beyond it; taken, it would hold the stream
# there, every later observation in seconds being older.
MAX_TIME_S = 1e12


def time_error(t: float) -> str | None:
    """Why ``t`` cannot be an observation's time, or None."""
    if not math.isfinite(t):
        return "must be a finite number of seconds"
    if abs(t) > MAX_TIME_S:
        return (f"t={t!r} is more than {MAX_TIME_S:g} s from its clock's epoch: timestamps are seconds "
                "(Unix time in milli-, micro- or nanoseconds is this large)")
    return None


def tolerance(t: float) -> float:
    """How close two times near ``t`` may be and still count as equal: rounding grows with the epoch."""
    return max(TIME_EPS_S, 8.0 * math.ulp(float(t)))


class Rejected(Exception):
    """An observation the history cannot take; the history is left as it was."""

    def __init__(self, code: str, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.code = code
        self.field = field
        self.message = message


OUT_OF_ORDER = "OUT_OF_ORDER"
DUPLICATE_TIMESTAMP = "DUPLICATE_TIMESTAMP"
INVALID_ARGUMENT = "INVALID_ARGUMENT"


class InsufficientHistory(Exception):
    """The history does not yet cover the model's window."""

    def __init__(self, have_s: float, need_s: float):
        super().__init__(f"{have_s:.3f} s of history observed, {need_s:.3f} s needed")
        self.have_s = have_s
        self.need_s = need_s


def window_times(t_now: float, frames: int, rate_hz: float) -> np.ndarray:
    """The model's sample times for a window ending at ``t_now``, oldest first."""
    return t_now - np.arange(frames - 1, -1, -1, dtype=np.float64) / rate_hz


def interpolate(times: np.ndarray, targets: np.ndarray, *values: np.ndarray) -> list[np.ndarray]:
    """Linear interpolation of each ``values[i]`` array (any trailing shape) at ``targets``, clamped
    at the ends; the arrays share ``times``, so where each target falls is found once for all."""
    n = len(times)
    if n == 1:
        return [np.repeat(v[:1], len(targets), axis=0) for v in values]
    lo = np.clip(np.searchsorted(times, targets, side="right") - 1, 0, n - 2)
    w = np.clip((targets - times[lo]) / (times[lo + 1] - times[lo]), 0.0, 1.0)
    out = []
    for v in values:
        before = v[lo]
        before += (v[lo + 1] - before) * w.reshape((-1,) + (1,) * (v.ndim - 1))
        out.append(before)
    return out


@dataclass
class Window:
    """One resampled model input: what a unary request would carry as its histories."""

    t: float
    human: np.ndarray  # (frames, joints, 3)
    robot: np.ndarray  # (frames, keypoints, 3) or (frames, arm joints) joint positions
    robot_kind: str
    filled_points: int = 0  # observations' points lost ([0, 0, 0]) and filled before resampling


class History:
    """The recent observations of one stream, trimmed to what the next window needs.

    Timestamps must increase strictly; a gap longer than ``max_gap_s`` clears the history (stale
    motion must not be interpolated across), and the observation after the gap starts a new one.
    The robot's representation (keypoints or joint positions) is fixed while the history lasts.
    """

    def __init__(
        self,
        frames: int,
        rate_hz: float,
        human_shape: tuple[int, ...],
        robot_shapes: dict[str, tuple[int, ...]],
        max_gap_s: float = DEFAULT_MAX_GAP_S,
    ):
        self.max_gap_s = float(max_gap_s)
        self.frames = frames
        self.rate_hz = rate_hz
        self.span_s = (frames - 1) / rate_hz
        self.human_shape = tuple(human_shape)
        self.robot_shapes = dict(robot_shapes)
        self.clear()

    @classmethod
    def for_card(cls, card, arm_joints: int, max_gap_s: float = DEFAULT_MAX_GAP_S) -> "History":
        """The history of a model card's window (``history_frames`` at ``rate_hz``, its human joints
        and robot keypoints), for a robot that may send the positions of its ``arm_joints`` joints."""
        return cls(
            frames=card.history_frames,
            rate_hz=card.rate_hz,
            human_shape=(len(card.human_joints), 3),
            robot_shapes={"keypoints": (len(card.robot_keypoints), 3), "joint_positions": (arm_joints,)},
            max_gap_s=max_gap_s,
        )

    def clear(self) -> None:
        self._t = np.empty(0)
        self._human = np.empty((0,) + self.human_shape)
        self._robot = np.empty((0,))
        self.robot_kind: str | None = None
        self._start = 0  # observations live in [_start, _end) of the buffers
        self._end = 0

    def __len__(self) -> int:
        return self._end - self._start

    @property
    def times(self) -> np.ndarray:
        return self._t[self._start: self._end]

    @property
    def last_t(self) -> float | None:
        return float(self._t[self._end - 1]) if len(self) else None

    @property
    def covered_s(self) -> float:
        return float(self._t[self._end - 1] - self._t[self._start]) if len(self) else 0.0

    def check(
        self,
        t: float,
        human: np.ndarray,
        robot: np.ndarray,
        robot_kind: str,
        prefix: str = "",
        max_gap_s: float | None = None,
    ) -> bool:
        """Raise `Rejected` if the observation cannot be added; return whether it would reset.

        ``max_gap_s`` checks against a gap limit about to be set (default: the current one).
        """
        # Runs for every observation of every stream: field names are only spelled out on an error.
        p = f"{prefix}." if prefix else ""
        if human.shape != self.human_shape:
            raise Rejected(INVALID_ARGUMENT, f"{p}human", f"expected shape {list(self.human_shape)}, got {list(human.shape)}")
        if not np.isfinite(human).all():
            raise Rejected(INVALID_ARGUMENT, f"{p}human", "must be finite")
        shape = self.robot_shapes.get(robot_kind)
        if shape is None:
            raise Rejected(INVALID_ARGUMENT, f"{p}robot", f"unknown kind {robot_kind!r}")
        if robot.shape != shape:
            raise Rejected(
                INVALID_ARGUMENT, f"{p}robot_{robot_kind}", f"expected shape {list(shape)}, got {list(robot.shape)}"
            )
        if not np.isfinite(robot).all():
            raise Rejected(INVALID_ARGUMENT, f"{p}robot_{robot_kind}", "must be finite")
        return self.check_time(t, robot_kind, prefix, max_gap_s)

    def check_time(self, t: float, robot_kind: str, prefix: str = "", max_gap_s: float | None = None) -> bool:
        """`check` for arrays already checked (this history's shapes, finite): the time, the robot's kind."""
        max_gap_s = self.max_gap_s if max_gap_s is None else max_gap_s
        p = f"{prefix}." if prefix else ""
        if (error := time_error(t)) is not None:
            raise Rejected(INVALID_ARGUMENT, f"{p}t", error)
        if self._end == self._start:
            return False
        last = float(self._t[self._end - 1])
        if abs(t - last) <= tolerance(t):
            raise Rejected(DUPLICATE_TIMESTAMP, f"{p}t", f"t={t!r} repeats the previous observation's time")
        if t < last:
            raise Rejected(OUT_OF_ORDER, f"{p}t", f"t={t!r} is older than the previous observation (t={last!r})")
        if t - last > max_gap_s:
            return True
        if robot_kind != self.robot_kind:
            raise Rejected(
                INVALID_ARGUMENT, f"{p}robot_{robot_kind}",
                f"this stream's robot history is {self.robot_kind}; keep sending {self.robot_kind}",
            )
        return False

    def check_burst(self, t: np.ndarray, robot_kind: str, prefix: str = "observations",
                    max_gap_s: float | None = None) -> bool:
        """`check_time` for several observations at once (arrays already checked): times increase
        strictly and no two follow each other by more than the gap limit; return whether the first one
        resets the history."""
        max_gap_s = self.max_gap_s if max_gap_s is None else max_gap_s
        steps = np.diff(t)
        if len(steps):
            same = np.maximum(TIME_EPS_S, 8.0 * np.spacing(np.abs(t[1:])))  # `tolerance` of each time
            bad = np.flatnonzero(~(steps > same))
            if len(bad):
                i = int(bad[0]) + 1
                raise Rejected(INVALID_ARGUMENT, f"{prefix}.t",
                               f"t[{i}]={float(t[i])!r} is not after t[{i - 1}]={float(t[i - 1])!r}: times must increase strictly")
            far = np.flatnonzero(steps > max_gap_s)
            if len(far):
                i = int(far[0]) + 1
                raise Rejected(INVALID_ARGUMENT, f"{prefix}.t",
                               f"t[{i}] is {steps[i - 1]:.3f} s after t[{i - 1}], more than the {max_gap_s:g} s gap "
                               "that restarts the history: send the observations after a gap in a message of their own")
        return self.check_time(float(t[0]), robot_kind, prefix, max_gap_s)

    def extend(self, t: np.ndarray, human: np.ndarray, robot: np.ndarray, robot_kind: str, reset: bool) -> None:
        """Append several observations that `check_burst` accepted (``reset``: what it answered)."""
        if reset or not len(self):
            self._restart(robot_kind, robot.shape[1:])
        n = len(t)
        self._reserve(n)
        end = self._end + n
        self._t[self._end: end] = t
        self._human[self._end: end] = human
        self._robot[self._end: end] = robot
        self._end = end
        self._trim()

    def add(self, t: float, human: np.ndarray, robot: np.ndarray, robot_kind: str, prefix: str = "",
            reset: bool | None = None) -> bool:
        """Append one observation; return True if a gap made it start a new history.

        ``reset``: what `check` just answered for this very observation (skips checking it twice).
        """
        human = np.asarray(human, dtype=np.float64)
        robot = np.asarray(robot, dtype=np.float64)
        t = float(t)
        if reset is None:
            reset = self.check(t, human, robot, robot_kind, prefix)
        if reset or not len(self):
            self._restart(robot_kind, robot.shape)
        self._append(t, human, robot)
        self._trim()
        return reset

    def _restart(self, robot_kind: str, robot_shape: tuple[int, ...]) -> None:
        """An empty history whose robot is sent as ``robot_kind``, each observation's of ``robot_shape``."""
        self.clear()
        self.robot_kind = robot_kind
        self._robot = np.empty((0,) + tuple(robot_shape))

    def _reserve(self, more: int) -> None:
        """Room for ``more`` observations after the last one."""
        if self._end + more <= len(self._t):
            return
        n = len(self)
        if 0 < n <= self._start and n + more <= len(self._t):  # half the buffer or more is dead: move the live part down
            for a in (self._t, self._human, self._robot):
                a[:n] = a[self._start: self._end]
        else:  # grow geometrically: amortised O(1) appends
            cap = max(16, 2 * (n + more - 1))
            self._t, self._human, self._robot = (
                _grow(a[self._start: self._end], cap) for a in (self._t, self._human, self._robot)
            )
        self._start, self._end = 0, n

    def _append(self, t: float, human: np.ndarray, robot: np.ndarray) -> None:
        self._reserve(1)
        self._t[self._end] = t
        self._human[self._end] = human
        self._robot[self._end] = robot
        self._end += 1

    def _trim(self) -> None:
        """Forget observations before the last one at or before the window's oldest sample time."""
        t = self.times
        newest = float(t[-1])
        oldest = newest - self.span_s - tolerance(newest)
        self._start += max(0, int(t.searchsorted(oldest, side="right")) - 1)

    def window(self) -> Window:
        """The model's window ending at the newest observation; `InsufficientHistory` if it is short."""
        if not len(self):
            raise InsufficientHistory(0.0, self.span_s)
        t = self.times
        targets = window_times(t[-1], self.frames, self.rate_hz)
        if t[0] > targets[0] + tolerance(t[-1]):
            raise InsufficientHistory(self.covered_s, self.span_s)
        human, filled = lost_points.interpolate(self._human[self._start: self._end], t)
        robot = self._robot[self._start: self._end]
        if self.robot_kind == "keypoints":  # joint states are never lost this way
            robot, filled_robot = lost_points.interpolate(robot, t)
            filled += filled_robot
        human, robot = interpolate(t, targets, human, robot)
        return Window(t=float(t[-1]), human=human, robot=robot, robot_kind=self.robot_kind, filled_points=filled)


def _grow(a: np.ndarray, capacity: int) -> np.ndarray:
    out = np.empty((capacity,) + a.shape[1:], dtype=a.dtype)
    out[: len(a)] = a
    return out


class RateGate:
    """Decides which observations are due a forecast: all of them, or at most ``max_rate_hz``.

    Measured on the observations' own clock, so the output rate follows the sensor time the planner
    reasons in, not the network's timing.
    """

    def __init__(self, max_rate_hz: float = 0.0):
        self.max_rate_hz = float(max_rate_hz)
        self._last: float | None = None

    def due(self, t: float) -> bool:
        if self.max_rate_hz <= 0 or self._last is None or t < self._last:
            return True
        return t - self._last >= 1.0 / self.max_rate_hz - tolerance(t)

    def mark(self, t: float) -> None:
        self._last = t

    def reset(self) -> None:
        self._last = None


T = TypeVar("T")


@dataclass
class LatestSlot(Generic[T]):
    """Holds the newest due job only: a newer one replaces it (latest wins) and is counted as a skip."""

    _item: T | None = None
    skipped: int = field(default=0)

    def put(self, item: T) -> bool:
        """Store ``item``; return True if it superseded one that was never taken."""
        superseded = self._item is not None
        if superseded:
            self.skipped += 1
        self._item = item
        return superseded

    def take(self) -> tuple[T | None, int]:
        """The newest job and how many were skipped before it; empties the slot."""
        item, skipped = self._item, self.skipped
        self._item, self.skipped = None, 0
        return item, skipped

    def __bool__(self) -> bool:
        return self._item is not None
