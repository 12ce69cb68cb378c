"""Bad input on every field of every endpoint: a 4xx (or the gRPC status) with a message that
says what was wrong, the session untouched (same next step and memory frames, and its next valid
step answers as on a fresh identical session), the server still serving."""

from __future__ import annotations

import json

import grpc
import msgpack
import numpy as np
import pytest

from taskanchor_client import codec
from taskanchor_client.proto import policy_pb2

SEED = 77
LIMIT = 512 * 1024
MSGPACK = {"content-type": "application/msgpack"}
JSON = {"content-type": "application/json"}


def _observation(rng):
    return {
        "images": {n: rng.integers(0, 256, (96, 96, 3), dtype=np.uint8) for n in ("main", "wrist")},
        "state": rng.standard_normal(5).astype(np.float32),
    }


@pytest.fixture(scope="module")
def server(start_server):
    with start_server(max_request_bytes=LIMIT) as live:
        yield live


@pytest.fixture(scope="module")
def episode():
    rng = np.random.default_rng(5)
    return [_observation(rng), _observation(rng)]


@pytest.fixture(scope="module")
def fresh_step1(server, episode):
    """Step 1 of a fresh session with the victim's seed and observations."""
    client = server.client
    sid = server.create(client, SEED)
    assert server.act(client, sid, 0, episode[0]).status_code == 200
    return codec.unpackb(server.act(client, sid, 1, episode[1]).content)


@pytest.fixture
def victim(server, episode):
    """A session after step 0, the next step (1) not yet sent."""
    client = server.client
    sid = server.create(client, SEED)
    assert server.act(client, sid, 0, episode[0]).status_code == 200
    return sid


def _assert_unharmed(server, sid, episode, fresh_step1):
    client = server.client
    assert client.get("/healthz").status_code == 200
    session = server.session(client, sid)
    assert (session["next_step"], session["memory_frames"]) == (1, 1)
    reply = server.act(client, sid, 1, episode[1])
    assert reply.status_code == 200, reply.content
    reply = codec.unpackb(reply.content)
    np.testing.assert_array_equal(reply["actions"], fresh_step1["actions"])
    assert reply["coordinate"] == fresh_step1["coordinate"]
    assert reply["memory_frames"] == fresh_step1["memory_frames"] == 2


def _assert_error(response, status, code, *fragments):
    assert response.status_code == status, response.content
    kind = response.headers["content-type"]
    body = codec.unpackb(response.content) if "msgpack" in kind else response.json()
    assert body["error"]["code"] == code, body
    for fragment in fragments:
        assert fragment in body["error"]["message"], body["error"]["message"]


# ---- observations, sent to both act endpoints in msgpack --------------------------------------


def _with_image(name, image):
    def change(obs):
        obs["images"][name] = image
        return obs

    return change


def _with_state(state):
    def change(obs):
        obs["state"] = state
        return obs

    return change


def _without(*path):
    def change(obs):
        holder = obs
        for key in path[:-1]:
            holder = holder[key]
        del holder[path[-1]]
        return obs

    return change


def _extra(path, key, value):
    def change(obs):
        (obs[path] if path else obs)[key] = value
        return obs

    return change


def _replace_all(value):
    return lambda obs: value


OBSERVATION_CASES = {
    "image float32": (_with_image("main", np.zeros((96, 96, 3), np.float32)), "dtype float32"),
    "image uint16": (_with_image("wrist", np.zeros((96, 96, 3), np.uint16)), "dtype uint16"),
    "image height": (_with_image("main", np.zeros((95, 96, 3), np.uint8)), "(95, 96, 3)"),
    "image channels": (_with_image("main", np.zeros((96, 96, 4), np.uint8)), "(96, 96, 4)"),
    "image 2-D": (_with_image("main", np.zeros((96, 96), np.uint8)), "(96, 96)"),
    "image not an array": (_with_image("main", "pixels"), "a str"),
    "missing camera": (_without("images", "wrist"), "missing ['wrist']"),
    "unknown camera": (_extra("images", "top", np.zeros((96, 96, 3), np.uint8)), "unknown ['top']"),
    "images not a map": (_extra(None, "images", [1, 2]), "a map camera -> image"),
    "state length": (_with_state(np.zeros(4, np.float32)), "shape (4,)"),
    "state NaN": (_with_state(np.array([0, np.nan, 0, 0, 0], np.float32)), "NaN"),
    "state inf": (_with_state(np.array([0, 0, 0, 0, np.inf], np.float32)), "infinite"),
    "state beyond float32": (_with_state(np.full(5, 1e39)), "beyond float32"),
    "state beyond 1e6": (_with_state(np.full(5, -2e6, np.float32)), "within +-1e+06"),
    "state bool": (_with_state(np.ones(5, bool)), "dtype bool"),
    "state 2-D": (_with_state(np.zeros((1, 5), np.float32)), "shape (1, 5)"),
    "state string": (_with_state("fast"), "a str"),
    "missing state": (_without("state"), "missing ['state']"),
    "missing images": (_without("images"), "missing ['images']"),
    "extra field": (_extra(None, "depth", 1), "unknown ['depth']"),
    "not a map": (_replace_all("observation"), "observation is a str"),
}


@pytest.mark.parametrize("endpoint", ["session path", "/act"])
@pytest.mark.parametrize("case", sorted(OBSERVATION_CASES))
def test_bad_observation(server, victim, episode, fresh_step1, endpoint, case):
    change, fragment = OBSERVATION_CASES[case]
    rng = np.random.default_rng(9)
    body = {"step": 1, "observation": change(_observation(rng))}
    client = server.client
    if endpoint == "/act":
        response = client.post(
            "/act", content=codec.packb({**body, "session_id": victim}), headers=MSGPACK
        )
    else:
        response = client.post(
            f"/v1/sessions/{victim}/act", content=codec.packb(body), headers=MSGPACK
        )
    _assert_error(response, 422, "invalid_observation", fragment, "expected")
    _assert_unharmed(server, victim, episode, fresh_step1)


# ---- the encodings: raw bodies ----------------------------------------------------------------


def _array_map(dtype, shape, data):
    return {b"__ndarray__": True, b"data": data, b"dtype": dtype, b"shape": shape}


def _raw_msgpack(image):
    """An act body whose main image is a hand-made openpi array map."""
    rng = np.random.default_rng(9)
    obs = _observation(rng)
    obs["images"]["main"] = image
    return msgpack.packb(
        {"step": 1, "observation": obs},
        default=lambda o: _array_map(o.dtype.str, list(o.shape), o.tobytes()),
        use_bin_type=True,
    )


def _json_body(change):
    rng = np.random.default_rng(9)
    obs = codec.to_jsonable(_observation(rng))
    change(obs)
    return json.dumps({"step": 1, "observation": obs}).encode()


def _ragged(obs):
    obs["images"]["main"][0].pop()


ENCODING_CASES = {
    "object dtype": (
        MSGPACK,
        _raw_msgpack(_array_map("|O", [1], b"\0" * 8)),
        400,
        "bad_request",
        "object",
    ),
    "complex dtype": (
        MSGPACK,
        _raw_msgpack(_array_map("<c8", [1], b"\0" * 8)),
        400,
        "bad_request",
        "complex",
    ),
    "dtype string": (
        MSGPACK,
        _raw_msgpack(_array_map("<q9", [1], b"\0")),
        400,
        "bad_request",
        "'<q9'",
    ),
    "data length": (
        MSGPACK,
        _raw_msgpack(_array_map("|u1", [96, 96, 3], b"\0" * 10)),
        400,
        "bad_request",
        "needs 27648 bytes",
    ),
    "malformed msgpack": (MSGPACK, b"\xc1\x00", 400, "bad_request", "malformed msgpack"),
    "truncated msgpack": (
        MSGPACK,
        codec.packb({"step": 1})[:-1],
        400,
        "bad_request",
        "malformed msgpack",
    ),
    "malformed JSON": (JSON, b'{"step": 1,', 400, "bad_request", "malformed JSON"),
    "body not a map": (JSON, b"[1, 2]", 400, "bad_request", "must be a map"),
    "wrong content type": (
        {"content-type": "text/plain"},
        b"{}",
        415,
        "unsupported_media_type",
        "application/msgpack",
    ),
    "no content type": ({}, b"{}", 415, "unsupported_media_type", "Content-Type"),
    "JSON float image": (
        JSON,
        _json_body(lambda o: o["images"]["main"][0][0].__setitem__(0, 0.5)),
        422,
        "invalid_observation",
        "float values",
    ),
    "JSON image 256": (
        JSON,
        _json_body(lambda o: o["images"]["main"][0][0].__setitem__(0, 256)),
        422,
        "invalid_observation",
        "0..255",
    ),
    "JSON ragged image": (JSON, _json_body(_ragged), 422, "invalid_observation", "rectangular"),
    "JSON state string": (
        JSON,
        _json_body(lambda o: o["state"].__setitem__(0, "x")),
        422,
        "invalid_observation",
        "state",
    ),
    "JSON state NaN": (
        JSON,
        _json_body(lambda o: o["state"].__setitem__(0, float("nan"))),
        422,
        "invalid_observation",
        "NaN",
    ),
    "oversize body": (
        MSGPACK,
        codec.packb({"step": 1, "pad": np.zeros(LIMIT + 1, np.uint8)}),
        413,
        "too_large",
        f"limit of {LIMIT} bytes",
    ),
}


@pytest.mark.parametrize("case", sorted(ENCODING_CASES))
def test_bad_encoding(server, victim, episode, fresh_step1, case):
    headers, body, status, code, fragment = ENCODING_CASES[case]
    client = server.client
    response = client.post(f"/v1/sessions/{victim}/act", content=body, headers=headers)
    _assert_error(response, status, code, fragment)
    _assert_unharmed(server, victim, episode, fresh_step1)


# ---- the other fields of the act bodies -------------------------------------------------------

STEP_CASES = {
    "missing": None,
    "negative": -1,
    "string": "1",
    "bool": True,
    "fraction": 1.5,
    "infinite": float("inf"),
    "NaN": float("nan"),
}


@pytest.mark.parametrize("case", sorted(STEP_CASES))
def test_bad_step(server, victim, episode, fresh_step1, case):
    body = {"observation": episode[1]}
    if case != "missing":
        body["step"] = STEP_CASES[case]
    client = server.client
    response = client.post(f"/v1/sessions/{victim}/act", content=codec.packb(body), headers=MSGPACK)
    _assert_error(response, 400, "bad_request", "step")
    _assert_unharmed(server, victim, episode, fresh_step1)


def test_missing_observation(server, victim, episode, fresh_step1):
    client = server.client
    response = client.post(
        f"/v1/sessions/{victim}/act", content=codec.packb({"step": 1}), headers=MSGPACK
    )
    _assert_error(response, 400, "bad_request", "'observation'")
    _assert_unharmed(server, victim, episode, fresh_step1)


@pytest.mark.parametrize("session_id", [None, 42, "", "x" * 200])
def test_bad_session_id_in_act_body(server, victim, episode, fresh_step1, session_id):
    body = {"step": 1, "observation": episode[1]}
    if session_id is not None:
        body["session_id"] = session_id
    client = server.client
    response = client.post("/act", content=codec.packb(body), headers=MSGPACK)
    _assert_error(response, 400, "bad_request", "session_id")
    _assert_unharmed(server, victim, episode, fresh_step1)


@pytest.mark.parametrize("path", ["/v1/sessions/{}/act", "/v1/sessions/{}", "/act"])
def test_unknown_session_says_create_a_new_one(server, victim, episode, fresh_step1, path):
    unknown = "0" * 32
    body = codec.packb({"step": 0, "observation": episode[0], "session_id": unknown})
    client = server.client
    if path == "/v1/sessions/{}":
        responses = [client.get(path.format(unknown)), client.delete(path.format(unknown))]
    else:
        url = path.format(unknown)
        if path == "/v1/sessions/{}/act":
            body = codec.packb({"step": 0, "observation": episode[0]})
        responses = [client.post(url, content=body, headers=MSGPACK)]
    for response in responses:
        _assert_error(response, 404, "session_not_found", "create a new session")
    _assert_unharmed(server, victim, episode, fresh_step1)


# ---- POST /v1/sessions ------------------------------------------------------------------------

CREATE_CASES = {
    "missing instruction": ({"seed": 1}, "instruction"),
    "instruction not a string": ({"instruction": 5}, "instruction"),
    "empty instruction": ({"instruction": "  "}, "non-empty"),
    "instruction too long": ({"instruction": "x" * 1001}, "at most 1000"),
    "instruction too long for the model": ({"instruction": "x" * 300}, "cannot take"),
    "negative seed": ({"instruction": "stack", "seed": -1}, "seed"),
    "seed string": ({"instruction": "stack", "seed": "1"}, "seed"),
    "seed bool": ({"instruction": "stack", "seed": True}, "seed"),
}


@pytest.mark.parametrize("encoding", ["msgpack", "json"])
@pytest.mark.parametrize("case", sorted(CREATE_CASES))
def test_bad_create_session(server, victim, episode, fresh_step1, case, encoding):
    body, fragment = CREATE_CASES[case]
    headers = MSGPACK if encoding == "msgpack" else JSON
    content = codec.packb(body) if encoding == "msgpack" else json.dumps(body).encode()
    client = server.client
    response = client.post("/v1/sessions", content=content, headers=headers)
    _assert_error(response, 400, "bad_request", fragment)
    _assert_unharmed(server, victim, episode, fresh_step1)


@pytest.mark.parametrize(
    ("headers", "content", "status", "code"),
    [
        (JSON, json.dumps({"instruction": "stack", "seed": 2**64}).encode(), 400, "bad_request"),
        (JSON, b"{", 400, "bad_request"),
        (MSGPACK, b"\x93\x01", 400, "bad_request"),
        ({"content-type": "text/plain"}, b"stack", 415, "unsupported_media_type"),
        (MSGPACK, codec.packb({"instruction": "x" * (LIMIT + 1)}), 413, "too_large"),
    ],
    ids=["seed 2**64", "malformed JSON", "malformed msgpack", "content type", "oversize"],
)
def test_bad_create_session_body(
    server, victim, episode, fresh_step1, headers, content, status, code
):
    client = server.client
    response = client.post("/v1/sessions", content=content, headers=headers)
    _assert_error(response, status, code)
    _assert_unharmed(server, victim, episode, fresh_step1)


def test_unknown_route_and_method(server, victim, episode, fresh_step1):
    client = server.client
    _assert_error(client.get("/v2/anything"), 404, "not_found")
    _assert_error(client.put("/v1/sessions"), 405, "method_not_allowed")
    _assert_unharmed(server, victim, episode, fresh_step1)


# ---- gRPC -------------------------------------------------------------------------------------


def _tensor(dtype, shape, data):
    return policy_pb2.Tensor(dtype=dtype, shape=shape, data=data)


def _proto_observation(obs, to_proto, **images):
    message = to_proto(obs)
    for name, tensor in images.items():
        message.images[name].CopyFrom(tensor)
    return message


GRPC_ACT_CASES = {
    "no observation": (lambda obs, tp: None, "no observation"),
    "no state": (lambda obs, tp: policy_pb2.Observation(images=tp(obs).images), "no state"),
    "image float32": (
        lambda obs, tp: _proto_observation(
            obs, tp, main=codec.array_to_tensor(np.zeros((96, 96, 3), np.float32))
        ),
        "dtype float32",
    ),
    "image dtype string": (
        lambda obs, tp: _proto_observation(obs, tp, main=_tensor("nonsense", [1], b"\0")),
        "not a numpy dtype",
    ),
    "image object dtype": (
        lambda obs, tp: _proto_observation(obs, tp, main=_tensor("|O", [1], b"\0" * 8)),
        "object",
    ),
    "image data length": (
        lambda obs, tp: _proto_observation(obs, tp, main=_tensor("|u1", [96, 96, 3], b"\0")),
        "needs 27648 bytes",
    ),
    "image shape": (
        lambda obs, tp: _proto_observation(
            obs, tp, main=codec.array_to_tensor(np.zeros((96, 95, 3), np.uint8))
        ),
        "(96, 95, 3)",
    ),
    "unknown camera": (
        lambda obs, tp: _proto_observation(
            obs, tp, top=codec.array_to_tensor(np.zeros((96, 96, 3), np.uint8))
        ),
        "unknown ['top']",
    ),
    "state NaN": (
        lambda obs, tp: policy_pb2.Observation(
            images=tp(obs).images, state=codec.array_to_tensor(np.full(5, np.nan, np.float32))
        ),
        "NaN",
    ),
    "state length": (
        lambda obs, tp: policy_pb2.Observation(
            images=tp(obs).images, state=codec.array_to_tensor(np.zeros(6, np.float32))
        ),
        "shape (6,)",
    ),
}


@pytest.mark.parametrize("case", sorted(GRPC_ACT_CASES))
def test_grpc_bad_observation(server, victim, episode, fresh_step1, to_proto, case):
    build, fragment = GRPC_ACT_CASES[case]
    observation = build(episode[1], to_proto)
    request = policy_pb2.ActRequest(session_id=victim, step=1)
    if observation is not None:
        request.observation.CopyFrom(observation)
    with pytest.raises(grpc.RpcError) as failure:
        server.stub().Act(request)
    assert failure.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert fragment in failure.value.details()
    _assert_unharmed(server, victim, episode, fresh_step1)


def test_grpc_bad_fields(server, victim, episode, fresh_step1, to_proto):
    stub = server.stub()
    good = to_proto(episode[1])
    cases = [
        (
            lambda: stub.Act(policy_pb2.ActRequest(session_id=victim, step=-1, observation=good)),
            grpc.StatusCode.INVALID_ARGUMENT,
            "step",
        ),
        (
            lambda: stub.Act(policy_pb2.ActRequest(session_id="", step=1, observation=good)),
            grpc.StatusCode.INVALID_ARGUMENT,
            "session_id",
        ),
        (
            lambda: stub.Act(policy_pb2.ActRequest(session_id="0" * 32, step=0, observation=good)),
            grpc.StatusCode.NOT_FOUND,
            "create a new session",
        ),
        (
            lambda: stub.GetSession(policy_pb2.GetSessionRequest(session_id="0" * 32)),
            grpc.StatusCode.NOT_FOUND,
            "create a new session",
        ),
        (
            lambda: stub.CloseSession(policy_pb2.CloseSessionRequest(session_id="0" * 32)),
            grpc.StatusCode.NOT_FOUND,
            "create a new session",
        ),
        (
            lambda: stub.CreateSession(policy_pb2.CreateSessionRequest(instruction="")),
            grpc.StatusCode.INVALID_ARGUMENT,
            "instruction",
        ),
        (
            lambda: stub.CreateSession(policy_pb2.CreateSessionRequest(instruction="x" * 1001)),
            grpc.StatusCode.INVALID_ARGUMENT,
            "at most 1000",
        ),
        (
            lambda: stub.CreateSession(
                policy_pb2.CreateSessionRequest(instruction="x" * (LIMIT + 1))
            ),
            grpc.StatusCode.RESOURCE_EXHAUSTED,
            "larger than max",
        ),
    ]
    for call, code, fragment in cases:
        with pytest.raises(grpc.RpcError) as failure:
            call()
        assert failure.value.code() == code
        assert fragment in failure.value.details()
        _assert_session_state(server, victim)
    _assert_unharmed(server, victim, episode, fresh_step1)


def _assert_session_state(server, sid):
    session = server.stub().GetSession(policy_pb2.GetSessionRequest(session_id=sid))
    assert (session.next_step, session.memory_frames) == (1, 1)


def test_grpc_stream_ends_with_the_status_of_a_bad_message(
    server, victim, episode, fresh_step1, to_proto
):
    good = policy_pb2.ActRequest(session_id=victim, step=1, observation=to_proto(episode[1]))
    bad = policy_pb2.ActRequest(session_id=victim, step=1)
    replies = []
    with pytest.raises(grpc.RpcError) as failure:
        for reply in server.stub().StreamAct(iter([bad, good])):
            replies.append(reply)
    assert failure.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert replies == []
    _assert_unharmed(server, victim, episode, fresh_step1)
