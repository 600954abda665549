"""gRPC candidate sets decode to the same values whether read in one batch or one by one."""

import numpy as np
import pytest

from forecast_proto.interact.v1 import forecast_pb2 as pb
from server.errors import InvalidInput
from server.grpc_api import convert


def _candidates(goals):
    return [pb.Candidate(id=f"c{i}", keypoints=pb.Tensor(shape=np.shape(g), data=np.ravel(g))) for i, g in enumerate(goals)]


def _one_by_one(candidates):
    return [convert.tensor_to_array(c.keypoints, f"candidates[{i}].keypoints") for i, c in enumerate(candidates)]


@pytest.mark.parametrize("count", [1, 8, 64])
def test_a_usual_candidate_set_reads_as_its_values(count):
    goals = np.random.default_rng(count).standard_normal((count, 2, 3)).astype(np.float32)
    given = convert.candidates_given(_candidates(goals))
    assert given.ids == [f"c{i}" for i in range(count)] and given.kinds == ["keypoints"] * count
    assert np.array_equal(np.stack(given.values), goals)
    assert all(v.dtype == np.float32 and v.shape == (2, 3) for v in given.values)


def test_mixed_shapes_and_unknown_fields_are_read_one_by_one():
    goals = np.random.default_rng(0).standard_normal((4, 2, 3)).astype(np.float32)
    mixed = _candidates([goals[0], goals[1].reshape(3, 2), goals[2].ravel(), goals[3]])
    given = convert.candidates_given(mixed)
    assert [v.shape for v in given.values] == [(2, 3), (3, 2), (6,), (2, 3)]
    for got, want in zip(given.values, _one_by_one(mixed)):
        assert np.array_equal(got, want)

    # a newer client's unknown field after the data: the same values, read one by one
    extended = _candidates(goals)
    raw = extended[1].keypoints.SerializeToString() + b"\x18\x05"  # field 3, varint 5
    extended[1].keypoints.ParseFromString(raw)
    assert np.array_equal(np.stack(convert.candidates_given(extended).values), goals)


def test_a_count_that_does_not_fit_the_shape_names_the_candidate():
    goals = np.zeros((3, 2, 3), np.float32)
    candidates = _candidates(goals)
    candidates[2].keypoints.data.append(1.0)  # 7 values for a [2, 3] shape
    with pytest.raises(InvalidInput) as error:
        convert.candidates_given(candidates)
    assert error.value.field == "candidates[2].keypoints.data"
