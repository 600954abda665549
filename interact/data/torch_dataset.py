"""A thin torch view of ``Windows`` (the only module of ``interact.data`` that imports torch)."""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from interact.contract import HISTORY_FRAMES
from interact.data.windows import Windows


class WindowDataset(Dataset):
    """Items are dicts of tensors: history/future of the person, of the other agent, the
    tele-operator's points with their flag, whether the other agent is a robot, and the task code.
    Arrays are shared with ``windows`` (no copy until a batch is built)."""

    def __init__(self, windows: Windows):
        self.windows = windows

    def __len__(self) -> int:
        return len(self.windows)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        w = self.windows
        return {
            "human_history": torch.from_numpy(np.ascontiguousarray(w.human[i, :HISTORY_FRAMES])),
            "human_future": torch.from_numpy(np.ascontiguousarray(w.human[i, HISTORY_FRAMES:])),
            "other_history": torch.from_numpy(np.ascontiguousarray(w.other[i, :HISTORY_FRAMES])),
            "other_future": torch.from_numpy(np.ascontiguousarray(w.other[i, HISTORY_FRAMES:])),
            "teleop": torch.from_numpy(np.ascontiguousarray(w.teleop[i])),
            "has_teleop": torch.tensor(bool(w.has_teleop[i])),
            "other_is_robot": torch.tensor(bool(w.other_is_robot[i])),
            "task": torch.tensor(int(w.task[i])),
        }
