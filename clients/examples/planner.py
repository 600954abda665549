"""A toy planner on the CoMaD snapshot: at each step, pick the robot goal with the best
progress/clearance trade-off, and see how often the conditional model changes the pick.

    python clients/examples/planner.py [--url http://127.0.0.1:8000 | --grpc 127.0.0.1:50051]
                                       [--episode EPISODE_DIR] [--every 4] [--out planner.json]

At every step (every `--every`-th 120 Hz frame that has 1 s of history and 1 s of recorded future)
the planner offers the service eight goals for t + 1 s: the recorded one (where the robot really
went: the task's goal), holding still, and the recorded goal moved 0.15 m along +-x and +-y and
0.10 m along +-z (small detours). For each goal g it scores

    score(g) = progress(g) + W * min(clearance(g), C_MAX)       (-inf if clearance(g) < D_STOP)

    progress(g)  = |p_now - p_task| - |g - p_task|    metres the move brings the grasp point closer
                                                      to the task goal (the recorded goal)
    clearance(g) = the service's clearance: the least distance between the forecast person and the
                   robot moving straight from its current keypoints to g over the second (the
                   whole arm's, arm_min_clearance_m, when the robot is sent as joint angles)
    W = 2        a centimetre of clearance is worth two of progress ...
    C_MAX = 1 m  ... up to a metre (farther is not safer)
    D_STOP = 0.2 m  never plan a motion the person is forecast to come this close to: sent as the
                 request's safety_margin_m, the service marks such goals unsafe

and takes the best (a detour wins when it buys more than half its length in clearance). It asks two models: `interact` (conditioned on the goal: the person's forecast
reacts to where the robot says it will go) and `interact-marginal` (the same network without the
goal: one forecast whatever the robot does, so only the robot's own path changes the clearance).
Reported: how often the two picks differ, how often each pick equals the pick made with the
person's recorded future (the "hindsight" pick; only a rough reference, since the person reacted to
the recorded robot motion, not to the alternatives), and the clearance each pick really had.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "python"))

from interact_client import ForecastClient  # noqa: E402
from interact_client.comad import load_episode  # noqa: E402

SNAPSHOT = HERE.parents[1].parent / "shared" / "data" / "comad_snapshot" / "cabinet" / "HR"
MODELS = ("interact", "interact-marginal")
W_CLEARANCE = 2.0
C_MAX_M = 1.0
D_STOP_M = 0.2
SHIFT_XY_M = 0.15
SHIFT_Z_M = 0.10
HISTORY = HORIZON = 15
RATE_HZ = 15.0


def goals_at(robot_now: np.ndarray, task_goal: np.ndarray) -> dict[str, np.ndarray]:
    """The recorded goal, holding still, and the recorded goal shifted around the workspace."""
    goals = {"recorded": task_goal, "hold": robot_now}
    for name, shift in (("+x", (SHIFT_XY_M, 0, 0)), ("-x", (-SHIFT_XY_M, 0, 0)),
                        ("+y", (0, SHIFT_XY_M, 0)), ("-y", (0, -SHIFT_XY_M, 0)),
                        ("+z", (0, 0, SHIFT_Z_M)), ("-z", (0, 0, -SHIFT_Z_M))):
        goals[name] = task_goal + np.asarray(shift)
    return goals


def progress_m(robot_now: np.ndarray, goal: np.ndarray, task_goal: np.ndarray) -> float:
    """How much closer (metres) the grasp point ends up to the task goal."""
    return float(np.linalg.norm(robot_now[1] - task_goal[1]) - np.linalg.norm(goal[1] - task_goal[1]))


def score(progress: float, clearance: float) -> float:
    if clearance < D_STOP_M:
        return -np.inf
    return progress + W_CLEARANCE * min(clearance, C_MAX_M)


def clearance_m(human_future: np.ndarray, robot_now: np.ndarray, goal: np.ndarray) -> float:
    """The service's clearance, computed here for a known future: the robot moves straight from
    its current keypoints to `goal` over the horizon; least joint-to-keypoint distance."""
    fraction = np.arange(1, HORIZON + 1)[:, None, None] / HORIZON
    robot = robot_now[None] + fraction * (goal - robot_now)[None]  # [H, 2, 3]
    gaps = human_future[:, :, None, :] - robot[:, None, :, :]  # [H, 9, 2, 3]
    return float(np.linalg.norm(gaps, axis=-1).min())


def pick(goals: dict, clearances: dict, robot_now, task_goal, unsafe=()) -> str:
    """The best-scoring goal; ``unsafe`` (the service's verdict against the safety margin) are vetoed."""
    scores = {
        g: -np.inf if g in unsafe else score(progress_m(robot_now, goals[g], task_goal), clearances[g]) for g in goals
    }
    return max(scores, key=scores.get)  # ties: the first offered (the recorded goal)


@dataclass
class Step:
    t: float
    picks: dict[str, str]          # model (and "hindsight") -> goal id
    clearance: dict[str, float]    # model -> forecast clearance of its pick
    true_clearance: dict[str, float]  # model -> clearance of its pick under the recorded future


def run(client: ForecastClient, episode_dir: Path, every: int, models=MODELS) -> tuple[list[Step], dict]:
    episode = load_episode(episode_dir)
    stride = int(round(episode.rate_hz / RATE_HZ))
    first, ahead = (HISTORY - 1) * stride, HORIZON * stride
    steps = []
    for i in range(first, len(episode) - ahead, every):
        human = episode.human[i - first: i + 1: stride]
        robot = episode.robot[i - first: i + 1: stride]
        future = episode.human[i + stride: i + ahead + 1: stride]  # the recorded next second
        robot_now, task_goal = robot[-1], episode.robot[i + ahead]
        goals = goals_at(robot_now, task_goal)
        picks, chosen_clearance, true_clearance = {}, {}, {}
        hindsight = {g: clearance_m(future, robot_now, kp) for g, kp in goals.items()}
        picks["hindsight"] = pick(goals, hindsight, robot_now, task_goal)
        for model in models:
            result = client.forecast(human, robot, goals, model=model, safety_margin_m=D_STOP_M)
            forecast = {f.id: f.clearance_m for f in result.forecasts}
            picks[model] = pick(goals, forecast, robot_now, task_goal, unsafe=result.unsafe)
            chosen_clearance[model] = forecast[picks[model]]
            true_clearance[model] = hindsight[picks[model]]
        steps.append(Step(i / episode.rate_hz, picks, chosen_clearance, true_clearance))
    return steps, {"episode": episode.name, "frames": len(episode)}


def summarise(steps: list[Step], models=MODELS) -> dict:
    n = len(steps)
    a, b = models
    changed = sum(s.picks[a] != s.picks[b] for s in steps)
    out = {
        "steps": n,
        "score": f"progress + {W_CLEARANCE:g} * min(clearance, {C_MAX_M:g} m), never below {D_STOP_M:g} m",
        "changed": changed,
        "changed_fraction": round(changed / n, 3) if n else None,
        "models": {},
    }
    for m in models:
        picks = [s.picks[m] for s in steps]
        out["models"][m] = {
            "picked": {g: picks.count(g) for g in sorted(set(picks), key=picks.index)},
            "agrees_with_hindsight": round(sum(s.picks[m] == s.picks["hindsight"] for s in steps) / n, 3),
            "mean_forecast_clearance_m": round(float(np.mean([s.clearance[m] for s in steps])), 3),
            "mean_true_clearance_m": round(float(np.mean([s.true_clearance[m] for s in steps])), 3),
            "min_true_clearance_m": round(float(np.min([s.true_clearance[m] for s in steps])), 3),
        }
    hindsight = [s.picks["hindsight"] for s in steps]
    out["hindsight_picked"] = {g: hindsight.count(g) for g in sorted(set(hindsight), key=hindsight.index)}
    return out


def format_summary(summary: dict, meta: dict, cards: dict) -> str:
    a, b = MODELS
    lines = [
        f"episode {meta['episode']} ({meta['frames']} frames at 120 Hz), {summary['steps']} decisions, "
        f"8 goals each; score = {summary['score']}",
        f"the conditional model changed the pick at {summary['changed']} of {summary['steps']} steps "
        f"({100 * summary['changed_fraction']:.0f} %)",
        "",
        f"{'model':<20} {'agrees w/ hindsight':>20} {'forecast clr m':>15} {'true clr m':>11} {'min true':>9}  picks",
    ]
    for m in (a, b):
        s = summary["models"][m]
        lines.append(f"{m:<20} {100 * s['agrees_with_hindsight']:>19.0f}% {s['mean_forecast_clearance_m']:>15.3f} "
                     f"{s['mean_true_clearance_m']:>11.3f} {s['min_true_clearance_m']:>9.3f}  {s['picked']}")
    lines.append(f"{'hindsight':<20} {'':>20} {'':>15} {'':>11} {'':>9}  {summary['hindsight_picked']}")
    for m, description in cards.items():
        lines.append(f"model card {m}: {description}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", default="http://127.0.0.1:8000")
    parser.add_argument("--grpc", metavar="TARGET", help="use gRPC at host:port instead of HTTP")
    parser.add_argument("--episode", type=Path, default=SNAPSHOT)
    parser.add_argument("--every", type=int, default=4, help="decide at every N-th 120 Hz frame")
    parser.add_argument("--out", type=Path, help="write the summary and every step as JSON")
    args = parser.parse_args(argv)
    client = ForecastClient.grpc(args.grpc) if args.grpc else ForecastClient.http(args.url)
    with client:
        cards = {m.name: m.description for m in client.models() if m.name in MODELS}
        steps, meta = run(client, args.episode, max(1, args.every))
    summary = summarise(steps)
    print(format_summary(summary, meta, cards))
    if args.out:
        args.out.write_text(json.dumps({"meta": meta, "summary": summary, "models": cards,
                                        "steps": [s.__dict__ for s in steps]}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
