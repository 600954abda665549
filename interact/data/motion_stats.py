"""Statistics that tell recorded motion from generated motion, for calibrating the generator.

Each function takes one person's joints [T, 9, 3] (z-up, metres, contract order) at its capture rate
and returns plain numbers; ``compare`` puts several named sets side by side. The figures are the ones a
forecaster is sensitive to: how often and how long people keep still, how fast and how abruptly
wrists and hands move, whether they carry a movement on or come back the way they went, how far they reach, body proportions, marker noise, and (for human-robot
data) where the person stands relative to the robot.
"""

from __future__ import annotations

import numpy as np

from interact.contract import RATE_HZ
from interact.data.amass import resample

HANDS = (5, 6, 7, 8)  # LWristOut, RWristOut, LHandOut, RHandOut
STILL_M_S = 0.05  # a frame is still when every wrist and hand moves slower than this
TURN_MIN_M = 0.05  # a hand's last and next second count towards "comes back" when both travel this far


def _speeds(joints: np.ndarray, rate_hz: float) -> np.ndarray:
    """Per-frame speed of each joint [T-1, 9], m/s."""
    return np.linalg.norm(np.diff(joints, axis=0), axis=-1) * rate_hz


def _runs(mask: np.ndarray) -> np.ndarray:
    """Lengths of the runs of True in a 1-d mask."""
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return edges[1::2] - edges[::2]


def sequence_stats(joints: np.ndarray, rate_hz: float, robot: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Raw samples of each statistic for one sequence (pooled later over many)."""
    joints = np.asarray(joints, np.float64)
    ok = ~np.all(joints == 0, axis=-1).any(-1)  # frames with every joint present
    low = resample(joints, rate_hz, RATE_HZ) if rate_hz != RATE_HZ else joints
    low_ok = ~np.all(low == 0, axis=-1).any(-1)
    both = low_ok[1:] & low_ok[:-1]
    speed = _speeds(low, RATE_HZ)[both][:, HANDS]  # [n, 4]
    still = (speed.max(-1) < STILL_M_S) if len(speed) else np.zeros(0, bool)
    acc = np.linalg.norm(np.diff(low, 2, axis=0), axis=-1) * RATE_HZ**2
    acc = acc[low_ok[2:] & low_ok[1:-1] & low_ok[:-2]][:, HANDS]
    full = joints[ok]
    ahead = int(RATE_HZ)  # 1 s at 15 Hz
    lasting = low_ok[ahead:] & low_ok[:-ahead]
    travel = np.linalg.norm(low[ahead:] - low[:-ahead], axis=-1)[lasting]  # [n, 9]: zero velocity's error
    around = low_ok[2 * ahead:] & low_ok[ahead:-ahead] & low_ok[:-2 * ahead]
    last = (low[ahead:-ahead] - low[:-2 * ahead])[around][:, HANDS]  # [n, 4, 3]: the second before each frame
    nxt = (low[2 * ahead:] - low[ahead:-ahead])[around][:, HANDS]  # and the second after it
    last_m, next_m = np.linalg.norm(last, axis=-1), np.linalg.norm(nxt, axis=-1)  # [n, 4]
    both_move = (last_m > TURN_MIN_M) & (next_m > TURN_MIN_M)
    out = {
        "travel_1s": travel[:, HANDS].ravel(),
        "turn_cosine": (last * nxt).sum(-1)[both_move] / (last_m * next_m)[both_move],
        "zero_velocity_fde": travel.mean(-1),
        "hand_speed": speed.ravel(),
        "hand_acc": acc.ravel(),
        "still": still.astype(np.float64),
        "pause_s": _runs(still) / RATE_HZ,
        "reach": np.concatenate([np.linalg.norm(full[:, 5] - full[:, 1], axis=-1),
                                 np.linalg.norm(full[:, 6] - full[:, 2], axis=-1)]),
        "upper_arm": np.concatenate([np.linalg.norm(full[:, 3] - full[:, 1], axis=-1),
                                     np.linalg.norm(full[:, 4] - full[:, 2], axis=-1)]),
        "forearm": np.concatenate([np.linalg.norm(full[:, 5] - full[:, 3], axis=-1),
                                   np.linalg.norm(full[:, 6] - full[:, 4], axis=-1)]),
        "shoulder_width": np.linalg.norm(full[:, 1] - full[:, 2], axis=-1),
        "jitter_capture": _jitter(joints, ok),
        "jitter_15hz": _jitter(low, low_ok),
        "held_frames": _held(joints, ok),
    }
    if robot is not None:
        robot = np.asarray(robot, np.float64)
        r_ok = ok & ~np.all(robot == 0, axis=-1).any(-1)
        d = robot[r_ok][:, 1, :2] - joints[r_ok][:, 0, :2]
        out["robot_distance"] = np.linalg.norm(d, axis=-1)
    return out


def _jitter(joints: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """High-frequency noise per marker: |x[t-1] - 2 x[t] + x[t+1]| / sqrt(6) on frames that are not
    moving fast (the second difference of white noise of std s has std s * sqrt(6)), metres."""
    if len(joints) < 3:
        return np.zeros(0)
    d2 = np.linalg.norm(joints[:-2] - 2 * joints[1:-1] + joints[2:], axis=-1) / np.sqrt(6.0)  # [T-2, 9]
    d1 = np.linalg.norm(joints[2:] - joints[:-2], axis=-1)
    valid = ok[:-2] & ok[1:-1] & ok[2:]
    calm = d1 < np.median(d1[valid]) if valid.any() else valid[:, None]
    return d2[valid[:, None] & calm]


def _held(joints: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """1 where a marker repeats its previous value exactly (a capture system holding a lost marker)."""
    same = np.all(joints[1:] == joints[:-1], axis=-1) & (ok[1:] & ok[:-1])[:, None]
    return same.astype(np.float64).ravel()


def pooled(samples: list[dict[str, np.ndarray]]) -> dict[str, float]:
    """Summary numbers over many sequences' samples."""
    keys = set().union(*samples) if samples else set()
    cat = {k: np.concatenate([s[k] for s in samples if k in s]) for k in keys}
    out: dict[str, float] = {}

    def q(name: str, values: np.ndarray, qs=(50, 90, 99)) -> None:
        for p in qs:
            out[f"{name}_p{p}"] = float(np.percentile(values, p)) if len(values) else float("nan")

    q("travel_1s", cat["travel_1s"], (50, 90))
    out["turn_cosine_p50"] = float(np.median(cat["turn_cosine"])) if len(cat["turn_cosine"]) else float("nan")
    out["zero_velocity_fde_mm"] = float(cat["zero_velocity_fde"].mean() * 1000) if len(cat["zero_velocity_fde"]) else float("nan")
    out["still_fraction"] = float(cat["still"].mean()) if len(cat["still"]) else float("nan")
    out["pause_s_mean"] = float(cat["pause_s"].mean()) if len(cat["pause_s"]) else float("nan")
    q("pause_s", cat["pause_s"], (90,))
    q("hand_speed", cat["hand_speed"])
    q("hand_acc", cat["hand_acc"], (50, 90))
    q("reach", cat["reach"], (50, 95))
    for name in ("upper_arm", "forearm", "shoulder_width"):
        out[name] = float(np.median(cat[name])) if len(cat[name]) else float("nan")
    out["jitter_capture_mm"] = float(np.median(cat["jitter_capture"]) * 1000) if len(cat["jitter_capture"]) else float("nan")
    out["jitter_15hz_mm"] = float(np.median(cat["jitter_15hz"]) * 1000) if len(cat["jitter_15hz"]) else float("nan")
    out["held_fraction"] = float(cat["held_frames"].mean()) if len(cat["held_frames"]) else float("nan")
    if "robot_distance" in cat:
        q("robot_distance", cat["robot_distance"], (50,))
    return out


# rows of the comparison table: (key, label, format)
ROWS = (
    ("zero_velocity_fde_mm", "zero-velocity FDE at 1 s, every 15 Hz frame (mm)", "{:.0f}"),
    ("travel_1s_p50", "wrist/hand travel in 1 s, p50 (m)", "{:.2f}"),
    ("travel_1s_p90", "wrist/hand travel in 1 s, p90 (m)", "{:.2f}"),
    ("turn_cosine_p50", "wrist/hand travel in the next 1 s against the last 1 s, median cosine (-1: back the way "
     "it came)", "{:+.2f}"),
    ("still_fraction", "still frames (all wrists and hands < 0.05 m/s at 15 Hz)", "{:.2f}"),
    ("pause_s_mean", "pause length, mean (s)", "{:.2f}"),
    ("pause_s_p90", "pause length, p90 (s)", "{:.2f}"),
    ("hand_speed_p50", "wrist/hand speed p50 (m/s)", "{:.2f}"),
    ("hand_speed_p90", "wrist/hand speed p90 (m/s)", "{:.2f}"),
    ("hand_speed_p99", "wrist/hand speed p99 (m/s)", "{:.2f}"),
    ("hand_acc_p50", "wrist/hand acceleration p50 (m/s²)", "{:.1f}"),
    ("hand_acc_p90", "wrist/hand acceleration p90 (m/s²)", "{:.1f}"),
    ("reach_p50", "shoulder-wrist distance p50 (m)", "{:.2f}"),
    ("reach_p95", "shoulder-wrist distance p95 (m)", "{:.2f}"),
    ("upper_arm", "upper arm, median (m)", "{:.3f}"),
    ("forearm", "forearm, median (m)", "{:.3f}"),
    ("shoulder_width", "shoulder width, median (m)", "{:.3f}"),
    ("jitter_capture_mm", "marker jitter at the capture rate (mm)", "{:.2f}"),
    ("jitter_15hz_mm", "marker jitter at 15 Hz (mm)", "{:.2f}"),
    ("held_fraction", "held marker samples (exact repeats)", "{:.3f}"),
    ("robot_distance_p50", "person-robot horizontal distance p50 (m)", "{:.2f}"),
)


def compare(sets: dict[str, dict[str, float]]) -> list[str]:
    """A markdown table, one column per named set of pooled statistics."""
    names = list(sets)
    lines = ["| statistic | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
    for key, label, fmt in ROWS:
        if not any(key in sets[n] for n in names):
            continue
        cells = [fmt.format(sets[n][key]) if key in sets[n] and np.isfinite(sets[n][key]) else "–" for n in names]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines
