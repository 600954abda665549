"""Small helpers the tests share: where things are, the CoMaD snapshot as model inputs, HTTP answers off a socket."""

from __future__ import annotations

import json
import socket
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
SNAPSHOT = SHARED / "data" / "comad_snapshot"
SNAPSHOT_EPISODE = SNAPSHOT / "cabinet" / "HR"
MODEL_STORE = REPO / "model_store"

HR_HUMAN_INDICES = [0, 1, 2, 3, 4, 5, 6, 9, 10]  # 11 recorded points -> the 9 contract joints
ROBOT_KEYPOINT_INDICES = [10, 11]


def snapshot_arrays(stride: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """The snapshot at 15 Hz: human [T, 9, 3] and robot keypoints [T, 2, 3], float32, z-up metres."""
    raw = json.loads((SNAPSHOT_EPISODE / "data.json").read_text())
    human = np.asarray(raw["Person_1"], np.float32)[:, HR_HUMAN_INDICES][::stride]
    robot = np.asarray(raw["Robot"], np.float32)[:, ROBOT_KEYPOINT_INDICES][::stride]
    return human, robot


def snapshot_windows(history: int = 15, horizon: int = 15):
    """Every 30-frame window of the snapshot: (human_hist, robot_hist, robot_future_end, human_future)."""
    human, robot = snapshot_arrays()
    n = len(human) - history - horizon + 1
    hh = np.stack([human[i:i + history] for i in range(n)])
    rh = np.stack([robot[i:i + history] for i in range(n)])
    goal = np.stack([robot[i + history + horizon - 1] for i in range(n)])[:, None]
    fut = np.stack([human[i + history:i + history + horizon] for i in range(n)])
    return hh, rh, goal, fut


def http_answers(sock: socket.socket, count: int) -> list[tuple[int, bytes]]:
    """``count`` HTTP/1.1 answers read off one connection, each as (status, body), framed by their
    Content-Length."""
    data, answers = b"", []
    while len(answers) < count:
        head_end = data.find(b"\r\n\r\n")
        if head_end >= 0:
            head = data[:head_end].decode("latin-1").lower()
            length = int(head.split("content-length: ")[1].split("\r\n")[0])
            if len(data) >= head_end + 4 + length:
                answers.append((int(head.split(" ")[1]), data[head_end + 4: head_end + 4 + length]))
                data = data[head_end + 4 + length:]
                continue
        chunk = sock.recv(65536)
        assert chunk, f"the connection closed after {len(answers)} of {count} answers"
        data += chunk
    return answers
