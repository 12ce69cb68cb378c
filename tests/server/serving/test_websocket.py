"""The openpi-compatible WebSocket at /openpi, driven frame by frame: metadata on connect, one
session per episode with server-numbered steps, reset, errors as a text frame and close 1011."""

from __future__ import annotations

import contextlib
import time

import numpy as np
import pytest
import websockets
import websockets.sync.client

from taskanchor_client import codec


def _openpi(observation, **extra):
    return {
        "observation/image": observation["images"]["main"],
        "observation/wrist_image": observation["images"]["wrist"],
        "observation/state": observation["state"],
        **extra,
    }


@contextlib.contextmanager
def _connect(server):
    url = server.http_url.replace("http", "ws") + "/openpi"
    with websockets.sync.client.connect(url, compression=None, max_size=None) as ws:
        yield ws, codec.unpackb(ws.recv())


def _infer(ws, frame):
    ws.send(codec.packb(frame))
    reply = ws.recv()
    assert isinstance(reply, bytes), reply
    return codec.unpackb(reply)


def _wait_until(condition, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def _active_sessions(server):
    for line in server.metrics().splitlines():
        if line.startswith("taskanchor_active_sessions "):
            return float(line.split()[-1])
    raise AssertionError("no active sessions gauge")


def test_episodes_reset_and_match_the_in_process_policy(live, random_observation, reference):
    rng = np.random.default_rng(41)
    episode = [random_observation(rng) for _ in range(3)]
    before = _active_sessions(live)
    with _connect(live) as (ws, metadata):
        assert metadata["cameras"][0]["name"] == "main" and metadata["protocol_version"] == "1"
        replies = [_infer(ws, _openpi(obs, prompt=live.instruction, seed=12)) for obs in episode]
        assert [r["step"] for r in replies] == [0, 1, 2]
        assert [r["memory_frames"] for r in replies] == [1, 2, 3]
        assert replies[0]["server_timing"]["infer_ms"] > 0
        assert _active_sessions(live) == before + 1
        for reply, expected in zip(replies, reference(live.instruction, 12, episode), strict=True):
            np.testing.assert_allclose(reply["actions"], expected.actions, atol=1e-6)
            assert reply["coordinate"] == pytest.approx(expected.coordinate, abs=1e-6)
        ws.send(codec.packb({"endpoint": "reset"}))
        assert codec.unpackb(ws.recv()) == {"reset": True}
        assert _active_sessions(live) == before  # the episode's session is closed
        again = _infer(ws, _openpi(episode[0], prompt=live.instruction, seed=12))
        assert (again["step"], again["memory_frames"]) == (0, 1)
        np.testing.assert_array_equal(again["actions"], replies[0]["actions"])
    # Closing the connection closes its session.
    _wait_until(lambda: _active_sessions(live) == before)


@pytest.mark.parametrize(
    ("frame", "fragment"),
    [
        ({"prompt": "stack"}, "missing keys"),
        ({"observation/image": np.zeros((96, 96, 3), np.uint8)}, "missing keys"),
        ("full, float state", "dtype bool"),
        ("no prompt", "needs a 'prompt'"),
        ("unknown key", "unknown keys ['observation/top_image']"),
        (b"\xc1", "malformed msgpack"),
        ("text", "binary msgpack frames"),
    ],
    ids=["only prompt", "one image", "bad state", "no prompt", "unknown key", "malformed", "text"],
)
def test_errors_are_a_text_frame_then_close_1011(live, random_observation, frame, fragment):
    observation = random_observation(np.random.default_rng(2))
    with _connect(live) as (ws, _):
        if frame == "full, float state":
            ws.send(
                codec.packb(
                    _openpi(observation, prompt="stack") | {"observation/state": np.ones(5, bool)}
                )
            )
        elif frame == "no prompt":
            ws.send(codec.packb(_openpi(observation)))
        elif frame == "unknown key":
            extra = {"observation/top_image": observation["images"]["main"]}
            ws.send(codec.packb(_openpi(observation, prompt="stack", **extra)))
        elif frame == "text":
            ws.send("hello")
        elif isinstance(frame, bytes):
            ws.send(frame)
        else:
            ws.send(codec.packb(frame))
        message = ws.recv()
        assert isinstance(message, str) and fragment in message, message
        with pytest.raises(websockets.ConnectionClosed) as closed:
            ws.recv()
    assert closed.value.rcvd.code == 1011
    assert live.client.get("/healthz").status_code == 200


def test_a_changed_prompt_mid_episode_needs_a_reset(live, random_observation):
    observation = random_observation(np.random.default_rng(3))
    with _connect(live) as (ws, _):
        assert _infer(ws, _openpi(observation, prompt="stack"))["step"] == 0
        ws.send(codec.packb(_openpi(observation, prompt="unstack")))
        message = ws.recv()
        assert isinstance(message, str) and '"endpoint": "reset"' in message


def test_a_frame_over_the_size_limit_closes_1009(start_server):
    with start_server(max_request_bytes=64 * 1024) as server, _connect(server) as (ws, _):
        ws.send(codec.packb({"observation/image": np.zeros(128 * 1024, np.uint8)}))
        with pytest.raises(websockets.ConnectionClosed) as closed:
            ws.recv()
        assert server.client.get("/healthz").status_code == 200
    assert closed.value.rcvd.code == 1009
