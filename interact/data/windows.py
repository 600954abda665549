"""Training windows: 30 frames at 15 Hz (15 observed + 15 forecast), stacked into plain arrays.

A ``Windows`` holds N windows as a few contiguous float32 arrays (no per-window objects), so a set of
100k windows is about 0.5 GB. Each window keeps which task and which episode it came from (integer
codes into name tuples), so splits stay by episode and metrics can be reported per task.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, fields, replace
from typing import Iterable, Sequence

import numpy as np

from interact.contract import (
    CAPTURE_STRIDE,
    HISTORY_FRAMES,
    N_JOINTS,
    N_KEYPOINTS,
    PARTNER_JOINT_INDICES,
    RATE_HZ,
    WINDOW_FRAMES,
)
from interact.data.comad import Episode

SPLIT_NAMES = ("train", "val", "test")
SPLIT_RATIOS = (8, 1, 1)


@dataclass
class Windows:
    """N windows of ``WINDOW_FRAMES`` frames at 15 Hz, world frame (z-up, metres).

    ``human[:, :15]`` is the history (the last of it is "now"), ``human[:, 15:]`` the future to forecast.
    """

    human: np.ndarray  # float32 [N, 30, 9, 3]
    other: np.ndarray  # float32 [N, 30, 2, 3]: partner's hands (HH) or robot keypoints (HR)
    teleop: np.ndarray  # float32 [N, 30, 2, 3]: tele-operator wrist/hand, zeros where has_teleop is False
    has_teleop: np.ndarray  # bool [N]
    other_is_robot: np.ndarray  # bool [N]: which input layer the other agent goes through
    task: np.ndarray  # int16 [N], codes into task_names (plain names; the kind is other_is_robot)
    episode: np.ndarray  # int32 [N], codes into episode_names
    start: np.ndarray  # int32 [N]: first frame of the window, in 15 Hz frames of its phase
    phase: np.ndarray  # int8 [N]: which of the 8 capture-frame offsets the 15 Hz stream starts at
    task_names: tuple[str, ...] = ()
    episode_names: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.human)

    @property
    def nbytes(self) -> int:
        return sum(getattr(self, f.name).nbytes for f in fields(self) if isinstance(getattr(self, f.name), np.ndarray))

    @property
    def history(self) -> np.ndarray:
        return self.human[:, :HISTORY_FRAMES]

    @property
    def future(self) -> np.ndarray:
        return self.human[:, HISTORY_FRAMES:]

    def task_of(self, i: int) -> str:
        return self.task_names[self.task[i]]

    def episode_of(self, i: int) -> str:
        return self.episode_names[self.episode[i]]

    def subset(self, index) -> "Windows":
        """The windows at ``index`` (a bool mask or integer indices); name tables are kept."""
        arrays = {f.name: getattr(self, f.name)[index] for f in fields(self) if not f.name.endswith("_names")}
        return replace(self, **arrays)

    def where_task(self, *tasks: str, kind: str | None = None) -> "Windows":
        """The windows of ``tasks``; ``kind`` ("HH"/"HR") tells apart tasks both kinds share (tabletop)."""
        codes = [self.task_names.index(t) for t in tasks if t in self.task_names]
        mask = np.isin(self.task, codes)
        if kind is not None:
            mask &= self.other_is_robot == (kind == "HR")
        return self.subset(mask)

    @staticmethod
    def empty() -> "Windows":
        return Windows(
            human=np.zeros((0, WINDOW_FRAMES, N_JOINTS, 3), np.float32),
            other=np.zeros((0, WINDOW_FRAMES, N_KEYPOINTS, 3), np.float32),
            teleop=np.zeros((0, WINDOW_FRAMES, N_KEYPOINTS, 3), np.float32),
            has_teleop=np.zeros(0, bool),
            other_is_robot=np.zeros(0, bool),
            task=np.zeros(0, np.int16),
            episode=np.zeros(0, np.int32),
            start=np.zeros(0, np.int32),
            phase=np.zeros(0, np.int8),
        )


# --- episodes -> windows ---------------------------------------------------------------------------


def downsample(episode: Episode, phase: int = 0, rate_hz: float = RATE_HZ) -> Episode:
    """The episode at ``rate_hz`` (every 8th frame from 120 Hz), starting at capture frame ``phase``.

    The 8 phases give 8 disjoint 15 Hz streams of one recording: a cheap, exact augmentation.
    """
    stride = int(round(episode.rate_hz / rate_hz))
    if abs(episode.rate_hz / stride - rate_hz) > 1e-6:
        raise ValueError(f"cannot downsample {episode.rate_hz} Hz to {rate_hz} Hz by an integer stride")
    if not 0 <= phase < stride:
        raise ValueError(f"phase must be in [0, {stride}), got {phase}")
    take = slice(phase, None, stride)
    return replace(
        episode,
        human=episode.human[take],
        other=episode.other[take],
        teleop=None if episode.teleop is None else episode.teleop[take],
        partner_human=None if episode.partner_human is None else episode.partner_human[take],
        rate_hz=episode.rate_hz / stride,
        markers=None,
    )


def _resample_points(points: np.ndarray, at: np.ndarray) -> np.ndarray:
    """``points`` [T, J, 3] read at fractional frames ``at`` by linear interpolation; a point is
    missing (all zero) where a frame it is read from is missing."""
    lo = np.floor(at).astype(np.int64)
    hi = np.minimum(lo + 1, len(points) - 1)
    w = (at - lo).astype(np.float32)[:, None, None]
    out = (1.0 - w) * points[lo] + w * points[hi]
    gone = np.all(points == 0, axis=-1)  # [T, J]
    out[gone[lo] | (gone[hi] & (w[:, :, 0] > 0))] = 0.0
    return out.astype(np.float32)


def time_scaled(episode: Episode, speed: float) -> Episode:
    """The episode played ``speed`` times as fast (or slow, below 1), at its own rate: every agent
    alike, so who moves when stays as recorded. Recorded people do the same things at many tempos;
    generated ones move at the tempo their planner was given."""
    if speed <= 0:
        raise ValueError(f"speed must be positive, got {speed}")
    n = int(np.floor((len(episode.human) - 1) / speed)) + 1
    at = np.arange(n) * speed
    scale = lambda a: None if a is None else _resample_points(a, at)  # noqa: E731
    return replace(episode, human=scale(episode.human), other=scale(episode.other), teleop=scale(episode.teleop),
                   partner_human=scale(episode.partner_human), name=f"{episode.name}~x{speed:g}", markers=None)


def role_swap(episode: Episode) -> Episode:
    """The HH episode seen from the partner: Person_2 is forecast, Person_1's hands are the other agent."""
    if episode.kind != "HH" or episode.partner_human is None:
        raise ValueError("role swap needs an HH episode with partner_human")
    return replace(
        episode,
        human=episode.partner_human,
        partner_human=episode.human,
        other=episode.human[:, PARTNER_JOINT_INDICES],
        name=episode.name + "~swap",
        subjects={"Person_1": episode.subjects.get("Person_2"), "Person_2": episode.subjects.get("Person_1")},
        markers=None,
    )


def missing_frames(points: np.ndarray) -> np.ndarray:
    """bool [T]: frames in which some point of ``points`` [T, J, 3] is all-zero (a missing marker)."""
    return np.any(np.all(points == 0, axis=-1), axis=-1)


def _window_starts(missing: np.ndarray, window: int, stride: int) -> np.ndarray:
    """Start frames of the windows of ``window`` frames (every ``stride``) with no missing frame."""
    n_windows = len(missing) - window + 1
    if n_windows <= 0:
        return np.zeros(0, np.int64)
    counts = np.concatenate([[0], np.cumsum(missing)])
    bad = counts[window : window + n_windows] - counts[:n_windows]
    starts = np.arange(0, n_windows, stride)
    return starts[bad[starts] == 0]


def _stack(series: np.ndarray, starts: np.ndarray, window: int) -> np.ndarray:
    index = starts[:, None] + np.arange(window)[None, :]
    return np.ascontiguousarray(series[index], dtype=np.float32)


def episode_windows(
    episode: Episode,
    phases: Sequence[int] = (0,),
    window: int = WINDOW_FRAMES,
    stride: int = 1,
    role_swapped: bool = False,
) -> Windows:
    """All complete windows of one episode (given at 120 Hz or already at 15 Hz).

    A window is skipped if any joint of the person or of the other agent is all-zero in any of its
    frames. Missing tele-operator points do not drop the window; they clear ``has_teleop``.
    ``role_swapped`` adds the HH windows with the roles swapped (see ``role_swap``).
    """
    sources = [episode]
    if role_swapped:
        sources.append(role_swap(episode))
    parts = []
    for source in sources:
        for phase in phases:
            if abs(source.rate_hz - RATE_HZ) < 1e-9:
                if phase != 0:
                    raise ValueError("an episode already at 15 Hz has only phase 0")
                low = source
            else:
                low = downsample(source, phase)
            missing = missing_frames(low.human) | missing_frames(low.other)
            starts = _window_starts(missing, window, stride)
            n = len(starts)
            if n == 0:
                continue
            if low.teleop is not None:
                teleop = _stack(low.teleop, starts, window)
                has_teleop = ~missing_frames(teleop.reshape(-1, N_KEYPOINTS, 3)).reshape(n, window).any(axis=1)
                teleop[~has_teleop] = 0.0
            else:
                teleop = np.zeros((n, window, N_KEYPOINTS, 3), np.float32)
                has_teleop = np.zeros(n, bool)
            parts.append(
                Windows(
                    human=_stack(low.human, starts, window),
                    other=_stack(low.other, starts, window),
                    teleop=teleop,
                    has_teleop=has_teleop,
                    other_is_robot=np.full(n, low.kind == "HR"),
                    task=np.zeros(n, np.int16),
                    episode=np.zeros(n, np.int32),
                    start=starts.astype(np.int32),
                    phase=np.full(n, phase, np.int8),
                    task_names=(low.task,),
                    episode_names=(low.key,),
                )
            )
    return concat(parts)


def make_windows(
    episodes: Iterable[Episode],
    phases: Sequence[int] = (0,),
    role_swapped: bool = False,
    stride: int = 1,
) -> Windows:
    """Windows of many episodes, concatenated. ``phases=range(8)`` uses every 120 Hz frame.

    ``role_swapped`` applies to HH episodes only (HR episodes have no second human to forecast).
    """
    return concat(
        [
            episode_windows(ep, phases=phases, stride=stride, role_swapped=role_swapped and ep.kind == "HH")
            for ep in episodes
        ]
    )


def concat(parts: Sequence[Windows]) -> Windows:
    """One ``Windows`` from several; task and episode codes are re-mapped onto merged name tables."""
    parts = [p for p in parts if len(p)]
    if not parts:
        return Windows.empty()
    task_names: list[str] = []
    episode_names: list[str] = []
    task_codes, episode_codes = [], []
    for part in parts:
        t_map = np.array([_intern(task_names, name) for name in part.task_names], np.int64)
        e_map = np.array([_intern(episode_names, name) for name in part.episode_names], np.int64)
        task_codes.append(t_map[part.task].astype(np.int16))
        episode_codes.append(e_map[part.episode].astype(np.int32))
    arrays = {
        f.name: np.concatenate([getattr(p, f.name) for p in parts])
        for f in fields(Windows)
        if not f.name.endswith("_names") and f.name not in ("task", "episode")
    }
    return Windows(
        **arrays,
        task=np.concatenate(task_codes),
        episode=np.concatenate(episode_codes),
        task_names=tuple(task_names),
        episode_names=tuple(episode_names),
    )


def _intern(table: list[str], name: str) -> int:
    try:
        return table.index(name)
    except ValueError:
        table.append(name)
        return len(table) - 1


# --- splits ----------------------------------------------------------------------------------------


def split_counts(n: int, ratios: Sequence[int] = SPLIT_RATIOS) -> tuple[int, ...]:
    """How many of ``n`` episodes go to each split: 10 -> (8, 1, 1), 3 -> (1, 1, 1), 2 -> (1, 0, 1).

    Each later split with a non-zero ratio gets at least one episode as long as one is left for the
    first (test before val); a zero ratio always gets none.
    """
    total = sum(ratios)
    counts = [int(np.floor(n * r / total)) for r in ratios]
    counts[0] = 0
    for k in reversed(range(1, len(ratios))):
        if ratios[k] and counts[k] == 0 and n - sum(counts) > 1:
            counts[k] = 1
    counts[0] = n - sum(counts)
    return tuple(counts)


def split_episodes(
    episodes: Sequence[Episode], seed: int = 0, ratios: Sequence[int] = SPLIT_RATIOS
) -> dict[str, list[Episode]]:
    """Train/val/test by episode, 8:1:1 within each task, the same for the same names and seed.

    The shuffle of a task depends only on the seed, the task name and the sorted episode names, so
    adding episodes of another task does not move anyone.
    """
    out: dict[str, list[Episode]] = {name: [] for name in SPLIT_NAMES}
    by_task: dict[str, list[Episode]] = {}
    for ep in episodes:
        by_task.setdefault(ep.task, []).append(ep)
    for task in sorted(by_task):
        group = sorted(by_task[task], key=lambda e: e.key)
        if len({e.key for e in group}) != len(group):
            raise ValueError(f"task {task!r} has episodes with the same name; splits need unique names")
        rng = np.random.default_rng([seed, zlib.crc32(task.encode())])
        order = rng.permutation(len(group))
        counts = split_counts(len(group), ratios)
        edges = np.cumsum((0,) + counts)
        for name, lo, hi in zip(SPLIT_NAMES, edges[:-1], edges[1:]):
            out[name] += [group[i] for i in sorted(order[lo:hi])]
    return out


# --- sizes -----------------------------------------------------------------------------------------


def n_windows(n_frames_120hz: int, phase: int = 0, window: int = WINDOW_FRAMES) -> int:
    """How many stride-1 windows an episode of ``n_frames_120hz`` capture frames gives (no missing data)."""
    n_low = len(range(phase, n_frames_120hz, CAPTURE_STRIDE))
    return max(0, n_low - window + 1)
