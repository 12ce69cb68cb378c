"""connect(url): which transport an address picks."""

import pytest

from taskanchor_client import connect
from taskanchor_client.http import HttpPolicyClient


@pytest.mark.parametrize(
    ("url", "transport", "base_url"),
    [
        ("http://localhost:8000", None, "http://localhost:8000"),
        ("https://policy.example:443/", None, "https://policy.example:443"),
        ("localhost:8000", "http", "http://localhost:8000"),
    ],
)
def test_http_addresses(url, transport, base_url):
    client = connect(url, transport, api_key="k")
    assert isinstance(client, HttpPolicyClient) and client.base_url == base_url
    client.close()


@pytest.mark.parametrize(
    ("url", "transport", "target"),
    [
        ("grpc://localhost:50051", None, "localhost:50051"),
        ("localhost:50051", "grpc", "localhost:50051"),
        ("http://localhost:50051", "grpc", "localhost:50051"),
    ],
)
def test_grpc_addresses(url, transport, target):
    from taskanchor_client.grpc import GrpcPolicyClient

    client = connect(url, transport, stream=True)
    assert isinstance(client, GrpcPolicyClient) and client.target == target and client.stream
    client.close()


@pytest.mark.parametrize(
    ("url", "transport", "message"),
    [
        ("localhost:8000", None, "has no scheme"),
        ("ws://localhost:8000", None, "unknown scheme 'ws'"),
        ("grpc://localhost:50051", "http", "is a gRPC address"),
        ("https://localhost:50051", "grpc", "credentials="),
        ("http://localhost:8000", "websocket", "transport must be"),
    ],
)
def test_refused_addresses(url, transport, message):
    with pytest.raises(ValueError, match=message):
        connect(url, transport)


def test_unknown_keyword_is_a_type_error():
    with pytest.raises(TypeError):
        connect("http://localhost:8000", stream=True)  # stream is a gRPC option
