"""`connect(url)`: the right `PolicyClient` for a server address."""

from __future__ import annotations

from typing import Any, Literal
from urllib.parse import urlsplit

from taskanchor_client.http import HttpPolicyClient
from taskanchor_client.session import PolicyClient

Transport = Literal["http", "grpc"]
_SCHEMES: dict[str, Transport] = {"http": "http", "https": "http", "grpc": "grpc"}


def connect(url: str, transport: Transport | None = None, **kwargs: Any) -> PolicyClient:
    """A client for the server at `url`.

    "http://host:8000" or "https://..." -> `HttpPolicyClient`; "grpc://host:50051", or
    transport="grpc" with "host:50051" or "http://host:50051" -> `GrpcPolicyClient` (needs the
    `grpc` extra). kwargs go to the client's constructor (api_key, timeout, retry, encoding for
    HTTP, stream for gRPC, ...).
    """
    parts = urlsplit(url)
    scheme = parts.scheme if parts.netloc else ""
    inferred = _SCHEMES.get(scheme)
    if scheme and inferred is None:
        raise ValueError(f"unknown scheme {scheme!r} in {url!r}; use http://, https:// or grpc://")
    if transport is None:
        if inferred is None:
            raise ValueError(f"{url!r} has no scheme: write http://{url} or pass transport=")
        transport = inferred
    if transport == "grpc":
        if scheme == "https":
            raise ValueError("for gRPC over TLS pass credentials= to GrpcPolicyClient")
        from taskanchor_client.grpc import GrpcPolicyClient  # grpcio is an optional extra

        return GrpcPolicyClient(parts.netloc or url, **kwargs)
    if transport == "http":
        if scheme == "grpc":
            raise ValueError(f"{url!r} is a gRPC address but transport='http' was asked for")
        return HttpPolicyClient(url if scheme else f"http://{url}", **kwargs)
    raise ValueError(f"transport must be 'http' or 'grpc', got {transport!r}")
