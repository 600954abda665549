"""`interact-client`: the service from a shell.

    interact-client health                           exit 0 when the server is ready
    interact-client models
    interact-client forecast request.json            a /v1/forecast body, or an .npz of arrays
    interact-client replay EPISODE_DIR --speed 4     stream a CoMaD episode; latency and FDE
    interact-client plot request.json -o scene.png   or an episode: plot EPISODE_DIR --gif replay.gif

Connection options go before or after the command: `--url` (HTTP, default $INTERACT_URL or
http://127.0.0.1:8000), `--grpc TARGET` (use gRPC instead), `--token` ($INTERACT_TOKEN), `--compact`
(HTTP: forecasts as raw float32 bytes instead of JSON text).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from .client import DEFAULT_HTTP_URL, ForecastClient
from .errors import ForecastError
from .retry import RetryPolicy
from .types import ForecastResult, KeypointCandidate, candidate, HISTORY_FRAMES, RATE_HZ

CONNECTION = {
    "url": lambda: os.environ.get("INTERACT_URL", DEFAULT_HTTP_URL),
    "grpc": lambda: os.environ.get("INTERACT_GRPC") or None,
    "token": lambda: os.environ.get("INTERACT_TOKEN") or None,
    "timeout": lambda: 10.0,
    "retries": lambda: 5,
    "compact": lambda: False,
}


def _connection_options(parser: argparse.ArgumentParser, suppress: bool) -> None:
    default = argparse.SUPPRESS if suppress else None
    group = parser.add_argument_group("connection")
    group.add_argument("--url", default=default, help="HTTP base URL (default $INTERACT_URL or %s)" % DEFAULT_HTTP_URL)
    group.add_argument("--grpc", metavar="TARGET", default=default, help="use gRPC at host:port instead of HTTP")
    group.add_argument("--token", default=default, help="bearer token (default $INTERACT_TOKEN)")
    group.add_argument("--timeout", type=float, default=default, help="seconds per call (default 10)")
    group.add_argument("--retries", type=int, default=default, help="attempts on overload (default 5)")
    group.add_argument("--compact", action="store_true", default=default,
                       help="HTTP: ask for the forecasts as raw float32 bytes after a JSON header (cheaper at large K)")


def _option(args, name):
    value = getattr(args, name, None)
    return CONNECTION[name]() if value is None else value


def make_client(args) -> ForecastClient:
    retry = RetryPolicy(max_attempts=max(1, _option(args, "retries")))
    token, timeout = _option(args, "token"), _option(args, "timeout")
    target = _option(args, "grpc")
    if target:
        return ForecastClient.grpc(target, token=token, timeout_s=timeout, retry=retry)
    return ForecastClient.http(_option(args, "url"), token=token, timeout_s=timeout, retry=retry,
                               compact=_option(args, "compact"))


# --- request files ------------------------------------------------------------------------------


def load_request(path: Path) -> dict:
    """A request as keyword arguments of `ForecastClient.forecast`, from JSON or .npz.

    JSON: the `/v1/forecast` body. NPZ: `human_history` [15, 9, 3]; `robot_history` [15, 2, 3] or
    [15, 7]; `candidates` [K, 2, 3] or [K, 7] with optional `candidate_ids` [K]; optional
    `robot_base_pose` [7] (x, y, z, qx, qy, qz, qw).
    """
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
        goals = arrays["candidates"]
        ids = [str(i) for i in arrays.get("candidate_ids", [f"c{k}" for k in range(len(goals))])]
        request = {
            "human_history": arrays["human_history"],
            "robot_history": arrays["robot_history"],
            "candidates": {i: g for i, g in zip(ids, goals)},
        }
        if "robot_base_pose" in arrays:
            request["robot_base_pose"] = arrays["robot_base_pose"]
        return request
    body = json.loads(path.read_text())
    candidates = {}
    for c in body["candidates"]:
        kinds = [k for k in ("keypoints", "joint_positions", "ee_pose") if k in c]
        if len(kinds) != 1:
            raise ValueError(f"candidate {c.get('id')!r}: give exactly one of keypoints, joint_positions, ee_pose")
        candidates[str(c["id"])] = c[kinds[0]]
    return {
        "human_history": body["human_history"],
        "robot_history": body["robot_history"],
        "candidates": candidates,
        "model": body.get("model"),
        "version": body.get("version"),
        "robot_base_pose": body.get("robot_base_pose"),
        "robot": body.get("robot"),
        "safety_margin_m": body.get("safety_margin_m"),
    }


def result_document(result: ForecastResult) -> dict:
    return {
        "model": result.model, "version": result.version, "rate_hz": result.rate_hz, "joints": list(result.joints),
        "forecasts": [
            {"id": f.id, "human_future": f.human_future.round(5).tolist(), "min_clearance_m": f.min_clearance_m,
             "min_clearance_time_s": f.min_clearance_time_s, "arm_min_clearance_m": f.arm_min_clearance_m,
             "arm_min_clearance_time_s": f.arm_min_clearance_time_s, "arm_closest_link": f.arm_closest_link,
             "unsafe": f.unsafe}
            for f in result.forecasts
        ],
        "ranking": list(result.ranking),
        "timing_ms": {"queue": result.timing.queue_ms, "compute": result.timing.compute_ms,
                      "total": result.timing.total_ms, "round_trip": round(result.round_trip_ms, 3)},
    }


def format_result(result: ForecastResult) -> str:
    rank = {cid: n for n, cid in enumerate(result.ranking, 1)}
    width = max(4, *(len(f.id) for f in result.forecasts))
    arm = any(f.arm_min_clearance_m is not None for f in result.forecasts)
    margin = any(f.unsafe is not None for f in result.forecasts)
    head = f"{'rank':>4}  {'id':<{width}}  {'min clearance m':>15}  {'at s':>5}"
    if arm:
        head += f"  {'arm clearance m':>15}  {'at s':>5}  {'closest link':<14}"
    if margin:
        head += "  unsafe"
    lines = [f"model {result.model} v{result.version}   {len(result.forecasts)} candidates"
             + (f"   robot {result.robot}" if result.robot else ""), head]
    for f in sorted(result.forecasts, key=lambda f: rank.get(f.id, 0)):
        line = f"{rank.get(f.id, 0):>4}  {f.id:<{width}}  {f.min_clearance_m:>15.3f}  {f.min_clearance_time_s:>5.2f}"
        if arm and f.arm_min_clearance_m is not None:
            line += f"  {f.arm_min_clearance_m:>15.3f}  {f.arm_min_clearance_time_s:>5.2f}  {f.arm_closest_link:<14}"
        elif arm:
            line += f"  {'-':>15}  {'-':>5}  {'-':<14}"
        if margin:
            line += "  " + ("yes" if f.unsafe else "no")
        lines.append(line)
    t = result.timing
    lines.append(f"timing ms: queue {t.queue_ms:.2f}  compute {t.compute_ms:.2f}  total {t.total_ms:.2f}  "
                 f"round trip {result.round_trip_ms:.2f}" + (f"  ({result.attempts} attempts)" if result.attempts > 1 else ""))
    return "\n".join(lines)


def _goal_keypoints(candidates: dict) -> dict:
    """Candidates given as keypoints can be drawn; joints and poses need the server's kinematics."""
    out = {}
    for cid, value in candidates.items():
        c = candidate(cid, value)
        if isinstance(c, KeypointCandidate):
            out[cid] = c.keypoints
    return out


# --- commands -----------------------------------------------------------------------------------


def cmd_health(args) -> int:
    with make_client(args) as client:
        health = client.health()
    state = "ready" if health.ready else ("live, not ready" if health.live else "not reachable")
    print(f"{state}" + (f" ({health.detail})" if health.detail and not health.ready else ""))
    return 0 if health.ready else 1


def cmd_models(args) -> int:
    with make_client(args) as client:
        models = client.models()
    if args.json:
        print(json.dumps([m.__dict__ for m in models], indent=2, default=list))
        return 0
    for m in models:
        kind = "conditional" if m.conditional else "marginal"
        versions = ",".join(map(str, m.versions))
        print(f"{m.name:<24} v{m.version:<3} versions {versions:<8} {kind:<12} "
              f"{'ready' if m.ready else 'not ready':<10} {m.description}")
    return 0


def cmd_forecast(args) -> int:
    request = load_request(Path(args.file))
    if args.model:
        request["model"] = args.model
    if args.version:
        request["version"] = args.version
    if args.robot:
        request["robot"] = args.robot
    if args.safety_margin is not None:
        request["safety_margin_m"] = args.safety_margin
    with make_client(args) as client:
        result = client.forecast(**request, deadline_s=args.deadline)
    if args.out:
        out = Path(args.out)
        np.savez(out, ids=np.array(result.ids), human_future=result.futures(),
                 min_clearance_m=np.array([f.min_clearance_m for f in result.forecasts]),
                 min_clearance_time_s=np.array([f.min_clearance_time_s for f in result.forecasts]),
                 ranking=np.array(result.ranking))
    print(json.dumps(result_document(result)) if args.json else format_result(result))
    return 0


def cmd_replay(args) -> int:
    from .comad import load_episode
    from .replay import format_summary, replay_stream, replay_unary

    episode = load_episode(args.episode)
    progress = False if args.no_progress else None
    with make_client(args) as client:
        if client.protocol == "grpc" and not args.unary:
            report = replay_stream(client, episode, speed=args.speed, model=args.model,
                                   max_rate_hz=args.max_rate_hz, progress=progress)
        else:
            report = replay_unary(client, episode, speed=args.speed, model=args.model, progress=progress)
    summary = report.summary()
    print(json.dumps(summary) if args.json else format_summary(summary))
    return 0 if summary["forecasts"] else 1


def _episode_scene(client, episode, end: int, model: str | None, limits=None) -> dict:
    """Plot arguments for the 15 Hz window ending at 120 Hz frame `end`."""
    from .replay import candidates_at

    stride = int(round(episode.rate_hz / RATE_HZ))
    first = (HISTORY_FRAMES - 1) * stride
    human = episode.human[end - first: end + 1: stride]
    robot = episode.robot[end - first: end + 1: stride]
    goals = candidates_at(episode, end)
    result = client.forecast(human, robot, goals, model=model)
    ahead = [end + k * stride for k in range(1, HISTORY_FRAMES + 1)]
    truth = episode.human[ahead] if ahead[-1] < len(episode) else None
    t = end / episode.rate_hz
    return dict(human_history=human, robot_history=robot, forecasts=result, candidates=goals,
                recorded_future=truth, title=f"{episode.name}  t = {t:.2f} s  model {result.model} v{result.version}",
                limits=limits)


def cmd_plot(args) -> int:
    from . import plot

    source = Path(args.source)
    episode_source = source.is_dir() or source.name == "data.json"
    if episode_source and not args.out and not args.gif:
        args.out = "scene.png"
    written = []
    with make_client(args) as client:
        if episode_source:
            from .comad import load_episode

            episode = load_episode(source)
            stride = int(round(episode.rate_hz / RATE_HZ))
            first = (HISTORY_FRAMES - 1) * stride
            if args.at is None:
                end = first + (len(episode) - 1 - first) // 2
            else:
                end = int(round(args.at * episode.rate_hz))
            end = int(np.clip(end, first, len(episode) - 1))
            if args.out:
                written.append(plot.save_png(args.out, **_episode_scene(client, episode, end, args.model)))
            if args.gif:
                ends = range(first, len(episode), stride * max(1, args.every))
                limits = plot.scene_limits(episode.human, episode.robot)  # one frame for the whole film
                scenes = (_episode_scene(client, episode, i, args.model, limits) for i in ends)
                frames = plot.save_gif(args.gif, scenes,
                                       fps=RATE_HZ / max(1, args.every) * args.speed)
                written.append(f"{args.gif} ({frames} frames)")
        else:
            if args.gif:
                raise SystemExit("--gif needs an episode folder")
            request = load_request(source)
            if args.model:
                request["model"] = args.model
            result = client.forecast(**request)
            written.append(plot.save_png(
                args.out or source.with_suffix(".png"),
                np.asarray(request["human_history"]), _robot_keypoints(request["robot_history"]),
                forecasts=result, candidates=_goal_keypoints(request["candidates"]),
                title=f"{source.name}  model {result.model} v{result.version}",
            ))
    for path in written:
        print(path)
    return 0


def _robot_keypoints(robot_history) -> np.ndarray:
    value = robot_history.get("keypoints") if isinstance(robot_history, dict) else robot_history
    array = np.asarray(value, dtype=float) if value is not None else None
    if array is None or array.shape != (HISTORY_FRAMES, 2, 3):
        raise SystemExit("plot: the robot history must be keypoints [15, 2, 3] to be drawn")
    return array


# --- entry point --------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="interact-client", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    _connection_options(parser, suppress=False)
    commands = parser.add_subparsers(dest="command", required=True)

    def command(name, help, fn):
        sub = commands.add_parser(name, help=help, description=help)
        _connection_options(sub, suppress=True)
        sub.set_defaults(fn=fn)
        return sub

    command("health", "is the server live and ready? (exit status 0 when ready)", cmd_health)
    sub = command("models", "the models the server has loaded", cmd_models)
    sub.add_argument("--json", action="store_true", help="print JSON")

    sub = command("forecast", "send one request from a JSON body or an .npz of arrays", cmd_forecast)
    sub.add_argument("file", help="request.json (the /v1/forecast body) or request.npz")
    sub.add_argument("--model")
    sub.add_argument("--version", type=int)
    sub.add_argument("--deadline", type=float, help="seconds the answer is still useful")
    sub.add_argument("--robot", help="robot description for joint and pose inputs (the server's GET /v1/robots)")
    sub.add_argument("--safety-margin", type=float, help="metres: mark the candidates that come closer as unsafe")
    sub.add_argument("--json", action="store_true", help="print the whole answer as JSON")
    sub.add_argument("--out", help="also save the forecasts to this .npz")

    sub = command("replay", "replay a CoMaD episode: latency percentiles and FDE", cmd_replay)
    sub.add_argument("episode", help="episode folder with data.json")
    sub.add_argument("--speed", type=float, default=1.0, help="times real time (0: as fast as possible)")
    sub.add_argument("--model")
    sub.add_argument("--max-rate-hz", type=float, default=RATE_HZ, help="forecasts per second of episode time (stream)")
    sub.add_argument("--unary", action="store_true", help="with --grpc: unary Forecast calls instead of the stream")
    sub.add_argument("--no-progress", action="store_true")
    sub.add_argument("--json", action="store_true", help="print the summary as JSON")

    sub = command("plot", "draw a forecast: top and side views, coloured by clearance", cmd_plot)
    sub.add_argument("source", help="request.json / .npz, or an episode folder")
    sub.add_argument("-o", "--out", help="PNG to write (default: next to a request file)")
    sub.add_argument("--at", type=float, help="episode: the time (s) of the plotted step (default: middle)")
    sub.add_argument("--gif", help="episode: also write an animated GIF of the whole replay")
    sub.add_argument("--every", type=int, default=1, help="GIF: one frame per N steps of 1/15 s")
    sub.add_argument("--speed", type=float, default=1.0, help="GIF: playback speed")
    sub.add_argument("--model")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.fn(args)
    except ForecastError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
