"""Write the example episode the `/ui` page ships with: the CoMaD snapshot at 15 Hz, compact JSON.

    python clients/examples/make_ui_example.py [EPISODE_DIR] [--out server/ui/static/examples/NAME.json]
                                               [--joints tests/fixtures/comad_cabinet_robot_fit.json]

The page replays it without any upload. Coordinates are rounded to the millimetre (the motion
capture is not more precise than that) to keep the file small. With ``--joints`` (joint angles
fitted to the episode's robot points at its 120 Hz, and the base pose of the fit) the example also
carries the arm's joint angles, so that the page sends them and draws the arm and its clearance.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path.insert(0, str(REPO / "clients" / "python"))

from interact_client.comad import load_episode  # noqa: E402
from interact_client.types import HUMAN_JOINTS, ROBOT_KEYPOINTS  # noqa: E402

SNAPSHOT = REPO.parent / "shared" / "data" / "comad_snapshot" / "cabinet" / "HR"
OUT = REPO / "server" / "ui" / "static" / "examples" / "comad-cabinet-hr.json"
FIT = REPO / "tests" / "fixtures" / "comad_cabinet_robot_fit.json"


def compact(episode_dir: Path, rate_hz: float = 15.0) -> dict:
    episode = load_episode(episode_dir).resample(rate_hz)
    return {
        "name": episode.name,
        "title": f"CoMaD {episode.name} (snapshot, {len(episode)} frames at {rate_hz:g} Hz)",
        "source": "CoMaD (portal-cornell/comad), one H-R episode; 120 Hz recording, every 8th frame",
        "rate_hz": rate_hz,
        "frame": "world, z-up, metres",
        "joints": list(HUMAN_JOINTS),
        "robot_keypoints": list(ROBOT_KEYPOINTS),
        # one row per frame: 9 joints x (x, y, z) flattened, and 2 keypoints x (x, y, z)
        "human": [[round(float(v), 3) for v in frame.ravel()] for frame in episode.human],
        "robot": [[round(float(v), 3) for v in frame.ravel()] for frame in episode.robot],
    }


def with_joints(document: dict, fit_path: Path, recorded_hz: float = 120.0) -> dict:
    """The example with the arm's joint angles (a fit at the recording's rate, resampled alike)."""
    fit = json.loads(fit_path.read_text())
    step = int(round(recorded_hz / document["rate_hz"]))
    joints = fit["joint_positions"][::step][: len(document["human"])]
    base = fit["base_pose_xyz_qxyzw"]
    return {
        **document,
        "robot_name": fit.get("robot", "fr3"),
        "robot_base_pose": {"position": base[:3], "quaternion": base[3:]},
        # one row per frame: the arm's joint angles (rad), fitted to the recorded robot points
        "robot_joint_positions": [[round(float(v), 5) for v in q] for q in joints],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("episode", nargs="?", type=Path, default=SNAPSHOT)
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--joints", type=Path, default=FIT if FIT.is_file() else None)
    args = parser.parse_args(argv)
    document = compact(args.episode)
    if args.joints is not None:
        document = with_joints(document, args.joints)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(document, separators=(",", ":")) + "\n")
    print(f"{args.out}: {len(document['human'])} frames, {args.out.stat().st_size} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
