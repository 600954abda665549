"""What one stream message costs the event loop, in process: ``StreamSession.handle`` timed warm.

    python benchmarks/stream_session.py        # ~10 s; prints one JSON object (microseconds)

The server's loop runs this for every observation of every stream (32 streams at 120 Hz: 3840 a
second), so it bounds how many streams one process can take before messages queue. The figures,
each the best of five rounds (the machine's noise only adds):

- ``observation_us``: an observation that is not due a forecast (read, checked, appended);
- ``due_observation_us``: one that is due (the same, plus the 15 Hz window resampled and the job
  left for the responder);
- ``burst_observation_us``: an observation that comes with 7 others in one ``ObservationBurst``
  (``burst_of_8_us`` the whole message), none due;
- ``forecast_us``: the responder's share of a forecast without the model (the request built from
  the window, clearances, ranking, the response message), measured with a model that answers at once;
- ``read_observation_us``: an observation not due a forecast through the session's two tasks, as a
  call runs them: the reader applying it and whatever it costs the responder, with the loop turning
  between messages as it does between grpc's reads; ``loop_turn_us`` is that turn alone, the part
  of the figure that is not the session's.

Figures from inside a running server under load are 2-3x these (colder caches, the GIL shared with
grpc.aio's threads): `latency.md`'s notes, "Why 32 streams miss the p99 target".
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
import timeit
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import payloads  # noqa: E402
from benchmarks.stream_load import _tensor  # noqa: E402


def _messages(pb, n: int, rate_hz: float = 120.0) -> list:
    """``n`` observations of a person and the robot's keypoints, as they come off the wire."""
    rng = np.random.default_rng(0)
    scene = payloads.scene(8, 0)
    human, robot = scene["human_history"][-1], scene["robot_history"][-1]
    out = []
    for i in range(n):
        message = pb.StreamRequest(observation=pb.Observation(
            t=1000.0 + i / rate_hz,
            human=_tensor(pb, human + 0.01 * rng.standard_normal(human.shape)),
            robot_keypoints=_tensor(pb, robot + 0.01 * rng.standard_normal(robot.shape)),
        ))
        out.append(pb.StreamRequest.FromString(message.SerializeToString()))
    return out


def _bursts(pb, messages: list, size: int) -> list:
    """The observations of ``messages``, ``size`` to an ObservationBurst, as they come off the wire."""
    out = []
    for a in range(0, len(messages) - size + 1, size):
        group = [m.observation for m in messages[a: a + size]]
        burst = pb.ObservationBurst(
            t=[o.t for o in group],
            human=pb.Tensor(shape=[size, *group[0].human.shape], data=[x for o in group for x in o.human.data]),
            robot_keypoints=pb.Tensor(shape=[size, *group[0].robot_keypoints.shape],
                                      data=[x for o in group for x in o.robot_keypoints.data]),
        )
        out.append(pb.StreamRequest.FromString(pb.StreamRequest(observations=burst).SerializeToString()))
    return out


def measure(number: int = 2000, repeat: int = 5) -> dict:
    from prometheus_client import CollectorRegistry

    from server.config import Settings
    from server.core import Forecaster
    from forecast_proto.interact.v1 import forecast_pb2 as pb
    from server.grpc_api.metrics import StreamMetrics
    from server.grpc_api.stream import StreamSession

    service = Forecaster(Settings.from_env({"INTERACT_WARMUP_RUNS": "1"}))
    messages = _messages(pb, 200 + number * repeat * 2 + 1)
    scene = payloads.scene(8, 0)
    candidates = pb.CandidateSet(candidates=[
        pb.Candidate(id=f"c{i}", keypoints=_tensor(pb, g)) for i, g in enumerate(scene["candidates"])
    ])

    async def run() -> dict:
        await service.start()
        session = StreamSession(service, StreamMetrics(CollectorRegistry()), 1.0)
        session.handle(0, pb.StreamRequest(candidate_set=candidates))
        for i in range(1, 200):  # a full window of history
            session.handle(i, messages[i])
        session.slot.take()
        session.outbox.clear()  # "insufficient history" while the window filled
        next_index = iter(range(200, len(messages)))

        def observe() -> None:
            i = next(next_index)
            session.handle(i, messages[i])

        def best(step) -> float:
            return min(timeit.repeat(step, number=number, repeat=repeat)) / number * 1e6

        session.gate.max_rate_hz = 1e-9  # nothing falls due again: the observation alone
        observation = best(observe)
        session.gate.max_rate_hz = 0.0  # every observation is due
        due = best(observe)
        job, _ = session.slot.take()
        if session.outbox or job is None:  # a status instead of a job: the figures would be for errors
            raise RuntimeError(f"the session did not forecast: {session.outbox[0] if session.outbox else 'no job'}")

        model = service.resolve(None, None)
        outputs = model.run({
            "human_history": job.window.human[None].astype(np.float32),
            "robot_history": job.window.robot[None].astype(np.float32),
            "candidates": job.candidates.keypoints[None],
        })
        model.run = lambda feeds: outputs  # the model answers at once: what is left is the loop's share
        try:
            answer = await session._forecast(job, 0)
            if answer.status.code != pb.STREAM_STATUS_OK or len(answer.forecast.forecasts) != 8:
                raise RuntimeError(f"the session did not forecast: {answer.status}")
            cpu, wall = [], []
            for _ in range(repeat):
                started, started_cpu = time.perf_counter(), time.thread_time()
                for _ in range(number // 4):
                    await session._forecast(job, 0)
                cpu.append((time.thread_time() - started_cpu) / (number // 4) * 1e6)
                wall.append((time.perf_counter() - started) / (number // 4) * 1e6)
        finally:
            del model.run
        # The same observations 8 to a message (an ObservationBurst), none due: the cost per observation
        bursts = _bursts(pb, messages, 8)
        session = StreamSession(service, StreamMetrics(CollectorRegistry()), 1.0)
        session.handle(0, pb.StreamRequest(candidate_set=candidates))
        for i in range(1, 25):  # a full window of history
            session.handle(i, bursts[i])
        session.gate.max_rate_hz = 1e-9
        session.slot.take()
        session.outbox.clear()
        next_burst = iter(range(25, len(bursts)))

        def observe_burst() -> None:
            i = next(next_burst)
            session.handle(i, bursts[i])

        burst = min(timeit.repeat(observe_burst, number=number // 8, repeat=repeat)) / (number // 8) * 1e6
        if session.outbox:
            raise RuntimeError(f"a burst was refused: {session.outbox[0]}")
        await service.close(5)
        return {"observation_us": round(observation, 1), "due_observation_us": round(due, 1),
                "forecast_us": round(min(cpu), 1), "forecast_wall_us": round(min(wall), 1),
                "burst_of_8_us": round(burst, 1), "burst_observation_us": round(burst / 8, 1)}

    return asyncio.run(run())


def measure_reader(number: int = 2000, repeat: int = 5) -> dict:
    """``read_observation_us`` and ``loop_turn_us`` (see the module's docstring)."""
    from prometheus_client import CollectorRegistry

    from server.config import Settings
    from server.core import Forecaster
    from forecast_proto.interact.v1 import forecast_pb2 as pb
    from server.grpc_api.metrics import StreamMetrics
    from server.grpc_api.stream import StreamSession

    service = Forecaster(Settings.from_env({"INTERACT_WARMUP_RUNS": "1"}))
    messages = _messages(pb, 200 + number * repeat)

    async def paced(batch):
        for message in batch:
            await asyncio.sleep(0)
            yield message

    async def drain(iterator) -> None:
        async for _ in iterator:
            pass

    async def run() -> dict:
        await service.start()
        session = StreamSession(service, StreamMetrics(CollectorRegistry()), 1.0)
        for i in range(200):  # a full window of history
            session.handle(i, messages[i])
        session.outbox.clear()  # no candidate set: the due ones were answered with a status
        session.gate.max_rate_hz = 1e-9  # nothing falls due again
        read, turn = [], []
        for r in range(repeat):
            batch = messages[200 + r * number: 200 + (r + 1) * number]
            started = time.thread_time()
            await drain(session.responses(asyncio.create_task(session.read(paced(batch)))))
            read.append((time.thread_time() - started) / number * 1e6)
            started = time.thread_time()
            await drain(paced(batch))
            turn.append((time.thread_time() - started) / number * 1e6)
        if session.outbox or session.slot:
            raise RuntimeError("the session answered observations that were not due")
        await service.close(5)
        return {"read_observation_us": round(min(read), 1), "loop_turn_us": round(min(turn), 1)}

    return asyncio.run(run())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--number", type=int, default=2000, help="messages per round")
    args = parser.parse_args()
    print(json.dumps({**measure(args.number), **measure_reader(args.number)}))


if __name__ == "__main__":
    main()
