"""N concurrent ``StreamForecast`` streams at sensor rate, as a robot's perception would feed them.

    python benchmarks/stream_load.py --address 127.0.0.1:50051 --streams 32 --rate 120 --max-rate 15

Each stream sends its settings (``max_rate_hz``) and a candidate set once, then one observation every
1/rate seconds of wall time, stamped with that time. The server answers every due observation (at
most ``max_rate_hz`` per second) with a forecast. Latency is from the observation being written to
the forecast for it being read; ``skipped`` counts due forecasts the server superseded by newer
state (latest wins) because the previous one was still computing. Streams are spread over one output
period, as independent sensors would be; ``--aligned`` puts them all in the same phase instead, so
that every stream's forecast falls due at the same moment (the worst case). The streams share one
gRPC channel (connection); ``--channels N`` spreads them over N, as N robots would be. ``--burst N``
sends the observations of N sensor ticks in one ``ObservationBurst`` message, written at the last
tick's time (8 at 120 Hz in, 15 Hz out: one message per forecast).

Prints one JSON object: forecasts, their latency percentiles (ms), the skipped fraction, statuses.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import payloads  # noqa: E402
from benchmarks.loadgen import _event_loop, grpc_channel_options  # noqa: E402


def _tensor(pb, array: np.ndarray):
    return pb.Tensor(shape=array.shape, data=np.asarray(array, np.float32).ravel())


async def _run(address: str, streams: int, rate_hz: float, max_rate_hz: float, k: int,
               duration_s: float, warmup_s: float, aligned: bool, channels: int = 1, burst: int = 1) -> dict:
    import grpc

    from forecast_proto.interact.v1 import forecast_pb2 as pb
    from forecast_proto.interact.v1 import forecast_pb2_grpc as pb_grpc

    scene = payloads.scene(k)
    candidates = pb.CandidateSet(
        candidates=[pb.Candidate(id=f"c{i}", keypoints=_tensor(pb, g)) for i, g in enumerate(scene["candidates"])]
    )
    settings = pb.StreamSettings(max_rate_hz=max_rate_hz)
    human, robot = scene["human_history"], scene["robot_history"]
    frames = 2 * int(rate_hz)  # a 2 s loop of observations, moving, interpolated from the scene's 15 Hz
    pick = np.minimum((np.arange(frames) * 15.0 / rate_hz).astype(int) % len(human), len(human) - 1)
    humans = [_tensor(pb, human[i]) for i in pick]
    robots = [_tensor(pb, robot[i]) for i in pick]
    human_frames, robot_frames = np.asarray(human, np.float32)[pick], np.asarray(robot, np.float32)[pick]

    def burst_message(first: int, last: int):
        """The observations of ticks first..last in one ObservationBurst."""
        ticks = np.arange(first, last + 1)
        return pb.StreamRequest(observations=pb.ObservationBurst(
            t=[round(i * period, 9) for i in ticks], human=_tensor(pb, human_frames[ticks % frames]),
            robot_keypoints=_tensor(pb, robot_frames[ticks % frames])))

    period = 1.0 / rate_hz
    start = time.perf_counter()
    measure_from, measure_to = start + warmup_s, start + warmup_s + duration_s
    sent: list[dict[float, float]] = [{} for _ in range(streams)]
    latencies: list[float] = []
    server_ms: list[tuple[float, float, float]] = []  # the server's own timing of each forecast
    statuses: dict[str, int] = {}
    counts = {"forecasts": 0, "skipped": 0, "late": 0}

    opened = [grpc.aio.insecure_channel(address, options=grpc_channel_options(channels > 1)) for _ in range(channels)]
    try:
        stubs = [pb_grpc.ForecastServiceStub(channel) for channel in opened]
        calls = [stubs[i % channels].StreamForecast() for i in range(streams)]
        for call in calls:
            await call.write(pb.StreamRequest(settings=settings, candidate_set=candidates))

        async def read(index: int, call) -> None:
            async for response in call:
                received = time.perf_counter()
                written = sent[index].pop(response.observation_t, None)
                if response.status.code != pb.STREAM_STATUS_OK:
                    name = pb.StreamStatusCode.Name(response.status.code)
                    if written is not None and written >= measure_from:
                        statuses[name] = statuses.get(name, 0) + 1
                    continue
                if written is None or not measure_from <= written < measure_to:
                    continue
                counts["forecasts"] += 1
                counts["skipped"] += response.skipped
                latencies.append(received - written)
                timing = response.forecast.timing
                server_ms.append((timing.total_ms, timing.queue_ms, timing.compute_ms))

        readers = [asyncio.create_task(read(i, call)) for i, call in enumerate(calls)]

        async def feed(index: int, call, offset: float) -> int:
            """One sensor: an observation every period, from its own phase ``offset``."""
            tick = 0
            while True:
                due = start + offset + tick * period
                if due > measure_to:
                    return tick
                if burst > 1 and (tick + 1) % burst:  # observed, sent with the burst's last tick
                    tick += 1
                    continue
                now = time.perf_counter()
                if due > now:
                    await asyncio.sleep(due - now)
                elif now - due > period:
                    counts["late"] += 1  # the client itself fell behind this tick
                t = round(tick * period, 9)
                if burst > 1:  # the sensor's observations since the last message, sent together
                    message = burst_message(tick + 1 - burst, tick)
                else:
                    frame = tick % frames
                    message = pb.StreamRequest(
                        observation=pb.Observation(t=t, human=humans[frame], robot_keypoints=robots[frame])
                    )
                sent[index][t] = time.perf_counter()
                await call.write(message)
                tick += 1

        # Independent sensors have independent phases: spread the streams over one output period, so
        # their forecasts fall due at different times (aligned: all at once, the worst case).
        cycle = 0.0 if aligned else 1.0 / max(max_rate_hz, 1.0)
        ticks = await asyncio.gather(
            *(feed(i, call, cycle * i / streams) for i, call in enumerate(calls))
        )
        tick = sum(ticks)
        await asyncio.sleep(0.2)  # the last answers
        for call in calls:
            await call.done_writing()
        await asyncio.wait_for(asyncio.gather(*readers, return_exceptions=True), 10)
    finally:
        for channel in opened:
            await channel.close()

    summary = {
        "streams": streams, "rate_hz": rate_hz, "max_rate_hz": max_rate_hz, "k": k, "duration_s": duration_s,
        "observations_sent": tick, "aligned": aligned, "forecasts": counts["forecasts"], "skipped": counts["skipped"],
        "skipped_fraction": counts["skipped"] / max(1, counts["forecasts"] + counts["skipped"]),
        "client_late_ticks": counts["late"], "statuses": statuses, "channels": channels, "burst": burst,
        "expected_forecasts": int(streams * duration_s * max_rate_hz),
    }
    if latencies:
        ms = np.asarray(latencies) * 1e3
        p50, p90, p99 = np.percentile(ms, [50, 90, 99])
        summary.update(p50_ms=float(p50), p90_ms=float(p90), p99_ms=float(p99), max_ms=float(ms.max()))
        total, queue, compute = np.median(np.asarray(server_ms), axis=0)
        summary["server_p50_ms"] = {"total": float(total), "queue": float(queue), "compute": float(compute)}
    return summary


def run(address: str, streams: int, rate_hz: float = 120.0, max_rate_hz: float = 15.0, k: int = 8,
        duration_s: float = 5.0, warmup_s: float = 1.5, aligned: bool = False, channels: int = 1,
        burst: int = 1) -> dict:
    """One run; the summary ``main`` prints. ``warmup_s`` covers the model's 1 s of history."""
    result: dict = {}

    async def go() -> None:
        result.update(await _run(address, streams, rate_hz, max_rate_hz, k, duration_s, warmup_s, aligned, channels,
                                 burst))

    _event_loop(go())
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--address", default="127.0.0.1:50051", help="the gRPC host:port")
    parser.add_argument("--streams", type=int, default=8)
    parser.add_argument("--rate", type=float, default=120.0, help="observations per second per stream")
    parser.add_argument("--max-rate", type=float, default=15.0, help="max_rate_hz asked of the server")
    parser.add_argument("-k", "--candidates", type=int, default=8)
    parser.add_argument("--duration", type=float, default=5.0, help="measured seconds")
    parser.add_argument("--warmup", type=float, default=1.5, help="seconds before measuring (>= 1 s of history)")
    parser.add_argument("--aligned", action="store_true", help="every stream in the same phase (worst case)")
    parser.add_argument("--channels", type=int, default=1,
                        help="gRPC channels (connections) the streams share; one per stream: separate robots")
    parser.add_argument("--burst", type=int, default=1,
                        help="observations per message (an ObservationBurst of the last N sensor ticks; 1: one "
                             "Observation per message)")
    args = parser.parse_args(argv)
    print(json.dumps(run(args.address, args.streams, args.rate, args.max_rate, args.candidates,
                         args.duration, args.warmup, args.aligned, args.channels, args.burst)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
