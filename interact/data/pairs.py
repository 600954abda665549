"""Synthetic two-person windows from single-person motion, for pre-training (the paper's AMASS pairs).

Two random single-person windows are put in one scene: the second person is turned about the vertical
by up to pi/2 (about its own position at "now") and placed at an offset drawn uniformly from
[-1, 3] m along x and along y from the first person, redrawn until no joint of one comes within
0.5 m of any joint of the other in any frame. The partner has no intent towards the person: the pairs
teach motion and the two-agent input layout, not interaction.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence as Seq

import numpy as np

from interact.contract import HISTORY_FRAMES, N_KEYPOINTS, PARTNER_JOINT_INDICES, RATE_HZ, WINDOW_FRAMES
from interact.data.amass import Sequence, resample
from interact.data.windows import Windows, missing_frames

SHIFT_RANGE_M = (-1.0, 3.0)
MAX_ROTATION_RAD = np.pi / 2
MIN_DISTANCE_M = 0.5
MAX_DRAWS = 200


@dataclass
class Placement:
    """How each pair was made: which windows, and where the second person was put."""

    source: np.ndarray  # int32 [N, 2]: the two streams
    start: np.ndarray  # int32 [N, 2]: their first frames (15 Hz)
    offset: np.ndarray  # float32 [N, 2]: second person's "now" position minus the first's (x, y), metres
    rotation: np.ndarray  # float32 [N]: the turn given to the second person, radians
    min_distance: np.ndarray  # float32 [N]: closest approach between the two, metres


def _streams(singles, rate_hz: float) -> tuple[list[np.ndarray], list[int]]:
    """15 Hz streams of every single (all decimation phases of a 120 Hz input), with their owner."""
    streams, owner = [], []
    for k, single in enumerate(singles):
        joints, rate = (single.joints, single.rate_hz) if isinstance(single, Sequence) else (single, rate_hz)
        joints = np.asarray(joints, np.float32)
        ratio = rate / RATE_HZ
        phases = range(int(round(ratio))) if abs(ratio - round(ratio)) < 1e-6 and ratio >= 1 else [0]
        for phase in phases:
            streams.append(resample(joints, rate, RATE_HZ, phase=phase))
            owner.append(k)
    return streams, owner


def _valid_starts(stream: np.ndarray, window: int) -> np.ndarray:
    missing = missing_frames(stream)
    n = len(stream) - window + 1
    if n <= 0:
        return np.zeros(0, np.int64)
    counts = np.concatenate([[0], np.cumsum(missing)])
    return np.flatnonzero(counts[window : window + n] - counts[:n] == 0)


def _closest_approach(a: np.ndarray, b: np.ndarray, chunk: int = 1024) -> np.ndarray:
    """float32 [N]: the smallest distance between any joint of ``a`` and any of ``b`` [N, T, J, 3], per window."""
    out = np.empty(len(a), np.float32)
    for lo in range(0, len(a), chunk):
        pa, pb = a[lo : lo + chunk, :, :, None], b[lo : lo + chunk, :, None, :]
        out[lo : lo + chunk] = np.sqrt(((pa - pb) ** 2).sum(-1)).min(axis=(1, 2, 3))
    return out


def _rot_z(theta: np.ndarray) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    out = np.zeros(theta.shape + (3, 3), np.float32)
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1], out[..., 2, 2] = c, -s, s, c, 1.0
    return out


def pair_sequences(singles: Seq, n_windows: int, rate_hz: float = RATE_HZ, seed: int = 0,
                   task: str = "pairs", names: Seq[str] | None = None) -> tuple[Windows, Placement]:  # fmt: skip
    """``n_windows`` synthetic two-person windows and how each was placed.

    ``singles``: ``Sequence`` objects (each with its own rate) or arrays [T, 9, 3] at ``rate_hz``.
    ``other`` of the result is the second person's LHandOut/RHandOut. Each window's episode is the
    first person's source (``names[k]``, else the Sequence's name, else "single_k"), so splits by
    source stay disjoint.
    """
    rng = np.random.default_rng(seed)
    streams, owner = _streams(singles, rate_hz)
    starts = [_valid_starts(s, WINDOW_FRAMES) for s in streams]
    weight = np.array([len(s) for s in starts], np.float64)
    if weight.sum() == 0:
        raise ValueError("no single-person sequence has a complete 30-frame window at 15 Hz")
    weight /= weight.sum()
    owners = np.asarray(owner)
    n_singles = int(owners.max()) + 1

    def draw_windows(count: int, exclude_owner: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Streams (weighted by their windows) and start frames; with ``exclude_owner``, from another
        single than the given one whenever another single has windows at all."""
        if exclude_owner is None:
            src = rng.choice(len(streams), size=count, p=weight)
        else:
            src = np.empty(count, np.int64)
            for o in np.unique(exclude_owner):
                rows = np.flatnonzero(exclude_owner == o)
                p = np.where(owners == o, 0.0, weight)
                p = weight if p.sum() == 0 else p / p.sum()
                src[rows] = rng.choice(len(streams), size=len(rows), p=p)
        first = np.array([starts[s][rng.integers(len(starts[s]))] for s in src])
        return src, first

    def cut(src: np.ndarray, first: np.ndarray) -> np.ndarray:
        index = np.arange(WINDOW_FRAMES)
        return np.stack([streams[s][f + index] for s, f in zip(src, first)]).astype(np.float32)

    src_a, start_a = draw_windows(n_windows)
    src_b, start_b = draw_windows(n_windows, exclude_owner=owners[src_a])
    a, b = cut(src_a, start_a), cut(src_b, start_b)

    offset = np.zeros((n_windows, 2), np.float32)
    rotation = np.zeros(n_windows, np.float32)
    placed = np.zeros_like(b)
    dist = np.zeros(n_windows, np.float32)
    todo = np.arange(n_windows)
    for _ in range(MAX_DRAWS):
        if len(todo) == 0:
            break
        theta = rng.uniform(-MAX_ROTATION_RAD, MAX_ROTATION_RAD, len(todo)).astype(np.float32)
        shift = rng.uniform(*SHIFT_RANGE_M, (len(todo), 2)).astype(np.float32)
        now_a = a[todo, HISTORY_FRAMES - 1, 0].copy()
        now_b = b[todo, HISTORY_FRAMES - 1, 0].copy()
        now_a[:, 2] = now_b[:, 2] = 0.0
        turned = np.einsum("nij,ntkj->ntki", _rot_z(theta), b[todo] - now_b[:, None, None])
        moved = turned + (now_a + np.concatenate([shift, np.zeros((len(todo), 1), np.float32)], axis=1))[:, None, None]
        gaps = _closest_approach(a[todo], moved)
        ok = gaps >= MIN_DISTANCE_M
        done = todo[ok]
        placed[done], offset[done], rotation[done], dist[done] = moved[ok], shift[ok], theta[ok], gaps[ok]
        todo = todo[~ok]
    if len(todo):
        raise RuntimeError(f"{len(todo)} pairs found no placement at least {MIN_DISTANCE_M} m apart")

    if names is None:
        names = [getattr(single, "name", "") or f"single_{k}" for k, single in enumerate(singles)]
    episode_names = tuple(f"{task}/{names[k]}" for k in range(n_singles))
    windows = Windows(
        human=a,
        other=np.ascontiguousarray(placed[:, :, PARTNER_JOINT_INDICES]),
        teleop=np.zeros((n_windows, WINDOW_FRAMES, N_KEYPOINTS, 3), np.float32),
        has_teleop=np.zeros(n_windows, bool),
        other_is_robot=np.zeros(n_windows, bool),
        task=np.zeros(n_windows, np.int16),
        episode=owners[src_a].astype(np.int32),
        start=start_a.astype(np.int32),
        phase=np.zeros(n_windows, np.int8),
        task_names=(task,),
        episode_names=episode_names,
    )
    placement = Placement(
        source=np.stack([src_a, src_b], axis=1).astype(np.int32),
        start=np.stack([start_a, start_b], axis=1).astype(np.int32),
        offset=offset,
        rotation=rotation,
        min_distance=dist,
    )
    return windows, placement


def pair_windows(singles: Seq, n_windows: int, rate_hz: float = RATE_HZ, seed: int = 0, task: str = "pairs",
                 names: Seq[str] | None = None) -> Windows:  # fmt: skip
    """``n_windows`` synthetic two-person windows (see ``pair_sequences``)."""
    return pair_sequences(singles, n_windows, rate_hz, seed, task, names)[0]
