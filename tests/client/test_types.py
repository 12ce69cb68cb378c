"""The wire types: constructors from HTTP dicts and proto messages, and their checks."""

import numpy as np
import pytest

from taskanchor_client import codec
from taskanchor_client.proto import policy_pb2
from taskanchor_client.types import ActResult, Camera, Metadata, Observation, SessionInfo


def test_metadata_from_http_and_proto_agree(wire):
    body = wire.metadata()
    from_http = Metadata.from_http(body)
    message = policy_pb2.Metadata(
        **{k: v for k, v in body.items() if k != "cameras"},
        cameras=[policy_pb2.Camera(**camera) for camera in body["cameras"]],
    )
    assert Metadata.from_proto(message) == from_http
    assert from_http.cameras == (Camera("main", 8, 8), Camera("wrist", 8, 8))
    assert from_http.instructions == ("put the block back",)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"action_dim": "5"}, "'action_dim' has the wrong type"),
        ({"trained": 1}, "'trained' has the wrong type"),
        ({"action_dim": True}, "'action_dim' has the wrong type"),
        ({"cameras": [{"name": "main", "height": 0, "width": 8}]}, "size 0x8"),
        ({"instructions": [1]}, "list of strings"),
        ({"prediction_horizon": -1}, "negative"),
    ],
)
def test_metadata_refuses(wire, change, message):
    with pytest.raises(ValueError, match=message):
        Metadata.from_http({**wire.metadata(), **change})


def test_metadata_missing_field(wire):
    body = wire.metadata()
    del body["state_dim"]
    with pytest.raises(ValueError, match="lacks the field 'state_dim'"):
        Metadata.from_http(body)


def test_session_info_from_http_and_proto(wire):
    info = SessionInfo.from_http(wire.session(next_step=3))
    assert info.next_step == 3 and info.last_coordinate is None and info.seed == 7
    message = policy_pb2.Session(
        **{k: v for k, v in wire.session(next_step=3).items() if v is not None}
    )
    assert SessionInfo.from_proto(message) == info
    message.last_coordinate = 0.5
    assert SessionInfo.from_proto(message).last_coordinate == 0.5
    assert SessionInfo.from_http({**wire.session(), "seed": None}).seed is None


def test_act_result_from_msgpack_json_and_proto(wire):
    body = wire.act("s-1", 4)
    from_msgpack = ActResult.from_http(codec.unpackb(codec.packb(body)))
    from_json = ActResult.from_http(codec.json_loads(codec.json_dumps(body)))
    message = policy_pb2.ActReply(
        session_id="s-1",
        step=4,
        actions=codec.array_to_tensor(body["actions"]),
        coordinate=0.25,
        memory_frames=5,
        timing_ms=body["timing_ms"],
    )
    from_proto = ActResult.from_proto(policy_pb2.ActReply.FromString(message.SerializeToString()))
    for result in (from_msgpack, from_json, from_proto):
        assert result.actions.dtype == np.float32 and result.actions.shape == (20, 5)
        np.testing.assert_array_equal(result.actions, body["actions"])
        assert (result.step, result.coordinate, result.memory_frames) == (4, 0.25, 5)
        assert result.timing_ms == body["timing_ms"] and result.replayed is False
    message.ClearField("coordinate")
    assert ActResult.from_proto(message).coordinate is None


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"actions": np.zeros(5, np.float32)}, r"float \(H, A\) array"),
        ({"actions": np.zeros((2, 5), np.int64)}, r"float \(H, A\) array"),
        ({"actions": [[1, 2], [3]]}, "not rectangular"),
        ({"timing_ms": {"infer": "fast"}}, "stage names to numbers"),
        ({"step": None}, "'step' has the wrong type"),
    ],
)
def test_act_result_refuses(wire, change, message):
    with pytest.raises(ValueError, match=message):
        ActResult.from_http({**wire.act("s-1", 0), **change})


def test_observation_from_mapping_converts_state_and_keeps_images(wire):
    raw = wire.observation()
    raw["state"] = raw["state"].astype(np.float64)
    observation = Observation.from_mapping(raw)
    assert observation.state.dtype == np.float32
    assert observation.images["main"] is raw["images"]["main"]  # no copy
    with pytest.raises(TypeError):
        observation.images["new"] = raw["images"]["main"]  # read-only mapping


def test_observation_from_json_lists(wire):
    raw = wire.observation()
    as_lists = codec.json_loads(codec.json_dumps(raw))
    observation = Observation.from_mapping(as_lists)
    np.testing.assert_array_equal(observation.images["wrist"], raw["images"]["wrist"])
    assert observation.images["wrist"].dtype == np.uint8


def test_observation_from_proto(wire):
    raw = wire.observation()
    message = policy_pb2.Observation(
        images={k: codec.array_to_tensor(v) for k, v in raw["images"].items()},
        state=codec.array_to_tensor(raw["state"]),
    )
    observation = Observation.from_proto(
        policy_pb2.Observation.FromString(message.SerializeToString())
    )
    np.testing.assert_array_equal(observation.state, raw["state"])
    np.testing.assert_array_equal(observation.images["main"], raw["images"]["main"])


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"images": {"main": np.zeros((8, 8, 3), np.float32)}}, "must be uint8"),
        ({"images": {"main": np.zeros((8, 8), np.uint8)}}, r"shape \(H, W, 3\)"),
        ({"images": {"main": np.zeros((8, 8, 4), np.uint8)}}, r"shape \(H, W, 3\)"),
        ({"images": {"": np.zeros((8, 8, 3), np.uint8)}}, "non-empty strings"),
        ({"images": [np.zeros((8, 8, 3), np.uint8)]}, "mapping camera name"),
        ({"state": np.zeros((2, 2), np.float32)}, r"shape \(state_dim,\)"),
        ({"state": np.array([True])}, "numeric"),
        ({"state": "0.5"}, "numeric"),
    ],
)
def test_observation_refuses(wire, change, message):
    with pytest.raises(ValueError, match=message):
        Observation.from_mapping({**wire.observation(), **change})


def test_observation_needs_images_and_state():
    with pytest.raises(ValueError, match=r"lacks \['state'\]"):
        Observation.from_mapping({"images": {}})
