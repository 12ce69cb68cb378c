"""A Hypothesis fuzz of the decoding boundary: the msgpack and JSON decoders, `decode_map` and
the observation validator raise only their documented errors (`ValueError` from the codec,
`BadRequest` from `decode_map`, `InvalidObservation` / `BadRequest` from the checks), whatever
bytes or values arrive: random bytes, mutated valid bodies, deep nesting, hand-made openpi array
maps with any dtype, shape and data. A short run by default, >= 100,000 inputs in `make test-slow`.
"""

from __future__ import annotations

import json
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from taskanchor.policy import CameraSpec, PolicyMetadata
from taskanchor.serving.errors import BadRequest, InvalidObservation
from taskanchor.serving.transports.wire import Encoding, decode_map
from taskanchor.serving.validation import (
    check_instruction,
    check_observation,
    check_seed,
    check_session_id,
    check_step,
)
from taskanchor_client import codec

SIZE = 4
METADATA = PolicyMetadata(
    model_name="fuzz",
    model_version="0",
    variant="taskanchor",
    trained=False,
    description="",
    action_dim=5,
    state_dim=5,
    prediction_horizon=4,
    execution_horizon=2,
    replanning_horizon=2,
    cameras=(CameraSpec("main", SIZE, SIZE), CameraSpec("wrist", SIZE, SIZE)),
    instructions=(),
)
SHORT, LONG = 150, 25_000  # examples per test: 4 tests x 25,000 = 100,000 in the slow run


def _valid_body(rng: np.random.Generator) -> dict[str, Any]:
    images = {
        c.name: rng.integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8) for c in METADATA.cameras
    }
    return {"step": 0, "observation": {"images": images, "state": np.zeros(5, np.float32)}}


VALID_MSGPACK = codec.packb(_valid_body(np.random.default_rng(0)))
VALID_JSON = codec.json_dumps(_valid_body(np.random.default_rng(0)))

packable = st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats()
scalars = st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8)
json_values = st.recursive(
    scalars,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=30,
)
dtypes = st.sampled_from(
    ["|u1", "<f4", "<f8", "|b1", "<i8", "|O", "<c8", "|V4", "<U0", "<q9", "M8"]
)
array_maps = st.fixed_dictionaries(
    {
        "__ndarray__": st.just(True),
        "dtype": dtypes | st.text(max_size=5) | packable,
        "shape": st.lists(st.integers(-2, 10**12), max_size=5) | packable,
        "data": st.binary(max_size=64) | packable,
    }
)
msgpack_values = st.recursive(
    packable | st.text(max_size=8) | st.binary(max_size=16) | array_maps,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=30,
)
observation_keys = st.sampled_from(["images", "state", "main", "wrist", "top", "step"])


@st.composite
def observations(draw: st.DrawFn, leaf: st.SearchStrategy[Any]) -> Any:
    """Mostly observation-shaped values, their leaves arbitrary."""
    images = draw(st.dictionaries(observation_keys, leaf, max_size=3) | leaf)
    return draw(
        st.fixed_dictionaries({"images": st.just(images), "state": leaf})
        | st.dictionaries(observation_keys, leaf, max_size=3)
        | leaf
    )


@st.composite
def mutated(draw: st.DrawFn, body: bytes) -> bytes:
    """A valid body with a few bytes flipped, cut or inserted, or wrapped in deep nesting."""
    data = bytearray(body)
    for _ in range(draw(st.integers(1, 4))):
        at = draw(st.integers(0, len(data)))
        action = draw(st.sampled_from(["flip", "cut", "insert", "nest"]))
        if action == "flip" and at < len(data):
            data[at] = draw(st.integers(0, 255))
        elif action == "cut":
            del data[at:]
        elif action == "insert":
            data[at:at] = draw(st.binary(min_size=1, max_size=8))
        else:
            depth = draw(st.integers(1, 3000))
            prefix, suffix = (
                (b"\x91" * depth, b"") if body is VALID_MSGPACK else (b"[" * depth, b"]" * depth)
            )
            data = bytearray(prefix + bytes(data) + suffix)
    return bytes(data)


class Counter:
    def __init__(self) -> None:
        self.inputs = 0


def _decode_only_documented(data: bytes, counter: Counter) -> None:
    counter.inputs += 1
    for encoding in Encoding:
        try:
            body = decode_map(data, encoding)
        except BadRequest as error:
            assert error.message
            continue
        _check_only_documented(body.get("observation", body))
    for decode in (codec.unpackb, codec.json_loads):
        try:
            decode(data)
        except ValueError as error:
            assert str(error)


def _check_only_documented(value: Any) -> None:
    try:
        check_observation(value, METADATA)
    except InvalidObservation as error:
        assert error.message
    for check in (check_step, check_seed, check_instruction, check_session_id):
        try:
            check(value)
        except BadRequest as error:
            assert error.message


def _fuzz(examples: int) -> tuple[settings, Counter]:
    return (
        settings(
            max_examples=examples,
            deadline=None,
            database=None,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
        ),
        Counter(),
    )


def _run_all(examples: int) -> int:
    """Each of the four fuzzers `examples` times; the number of inputs tried."""
    config, counter = _fuzz(examples)

    @config
    @given(st.binary(max_size=512))
    def random_bytes(data: bytes) -> None:
        _decode_only_documented(data, counter)

    @config
    @given(mutated(VALID_MSGPACK) | mutated(VALID_JSON))
    def mutated_bodies(data: bytes) -> None:
        _decode_only_documented(data, counter)

    @config
    @given(st.dictionaries(st.sampled_from(["step", "observation"]), observations(msgpack_values)))
    def msgpack_trees(value: Any) -> None:
        _decode_only_documented(msgpack.packb(value, use_bin_type=True), counter)

    @config
    @given(json_values, observations(msgpack_values | json_values))
    def json_trees(value: Any, observation: Any) -> None:
        text = json.dumps({"step": value, "observation": value, "extra": str(observation)})
        _decode_only_documented(text.encode(), counter)
        _check_only_documented(observation)

    for fuzzer in (random_bytes, mutated_bodies, msgpack_trees, json_trees):
        fuzzer()
    return counter.inputs


def test_decoders_raise_only_documented_errors():
    assert _run_all(SHORT) >= 4 * SHORT


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_decoders_raise_only_documented_errors_over_100000_inputs():
    assert _run_all(LONG) >= 100_000
