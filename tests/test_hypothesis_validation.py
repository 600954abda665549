"""Property tests of the request validators (``server.validation``) and of the whole request parser.

Whatever arrives (JSON-like values of any shape and type: NaN, infinities, huge and tiny numbers,
booleans, strings, empty lists, deep nesting), a check either returns exactly what it promises or
raises ``InvalidInput`` naming a field under the one it was given; nothing else escapes, and a
parse changes no state.
"""

from __future__ import annotations

import os
import math

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402

from server import validation as v  # noqa: E402
from server.config import Settings  # noqa: E402
from server.core import Forecaster  # noqa: E402
from server.errors import InvalidInput, ModelNotFound, NotReady  # noqa: E402
from server.http.codec import checked_request  # noqa: E402

BOUND = 100.0
SCALE = int(os.environ.get("FUZZ_SCALE", "1"))  # FUZZ_SCALE=20 for the campaign size
PROFILE = settings(max_examples=150 * SCALE, deadline=None, suppress_health_check=[HealthCheck.too_slow])

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(10**400), max_value=10**400),
    st.sampled_from([0.0, -0.0, 1.0, 1e-320, 1e308, -1e308, 2**53 + 1, 2**63, 2**64]),
)
leaves = st.one_of(numbers, st.booleans(), st.none(), st.text(max_size=5), st.just({}), st.just({"x": 1}))
json_like = st.recursive(leaves, lambda children: st.lists(children, max_size=6), max_leaves=60)


def nested(shape, element):
    """Nested lists of exactly ``shape`` whose leaves come from ``element``."""
    if not shape:
        return element
    return st.lists(nested(shape[1:], element), min_size=shape[0], max_size=shape[0])


@PROFILE
@given(value=json_like, shape=st.lists(st.integers(0, 4), min_size=0, max_size=3))
def test_array_accepts_only_what_it_promises(value, shape):
    shape = tuple(shape)
    try:
        out = v.array(value, shape, "f", bound=BOUND)
    except InvalidInput as error:
        assert error.field.startswith("f") and error.reason
        return
    assert out.shape == shape and out.dtype == np.float32 and out.flags.c_contiguous
    assert np.all(np.isfinite(out)) and np.all(np.abs(out) <= BOUND)


@PROFILE
@given(value=nested((3, 2), st.floats(-BOUND, BOUND, allow_nan=False)))
def test_array_keeps_good_values(value):
    out = v.array(value, (3, 2), "f", bound=BOUND)
    assert np.array_equal(out, np.asarray(value, dtype=np.float32))


@PROFILE
@given(
    value=nested((2, 3), st.floats(-10, 10, allow_nan=False)),
    where=st.tuples(st.integers(0, 1), st.integers(0, 2)),
    bad=st.sampled_from([math.nan, math.inf, -math.inf, 1e6, True, False, "1", None, [1.0], {}]),
)
def test_array_names_the_bad_value(value, where, bad):
    value[where[0]][where[1]] = bad
    with pytest.raises(InvalidInput) as error:
        v.array(value, (2, 3), "human_history", bound=BOUND)
    if isinstance(bad, list):  # a list where a number goes: the layout is wrong there
        assert error.value.field.startswith("human_history")
    else:
        assert error.value.field == f"human_history[{where[0]}][{where[1]}]", error.value


@PROFILE
@given(array=hnp.arrays(hnp.floating_dtypes() | hnp.integer_dtypes() | hnp.boolean_dtypes(),
                        hnp.array_shapes(min_dims=0, max_dims=3, max_side=3)))
def test_array_on_numpy_input(array):
    # gRPC's tensors arrive as numpy arrays of any dtype
    try:
        out = v.array(array, (2, 3), "t", bound=BOUND)
    except InvalidInput:
        return
    assert array.shape == (2, 3) and array.dtype.kind in "fiu" and out.dtype == np.float32


@PROFILE
@given(value=json_like | st.dictionaries(st.text(max_size=3), json_like, max_size=3))
def test_scalar_checks(value):
    for check in (
        lambda: v.positive_number(value, "deadline_ms", maximum=60_000.0),
        lambda: v.identifier(value, "id"),
        lambda: v.pose(value, "pose", bound=BOUND),
        lambda: v.obj(value, "o", allowed=("a", "b"), required=("a",)),
    ):
        try:
            check()
        except InvalidInput as error:
            assert error.field and error.reason


@PROFILE
@given(position=nested((3,), numbers), quaternion=nested((4,), numbers))
def test_pose(position, quaternion):
    try:
        p, q = v.pose({"position": position, "quaternion": quaternion}, "pose", bound=BOUND)
    except InvalidInput as error:
        assert error.field.startswith("pose")
        return
    assert np.all(np.abs(p) <= BOUND) and np.isfinite(q).all() and np.linalg.norm(q) >= 1e-6


@PROFILE
@given(value=st.one_of(numbers, st.booleans(), st.none(), st.text(max_size=3)))
def test_positive_number(value):
    try:
        out = v.positive_number(value, "deadline_ms", maximum=60_000.0)
    except InvalidInput:
        return
    assert 0 < out <= 60_000.0 and not isinstance(value, bool)


# --- the whole request ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def service():
    service = Forecaster(Settings.from_env({"INTERACT_WARMUP_RUNS": "1"}))
    service.load_models()
    return service


def _good_document() -> dict:
    return {
        "human_history": np.full((15, 9, 3), 0.5).tolist(),
        "robot_history": {"keypoints": np.zeros((15, 2, 3)).tolist()},
        "candidates": [{"id": "a", "keypoints": np.zeros((2, 3)).tolist()},
                       {"id": "b", "joint_positions": [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]},
                       {"id": "c", "ee_pose": {"position": [0.4, 0.0, 0.5], "quaternion": [1.0, 0.0, 0.0, 0.0]}}],
        "deadline_ms": 50,
    }


PATHS = [("human_history",), ("human_history", 3), ("human_history", 3, 2), ("human_history", 3, 2, 1),
         ("robot_history",), ("robot_history", "keypoints"), ("robot_history", "keypoints", 0, 1),
         ("candidates",), ("candidates", 0), ("candidates", 0, "id"), ("candidates", 0, "keypoints", 1),
         ("candidates", 1, "joint_positions"), ("candidates", 1, "joint_positions", 6),
         ("candidates", 2, "ee_pose"), ("candidates", 2, "ee_pose", "quaternion"),
         ("candidates", 2, "ee_pose", "position", 0), ("deadline_ms",), ("model",), ("version",),
         ("robot_base_pose",)]


def _set(document, path, value):
    node = document
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


@settings(max_examples=300 * SCALE, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(path=st.sampled_from(PATHS), value=json_like | st.dictionaries(st.text(max_size=8), json_like, max_size=3))
def test_parse_refuses_cleanly_whatever_is_changed(service, path, value):
    document = _good_document()
    _set(document, path, value)
    before = (len(service.store.versions()), service.executor.in_flight)
    try:
        request = checked_request(service, document)
    except (InvalidInput, ModelNotFound, NotReady) as error:
        assert str(error)
    else:
        assert request.human_history.shape == (15, 9, 3) and np.isfinite(request.candidates).all()
        assert np.all(np.abs(request.candidates) <= service.settings.max_coordinate_m)
    assert (len(service.store.versions()), service.executor.in_flight) == before


@settings(max_examples=100 * SCALE, deadline=None)
@given(document=json_like | st.dictionaries(st.text(max_size=12), json_like, max_size=6))
def test_parse_of_anything(service, document):
    try:
        checked_request(service, document)
    except (InvalidInput, ModelNotFound, NotReady):
        pass


def test_booleans_are_not_numbers():
    for value in ([True, 0.5, 0.25], [[0.0, 1.0], [False, 2.0]], [1, True, 2]):
        shape = np.asarray(value).shape
        with pytest.raises(InvalidInput, match="boolean"):
            v.array(value, shape, "f")


def test_numbers_too_large_for_a_float_are_named():
    with pytest.raises(InvalidInput) as error:
        v.array([1.0, 10**400, 2.0], (3,), "f", bound=BOUND)
    assert error.value.field == "f[1]" and "too large" in error.value.reason
    with pytest.raises(InvalidInput) as error:
        v.array([1.0, 2**64, 2.0], (3,), "f", bound=BOUND)
    assert error.value.field == "f[1]" and "bound" in error.value.reason
    assert v.array([2**64, 1, 2], (3,), "f").dtype == np.float32  # no bound: a big, but finite, number


@PROFILE
@given(array=hnp.arrays(hnp.floating_dtypes() | hnp.integer_dtypes() | hnp.boolean_dtypes(),
                        hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=3)),
       shape=st.lists(st.integers(0, 3), max_size=3))
def test_a_numpy_array_is_explained_as_its_nested_lists_would_be(array, shape):
    # the error for a tensor names the same field and reason as for the same values sent as JSON lists
    names = ("frames", "joints", "coordinates")[: len(shape)]
    as_array = v._explain_layout(array, shape, "t", names)
    as_lists = v._explain_layout(array.tolist(), shape, "t", names)
    assert (as_array.field, as_array.reason) == (as_lists.field, as_lists.reason)


def test_an_empty_tensor_with_large_axes_is_refused_without_building_its_rows():
    # before: the error's walk turned the array into nested lists, one per row: a [3930, 1852, 69, 0,
    # 5916] tensor in a stream's burst made 500 million of them and the server ran out of memory
    import tracemalloc

    tracemalloc.start()
    try:
        with pytest.raises(InvalidInput) as error:
            v.array(np.empty((2000, 2000, 0), np.float32), (2, 9, 3), "observations.human",
                    names=("observations", "joints", "coordinates (x, y, z)"))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert (error.value.field, error.value.reason) == ("observations.human", "expected 2 observations, got 2000")
    assert peak < 1_000_000  # bytes; the rows as lists would take ~250 MB
