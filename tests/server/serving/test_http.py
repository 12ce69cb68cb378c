"""The HTTP frontend: JSON and msgpack are two spellings of one exchange, the session endpoints
report and close sessions, and `/act` is the session path with the id in the body."""

from __future__ import annotations

import json

import numpy as np

from taskanchor_client import codec

MSGPACK = {"content-type": "application/msgpack"}
JSON = {"content-type": "application/json"}


def test_json_and_msgpack_bodies_get_the_same_reply(live, random_observation):
    observation = random_observation(np.random.default_rng(51))
    client = live.client
    by_msgpack, by_json = live.create(client, seed=4), live.create(client, seed=4)
    packed = codec.unpackb(live.act(client, by_msgpack, 0, observation).content)
    body = codec.json_dumps({"step": 0, "observation": observation})
    response = client.post(f"/v1/sessions/{by_json}/act", content=body, headers=JSON)
    assert response.headers["content-type"] == "application/json"
    listed = response.json()
    assert isinstance(listed["actions"], list)
    np.testing.assert_array_equal(np.array(listed["actions"], np.float32), packed["actions"])
    assert listed["coordinate"] == packed["coordinate"]
    assert set(listed["timing_ms"]) == {
        "decode", "queue", "encode", "adapter", "action_head", "infer", "total",
    }  # fmt: skip
    assert packed["actions"].dtype == np.float32 and packed["actions"].shape == (20, 5)


def test_act_by_body_equals_act_by_path(live, random_observation):
    observation = random_observation(np.random.default_rng(52))
    client = live.client
    by_path, by_body = live.create(client, seed=6), live.create(client, seed=6)
    expected = codec.unpackb(live.act(client, by_path, 0, observation).content)
    body = codec.packb({"session_id": by_body, "step": 0, "observation": observation})
    reply = codec.unpackb(client.post("/act", content=body, headers=MSGPACK).content)
    assert reply["session_id"] == by_body
    np.testing.assert_array_equal(reply["actions"], expected["actions"])


def test_session_lifecycle(live, random_observation):
    client = live.client
    created = client.post(
        "/v1/sessions", content=json.dumps({"instruction": "stack"}), headers=JSON
    )
    assert created.status_code == 201
    session = created.json()
    assert session["next_step"] == 0 and session["memory_frames"] == 0
    assert session["last_coordinate"] is None and isinstance(session["seed"], int)
    sid = session["session_id"]
    live.act(client, sid, 0, random_observation(np.random.default_rng(53)))
    reply = client.get(f"/v1/sessions/{sid}", headers={"accept": "application/msgpack"})
    assert reply.headers["content-type"] == "application/msgpack"
    info = codec.unpackb(reply.content)
    assert (info["next_step"], info["memory_frames"]) == (1, 1)
    assert 0 < info["last_coordinate"] < 1 and info["last_used_at"] >= info["created_at"]
    assert client.delete(f"/v1/sessions/{sid}").status_code == 204
    missing = client.get(f"/v1/sessions/{sid}")
    assert (
        missing.status_code == 404 and "create a new session" in missing.json()["error"]["message"]
    )
