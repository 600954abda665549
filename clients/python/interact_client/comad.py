"""A small reader for CoMaD human-robot episodes, for replays and plots on the robot side.

An episode folder holds `data.json`: name -> frames, each a list of [x, y, z] points (120 Hz,
metres, z-up for H-R). `Person_1` has 11 points, of which [0..6, 9, 10] are the model's 9 joints;
`Robot` has 12, of which 10 and 11 are the two end-effector keypoints. Missing markers are stored
as zeros. (The project's own loader does more; this one only needs numpy.)
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

RECORDED_HZ = 120.0
HUMAN_INDICES = [0, 1, 2, 3, 4, 5, 6, 9, 10]
ROBOT_INDICES = [10, 11]


@dataclass(frozen=True)
class Episode:
    """Human joints [T, 9, 3] and robot keypoints [T, 2, 3] at `rate_hz`, with timestamps."""

    name: str
    rate_hz: float
    human: np.ndarray
    robot: np.ndarray

    @property
    def times(self) -> np.ndarray:
        return np.arange(len(self.human)) / self.rate_hz

    @property
    def duration_s(self) -> float:
        return (len(self.human) - 1) / self.rate_hz

    def __len__(self) -> int:
        return len(self.human)

    def resample(self, rate_hz: float) -> "Episode":
        """Every n-th frame, for an integer ratio of rates (120 Hz -> 15 Hz keeps every 8th)."""
        step = self.rate_hz / rate_hz
        if abs(step - round(step)) > 1e-9 or round(step) < 1:
            raise ValueError(f"{rate_hz} Hz does not divide {self.rate_hz} Hz")
        n = int(round(step))
        return Episode(self.name, rate_hz, self.human[::n], self.robot[::n])

    def window(self, end: int, frames: int = 15) -> tuple[np.ndarray, np.ndarray]:
        """The `frames` frames ending at index `end` (inclusive): (human, robot)."""
        start = end - frames + 1
        if start < 0 or end >= len(self):
            raise IndexError(f"window [{start}, {end}] is outside the episode's {len(self)} frames")
        return self.human[start:end + 1], self.robot[start:end + 1]


def from_data(data: dict, name: str = "episode") -> Episode:
    """An Episode from a parsed `data.json` object (H-R format)."""
    missing = [k for k in ("Person_1", "Robot") if k not in data]
    if missing:
        raise ValueError(f"{name}: not a CoMaD H-R episode (missing {', '.join(missing)})")
    person = np.asarray(data["Person_1"], dtype=np.float64)
    robot = np.asarray(data["Robot"], dtype=np.float64)
    if person.ndim != 3 or person.shape[1:] != (11, 3):
        raise ValueError(f"{name}: Person_1 should be [T, 11, 3], got {list(person.shape)}")
    if robot.ndim != 3 or robot.shape[1:] != (12, 3):
        raise ValueError(f"{name}: Robot should be [T, 12, 3], got {list(robot.shape)}")
    n = min(len(person), len(robot))
    return Episode(name, RECORDED_HZ, person[:n, HUMAN_INDICES], robot[:n, ROBOT_INDICES])


def load_episode(path: str | Path) -> Episode:
    """Read an episode folder (or its `data.json` directly)."""
    path = Path(path)
    file = path / "data.json" if path.is_dir() else path
    if not file.is_file():
        raise FileNotFoundError(f"{file}: no data.json here")
    folder = file.parent
    name = "/".join(folder.parts[-2:]) if len(folder.parts) >= 2 else folder.name
    return from_data(json.loads(file.read_text()), name=name)


def missing_frames(episode: Episode) -> np.ndarray:
    """Frames where some joint or keypoint was not tracked (stored as all zeros)."""
    human = np.all(episode.human == 0.0, axis=-1).any(axis=-1)
    robot = np.all(episode.robot == 0.0, axis=-1).any(axis=-1)
    return human | robot
