"""Optional API keys: `Authorization: Bearer <key>` (or openpi's `Api-Key <key>`).

Only SHA-256 digests of the keys are kept, in memory and in the sessions (as their owner), so a
session store dump or a log line never shows a key. With no keys configured every caller is the
anonymous caller (`None`) and authentication is off.
"""

from __future__ import annotations

import hashlib
import hmac
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from taskanchor.serving.errors import Unauthenticated

ENV_VAR = "TASKANCHOR_API_KEY"  # comma-separated keys
SCHEMES = ("bearer", "api-key")  # api-key: what openpi's WebsocketClientPolicy sends

Caller = str | None  # the digest of the caller's key; None when authentication is off


def key_digest(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


@dataclass(frozen=True)
class ApiKeys:
    digests: frozenset[str] = frozenset()

    @classmethod
    def from_keys(cls, keys: Iterable[str]) -> ApiKeys:
        cleaned = [key.strip() for key in keys]
        return cls(frozenset(key_digest(key) for key in cleaned if key))

    @classmethod
    def from_flags_and_env(cls, flag_keys: Iterable[str], environ: Mapping[str, str]) -> ApiKeys:
        """The keys of `--api-key` (repeatable) together with those of TASKANCHOR_API_KEY."""
        return cls.from_keys([*flag_keys, *environ.get(ENV_VAR, "").split(",")])

    @property
    def enabled(self) -> bool:
        return bool(self.digests)

    def authenticate(self, authorization: str | None) -> Caller:
        """The caller behind an `Authorization` header value; raises `Unauthenticated`."""
        if not self.enabled:
            return None
        if not authorization:
            raise Unauthenticated(
                "this server needs an API key: send the header 'Authorization: Bearer <key>'"
            )
        scheme, _, key = authorization.strip().partition(" ")
        if scheme.lower() not in SCHEMES or not key.strip():
            raise Unauthenticated(
                "malformed Authorization header: expected 'Bearer <key>' (or 'Api-Key <key>')"
            )
        digest = key_digest(key.strip())
        # Compare against every digest, in constant time, so timing tells nothing about a key.
        known = [hmac.compare_digest(digest, candidate) for candidate in self.digests]
        if not any(known):
            raise Unauthenticated("unknown API key")
        return digest
