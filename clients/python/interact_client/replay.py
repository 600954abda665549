"""Replay a recorded episode against the service, as a robot would live, and score it.

Two ways, matching the two ways a planner can call:
- streaming (gRPC `StreamForecast`): every 120 Hz frame is pushed as an observation at its recorded
  time (or `speed` times faster) and the server resamples and forecasts at `max_rate_hz`;
- unary (HTTP or gRPC `Forecast`): at every 15 Hz step the client cuts the last second itself.

At each step the candidates are the robot's recorded position 1 s later ("recorded", the action it
really took) and staying put ("hold"). Scores: latency percentiles (push to answer for a stream,
round trip for unary calls) and FDE, the error of the forecast's last frame against what the person
really did 1 s later, averaged over joints (mm; "wrist FDE" over the wrist and hand joints), for the
"recorded" candidate, beside zero velocity's on the same steps (the last observed pose, held): a
forecast is only worth calling if it beats "the person stays where they are".
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from .comad import Episode
from .progress import Progress
from .types import HISTORY_FRAMES, HORIZON_FRAMES, RATE_HZ

WRIST_JOINTS = [5, 6, 7, 8]


def candidates_at(episode: Episode, i: int, horizon_s: float = HORIZON_FRAMES / RATE_HZ) -> dict[str, np.ndarray]:
    """The recorded action (robot keypoints `horizon_s` later) and holding still, at frame `i`."""
    ahead = min(len(episode) - 1, i + int(round(horizon_s * episode.rate_hz)))
    return {"recorded": episode.robot[ahead], "hold": episode.robot[i]}


def fde_mm(forecast_last: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """(FDE, wrist FDE) in millimetres for one final frame [9, 3]."""
    error = np.linalg.norm(np.asarray(forecast_last) - np.asarray(truth), axis=-1) * 1000.0
    return float(error.mean()), float(error[WRIST_JOINTS].mean())


@dataclass
class ReplayReport:
    """What a replay measured."""

    mode: str
    episode: str
    steps: int = 0
    latencies_ms: list[float] = field(default_factory=list)
    compute_ms: list[float] = field(default_factory=list)
    fde_mm: list[float] = field(default_factory=list)
    wrist_fde_mm: list[float] = field(default_factory=list)
    zero_velocity_fde_mm: list[float] = field(default_factory=list)  # the same steps, the last pose held
    statuses: Counter = field(default_factory=Counter)
    errors: Counter = field(default_factory=Counter)
    reconnects: int = 0
    wall_s: float = 0.0

    def add_forecast(self, result, latency_ms: float, scored: tuple[np.ndarray, np.ndarray] | None) -> None:
        """``scored``: (the pose 1 s later, the last observed pose), or None where there is no truth."""
        self.latencies_ms.append(latency_ms)
        self.compute_ms.append(result.timing.compute_ms)
        if scored is not None:
            truth, last = scored
            fde, wrist = fde_mm(result["recorded"].human_future[-1], truth)
            self.fde_mm.append(fde)
            self.wrist_fde_mm.append(wrist)
            self.zero_velocity_fde_mm.append(fde_mm(last, truth)[0])

    def summary(self) -> dict:
        def pct(values, q):
            return round(float(np.percentile(values, q)), 3) if values else None

        def mean_sem(values):
            if not values:
                return None, None
            a = np.asarray(values)
            sem = float(a.std(ddof=1) / np.sqrt(len(a))) if len(a) > 1 else 0.0
            return round(float(a.mean()), 2), round(sem, 2)

        fde, fde_sem = mean_sem(self.fde_mm)
        wrist, wrist_sem = mean_sem(self.wrist_fde_mm)
        still, _ = mean_sem(self.zero_velocity_fde_mm)
        gain, gain_sem = mean_sem([a - b for a, b in zip(self.fde_mm, self.zero_velocity_fde_mm)])
        return {
            "mode": self.mode,
            "episode": self.episode,
            "steps": self.steps,
            "forecasts": len(self.latencies_ms),
            "latency_ms": {q: pct(self.latencies_ms, int(q[1:])) for q in ("p50", "p90", "p99")}
            | {"max": round(max(self.latencies_ms), 3) if self.latencies_ms else None},
            "server_compute_ms_p50": pct(self.compute_ms, 50),
            "fde_mm": fde, "fde_sem_mm": fde_sem, "wrist_fde_mm": wrist, "wrist_fde_sem_mm": wrist_sem,
            "fde_windows": len(self.fde_mm),
            "zero_velocity_fde_mm": still, "vs_zero_velocity_mm": gain, "vs_zero_velocity_sem_mm": gain_sem,
            "statuses": dict(self.statuses),
            "errors": dict(self.errors),
            "reconnects": self.reconnects,
            "wall_s": round(self.wall_s, 3),
        }


def _scored(episode: Episode, t: float) -> tuple[np.ndarray, np.ndarray] | None:
    """(the person's recorded pose 1 s after `t`, the pose at `t`), if the episode lasts that long and
    every joint of both was tracked (a lost marker is stored as [0, 0, 0]: no truth to score against,
    no last pose to hold)."""
    i = int(round(t * episode.rate_hz))
    j = int(round((t + HORIZON_FRAMES / RATE_HZ) * episode.rate_hz))
    if j >= len(episode) or not (episode.human[j].any(axis=-1).all() and episode.human[i].any(axis=-1).all()):
        return None
    return episode.human[j], episode.human[i]


def _pace(started: float, t: float, speed: float) -> None:
    if speed > 0:
        delay = started + t / speed - time.monotonic()
        if delay > 0:
            time.sleep(delay)


def replay_unary(client, episode: Episode, *, speed: float = 1.0, model: str | None = None,
                 deadline_s: float | None = None, progress: bool | None = None) -> ReplayReport:
    """One `forecast` call per 15 Hz step; the client cuts the 1 s windows itself."""
    from .errors import ForecastError

    stride = int(round(episode.rate_hz / RATE_HZ))
    first = (HISTORY_FRAMES - 1) * stride
    ends = list(range(first, len(episode), stride))
    report = ReplayReport(mode=f"unary/{client.protocol}", episode=episode.name, steps=len(ends))
    started = time.monotonic()
    with Progress(len(ends), "replay", enabled=progress) as bar:
        for n, i in enumerate(ends, 1):
            t = i / episode.rate_hz
            _pace(started, t - first / episode.rate_hz, speed)
            human = episode.human[i - first: i + 1: stride]
            robot = episode.robot[i - first: i + 1: stride]
            try:
                result = client.forecast(human, robot, candidates_at(episode, i), model=model, deadline_s=deadline_s)
            except ForecastError as error:
                report.errors[error.code] += 1
            else:
                report.statuses["OK"] += 1
                report.add_forecast(result, result.round_trip_ms, _scored(episode, t))
            bar.update(n, note=_note(report))
    report.wall_s = time.monotonic() - started
    return report


def replay_stream(client, episode: Episode, *, speed: float = 1.0, model: str | None = None,
                  max_rate_hz: float = RATE_HZ, progress: bool | None = None,
                  drain_timeout_s: float = 5.0) -> ReplayReport:
    """Every recorded frame pushed into one `StreamForecast` at its (scaled) recorded time."""
    report = ReplayReport(mode="stream/grpc", episode=episode.name, steps=len(episode))
    pushed_at: dict[float, float] = {}

    def take(update) -> None:
        report.statuses[update.status] += 1
        if update.ok:
            sent = pushed_at.get(update.observation_t)
            latency = (update.received_at - sent) * 1000.0 if sent is not None else float("nan")
            report.add_forecast(update.forecast, latency, _scored(episode, update.observation_t))

    started = time.monotonic()
    stream = client.stream(model=model, max_rate_hz=max_rate_hz)
    try:
        with Progress(len(episode), "replay", enabled=progress) as bar:
            for i, t in enumerate(episode.times):
                _pace(started, float(t), speed)
                t = float(t)
                pushed_at[t] = time.monotonic()
                stream.push(t, episode.human[i], robot_keypoints=episode.robot[i], candidates=candidates_at(episode, i))
                while (update := stream.get(timeout=0)) is not None:
                    take(update)
                bar.update(i + 1, note=_note(report))
    finally:
        stream.close(timeout_s=drain_timeout_s)
        try:
            while (update := stream.get(timeout=0)) is not None:
                take(update)
        except Exception as error:  # the stream ended with an error: count it
            report.errors[getattr(error, "code", type(error).__name__)] += 1
        report.reconnects = stream.reconnects
    report.wall_s = time.monotonic() - started
    return report


def _note(report: ReplayReport) -> str:
    if not report.latencies_ms:
        return ""
    p50 = np.median(report.latencies_ms[-50:])
    fde = f" FDE {np.mean(report.fde_mm):.0f} mm" if report.fde_mm else ""
    return f"p50 {p50:.1f} ms{fde}"


def format_summary(summary: dict) -> str:
    lat = summary["latency_ms"]
    lines = [
        f"episode     {summary['episode']}  ({summary['mode']}, {summary['steps']} steps, {summary['wall_s']:.1f} s)",
        f"forecasts   {summary['forecasts']}   statuses {summary['statuses']}"
        + (f"   errors {summary['errors']}" if summary["errors"] else ""),
    ]
    if summary["forecasts"]:
        lines.append(
            f"latency ms  p50 {lat['p50']:.2f}  p90 {lat['p90']:.2f}  p99 {lat['p99']:.2f}  max {lat['max']:.2f}"
            f"   (server compute p50 {summary['server_compute_ms_p50']:.2f})"
        )
    if summary["fde_mm"] is not None:
        lines.append(
            f"FDE         {summary['fde_mm']:.1f} +- {summary['fde_sem_mm']:.1f} mm   wrist FDE "
            f"{summary['wrist_fde_mm']:.1f} +- {summary['wrist_fde_sem_mm']:.1f} mm   over {summary['fde_windows']} windows"
        )
        lines.append(
            f"vs still    zero velocity (the last pose held) {summary['zero_velocity_fde_mm']:.1f} mm; the forecast "
            f"{summary['vs_zero_velocity_mm']:+.1f} +- {summary['vs_zero_velocity_sem_mm']:.1f} mm against it"
        )
    if summary["reconnects"]:
        lines.append(f"reconnects  {summary['reconnects']}")
    return "\n".join(lines)
