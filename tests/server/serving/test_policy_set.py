"""A server of a policy set: the metadata lists every policy over HTTP and gRPC, a session goes
to the policy of its instruction, and an instruction no policy takes is a clear 400."""

import numpy as np
import pytest
from support.tiny_policy import save_tiny_checkpoint, tiny_loader, tiny_observation

from taskanchor.policy import write_policy_set
from taskanchor_client import Metadata, codec
from taskanchor_client.proto import policy_pb2

from .conftest import MSGPACK, run_server

LIFT, STACK = "lift the block", "stack the blocks"


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    root = tmp_path_factory.mktemp("set")
    save_tiny_checkpoint(root / "lift", instructions=(LIFT,), seed=1)
    save_tiny_checkpoint(root / "stack", instructions=(STACK,), seed=2)
    write_policy_set(root, {"lift": "lift", "stack": "stack"})
    with run_server(tiny_loader(root)) as server:
        yield server


def test_the_metadata_lists_every_policy_over_both_transports(served):
    over_http = Metadata.from_http(served.client.get("/v1/metadata").json())
    over_grpc = Metadata.from_proto(served.stub().GetMetadata(policy_pb2.GetMetadataRequest()))
    assert over_http == over_grpc
    assert over_http.instructions == (LIFT, STACK)
    assert [(p.name, p.instructions) for p in over_http.policies] == [
        ("lift", (LIFT,)),
        ("stack", (STACK,)),
    ]


def test_each_instruction_acts_and_an_unknown_one_is_refused(served):
    rng = np.random.default_rng(0)
    for instruction in (LIFT, STACK):
        session = served.create(served.client, seed=1, instruction=instruction)
        observation = tiny_observation(rng)
        for step in range(2):
            reply = served.act(served.client, session, step, observation)
            assert reply.status_code == 200, reply.text
        assert served.session(served.client, session)["memory_frames"] == 2
    body = codec.packb({"instruction": "sweep the floor", "seed": 1})
    reply = served.client.post("/v1/sessions", content=body, headers=MSGPACK)
    assert reply.status_code == 400
    assert "no policy of this set takes 'sweep the floor'" in reply.text
