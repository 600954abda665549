"""What lost markers do to a forecast, and what filling them does: the bundled graph on the CoMaD snapshot.

    python benchmarks/lost_points.py    # seconds; writes benchmarks/results/lost_points.{md,json}

Motion-capture exports write a lost marker as [0, 0, 0]. Every window of the snapshot (128, all 8
capture phases) is sent through the bundled graph as ONNX Runtime runs it in the server: intact, with
a share of its history points set to [0, 0, 0] (seeded), and with those points filled by the
server's own ``server.core.lost_points.fill``. Zero velocity is computed from the history as sent,
as a user comparing against "the last pose" would.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from interact import contract as C, real  # noqa: E402
from server.core import lost_points  # noqa: E402

T = C.HISTORY_FRAMES
CASES = (  # (label, share of points lost, which frames)
    ("nothing lost", 0.0, "all"),
    ("5% of the points lost, not in the last frame", 0.05, "before"),
    ("20% of the last frame's points lost", 0.2, "last"),
)


def lose(history: np.ndarray, share: float, frames: str, rng: np.random.Generator) -> np.ndarray:
    gone = rng.random(history.shape[:3]) < share  # [N, T, J]
    if frames == "before":
        gone[:, -1] = False
    elif frames == "last":
        gone[:, :-1] = False
    out = history.copy()
    out[gone] = 0.0
    return out


def fde_mm(pred: np.ndarray, truth: np.ndarray) -> float:
    return float(np.linalg.norm(pred[:, -1] - truth[:, -1], axis=-1).mean() * 1000)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--graph", type=Path, default=REPO / "model_store" / "interact" / "1" / "model.onnx")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results")
    args = parser.parse_args(argv)
    forecast = real.onnx_forecaster(args.graph)
    windows = real.snapshot_windows()
    human, robot = np.asarray(windows.human, np.float32), np.asarray(windows.other, np.float32)
    history, truth = human[:, :T], human[:, T:]
    goal = robot[:, None, -1]  # the robot's recorded keypoints 1 s ahead
    rng = np.random.default_rng(0)
    rows = []
    for label, share, frames in CASES:
        sent = lose(history, share, frames, rng)
        filled = np.stack([lost_points.fill(h, "human_history", C.HUMAN_JOINTS)[0] for h in sent])
        rows.append({
            "case": label,
            "points_lost": int(lost_points.lost(sent).sum()),
            "as_sent_mm": fde_mm(forecast(sent, robot[:, :T], goal)[:, 0], truth),
            "filled_mm": fde_mm(forecast(filled, robot[:, :T], goal)[:, 0], truth),
            "zero_velocity_as_sent_mm": fde_mm(sent[:, -1:], truth),
        })
    lines = [
        "# Lost markers: the bundled model on the CoMaD snapshot, as sent and filled", "",
        f"Command: `python benchmarks/lost_points.py` (2-core CPU). Graph: `{args.graph.relative_to(REPO)}`. "
        f"FDE at 1 s over the 9 joints, mm, on the snapshot's {len(history)} windows; points set to "
        "[0, 0, 0] at random (seed 0); *filled*: by `server.core.lost_points.fill`, as the server does.", "",
        "| history | points lost | as sent | filled | zero velocity, as sent |", "|---|---:|---:|---:|---:|",
    ]
    lines += [f"| {r['case']} | {r['points_lost']} | {r['as_sent_mm']:.1f} | {r['filled_mm']:.1f} | "
              f"{r['zero_velocity_as_sent_mm']:.1f} |" for r in rows]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "lost_points.md").write_text("\n".join(lines) + "\n")
    (args.out / "lost_points.json").write_text(json.dumps(rows, indent=2) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
