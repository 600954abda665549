"""A stream session in process: its responder runs when it has an answer to send, not once per
observation (the reader and the responder share the event loop with every other stream)."""

from __future__ import annotations

import asyncio

import numpy as np
from prometheus_client import CollectorRegistry

from benchmarks import payloads
from forecast_proto.interact.v1 import forecast_pb2 as pb
from server.config import Settings
from server.core import Forecaster
from server.grpc_api.metrics import StreamMetrics
from server.grpc_api.stream import StreamSession


class CountingEvent(asyncio.Event):
    """An event that counts the waits it ended."""

    def __init__(self):
        super().__init__()
        self.wakeups = 0

    async def wait(self):
        await super().wait()
        self.wakeups += 1
        return True


def tensor(array: np.ndarray) -> pb.Tensor:
    return pb.Tensor(shape=array.shape, data=np.asarray(array, np.float32).ravel())


def test_the_responder_wakes_for_answers_not_for_every_observation():
    scene = payloads.scene(2)
    human, robot = scene["human_history"][-1], scene["robot_history"][-1]
    candidates = pb.CandidateSet(candidates=[
        pb.Candidate(id=f"c{i}", keypoints=tensor(g)) for i, g in enumerate(scene["candidates"])
    ])
    service = Forecaster(Settings.from_env({"INTERACT_WARMUP_RUNS": "1"}))

    async def messages():
        # 2 s at 120 Hz; at 0.5 Hz out the first observation and the one 2 s later are due
        yield pb.StreamRequest(settings=pb.StreamSettings(max_rate_hz=0.5), candidate_set=candidates)
        for i in range(241):
            await asyncio.sleep(0)  # the loop turns between messages, as it does between grpc's reads
            yield pb.StreamRequest(observation=pb.Observation(
                t=i / 120, human=tensor(human), robot_keypoints=tensor(robot)))

    async def run():
        await service.start()
        try:
            session = StreamSession(service, StreamMetrics(CollectorRegistry()), 1.0)
            session._wake = wake = CountingEvent()
            reader = asyncio.create_task(session.read(messages()))
            answers = [answer async for answer in session.responses(reader)]
        finally:
            await service.close(5)
        return wake.wakeups, answers

    wakeups, answers = asyncio.run(run())
    assert [a.status.code for a in answers] == [pb.STREAM_STATUS_INSUFFICIENT_HISTORY, pb.STREAM_STATUS_OK]
    assert wakeups <= len(answers) + 1  # an answer each, and the reader's end: none for the other 239
