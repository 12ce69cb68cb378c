"""Shared fakes: wire bodies and observations in the shapes of docs/protocol.md.

Tests get them through the `wire` fixture (pytest runs with --import-mode=importlib, so test
modules cannot import this file).
"""

import numpy as np
import pytest


def make_observation(seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    return {
        "images": {
            "main": rng.integers(0, 256, (8, 8, 3), dtype=np.uint8),
            "wrist": rng.integers(0, 256, (8, 8, 3), dtype=np.uint8),
        },
        "state": rng.standard_normal(5).astype(np.float32),
    }


def metadata_body() -> dict:
    return {
        "model_name": "taskanchor-toy",
        "model_version": "0.1.0",
        "variant": "taskanchor",
        "trained": False,
        "description": "random weights",
        "action_dim": 5,
        "state_dim": 5,
        "prediction_horizon": 20,
        "execution_horizon": 10,
        "replanning_horizon": 10,
        "cameras": [
            {"name": "main", "height": 8, "width": 8},
            {"name": "wrist", "height": 8, "width": 8},
        ],
        "instructions": ["put the block back"],
        "protocol_version": "1",
    }


def session_body(session_id: str = "s-1", next_step: int = 0) -> dict:
    return {
        "session_id": session_id,
        "instruction": "put the block back",
        "next_step": next_step,
        "memory_frames": next_step,
        "last_coordinate": None,
        "created_at": 1700000000.0,
        "last_used_at": 1700000001.5,
        "seed": 7,
    }


def act_body(session_id: str, step: int, *, replayed: bool = False, horizon: int = 20) -> dict:
    return {
        "session_id": session_id,
        "step": step,
        "actions": np.full((horizon, 5), step, dtype=np.float32),
        "coordinate": 0.25,
        "memory_frames": step + 1,
        "timing_ms": {"decode": 0.1, "infer": 3.0, "total": 3.5},
        "replayed": replayed,
    }


class Wire:
    """The builders above, as one fixture."""

    observation = staticmethod(make_observation)
    metadata = staticmethod(metadata_body)
    session = staticmethod(session_body)
    act = staticmethod(act_body)


@pytest.fixture
def wire() -> type[Wire]:
    return Wire


@pytest.fixture
def observation() -> dict:
    return make_observation()
