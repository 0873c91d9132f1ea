"""Operator authentication: a token in, an Operator out, or a refusal that says why.

Two verifiers behind one contract (TokenVerifier.verify):
- LocalTokens: a JSON (or TOML) file mapping the sha256 of each token to its operator, with optional expiry and
  revocation; the embedded default (`vrobotix up` writes one with a development token). Tokens themselves are
  never stored, only their hashes.
- HttpTokenVerifier: asks the API, POST {api}/api/v1/auth/verify with the service's bearer token and
  {"token": ...}; 200 {"operator_id","role","name","expires_at"} or 401 {"detail": ...}.
CachedVerifier reuses a verification for a few seconds (never past the token's expiry), so reconnecting
headsets do not hit the API each time.
"""

from __future__ import annotations

import hashlib
import json
import secrets
import threading
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

import httpx

ROLES = ("operator", "admin", "consumer", "service")


@dataclass(frozen=True)
class Operator:
    id: str
    role: str
    name: str
    expires_at: float | None = None  # unix seconds; None: no expiry


class TokenRefused(Exception):
    """The token cannot be used: reason is 'unknown', 'expired', 'revoked', 'refused' (the API did not say which)
    or 'unavailable' (the verifier cannot be reached)."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


class TokenVerifier(Protocol):
    def verify(self, token: str) -> Operator:
        """The token's operator; raises TokenRefused."""
        ...


def token_hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def _timestamp(value: object) -> float | None:
    """Expiry as unix seconds from a number, an ISO 8601 string (UTC if naive), a datetime or None."""
    if value is None or value == "":
        return None
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, datetime):
        dt = value
    elif isinstance(value, str):
        dt = datetime.fromisoformat(value.replace("Z", "+00:00"))
    else:
        raise ValueError(f"expires_at must be a number or an ISO 8601 time, not {value!r}")
    return (dt if dt.tzinfo else dt.replace(tzinfo=UTC)).timestamp()


class LocalTokens:
    """Tokens from a file: {"tokens": {"<sha256 of token>": {"operator_id", "role", "name", "expires_at"?,
    "revoked"?}}}. The file is read again when it changes, so revoking is an edit of the file."""

    def __init__(self, path: Path, clock: Callable[[], float] = time.time) -> None:
        self.path = path
        self.clock = clock
        self._mtime: float | None = None
        self._entries: dict[str, dict[str, Any]] = {}
        self._lock = threading.Lock()

    def _load(self) -> dict[str, dict[str, Any]]:
        with self._lock:
            try:
                mtime = self.path.stat().st_mtime
            except FileNotFoundError:
                return {}
            if mtime != self._mtime:
                text = self.path.read_text()
                data = tomllib.loads(text) if self.path.suffix == ".toml" else json.loads(text)
                entries = data.get("tokens", {})
                if not isinstance(entries, dict):
                    raise ValueError(f"{self.path}: 'tokens' must map token sha256 -> operator")
                self._entries, self._mtime = entries, mtime
            return self._entries

    def verify(self, token: str) -> Operator:
        entry = self._load().get(token_hash(token)) if token else None
        if entry is None:
            raise TokenRefused("unknown", "unknown token: ask a lab admin for an operator token")
        if entry.get("revoked"):
            raise TokenRefused("revoked", f"token of operator {entry.get('operator_id')!r} was revoked")
        expires = _timestamp(entry.get("expires_at"))
        if expires is not None and self.clock() >= expires:
            raise TokenRefused("expired", f"token of operator {entry.get('operator_id')!r} expired: ask for a new one")
        return Operator(
            id=str(entry["operator_id"]),
            role=str(entry.get("role", "operator")),
            name=str(entry.get("name", entry["operator_id"])),
            expires_at=expires,
        )

    def add(
        self,
        operator_id: str,
        role: str = "operator",
        name: str = "",
        expires_at: float | None = None,
        token: str | None = None,
    ) -> str:
        """Create (or register the given) token for an operator in the file; returns the token. JSON files only."""
        if role not in ROLES:
            raise ValueError(f"role {role!r} must be one of {', '.join(ROLES)}")
        token = token or secrets.token_urlsafe(24)
        data: dict[str, Any] = json.loads(self.path.read_text()) if self.path.exists() else {"tokens": {}}
        entry: dict[str, Any] = {"operator_id": operator_id, "role": role, "name": name or operator_id}
        if expires_at is not None:
            entry["expires_at"] = expires_at
        data.setdefault("tokens", {})[token_hash(token)] = entry
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(data, indent=2))
        tmp.replace(self.path)
        with self._lock:
            self._mtime = None
        return token

    def revoke(self, token: str) -> None:
        data = json.loads(self.path.read_text())
        data["tokens"][token_hash(token)]["revoked"] = True
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(data, indent=2))
        tmp.replace(self.path)
        with self._lock:
            self._mtime = None


class HttpTokenVerifier:
    """The API verifies: POST {base_url}/api/v1/auth/verify, Authorization: Bearer <service token>."""

    def __init__(self, base_url: str, service_token: str, timeout_s: float = 5.0) -> None:
        if not service_token:
            raise ValueError("HttpTokenVerifier needs the service's token (VRX_SESSION_AUTH_SERVICE_TOKEN)")
        self.url = base_url.rstrip("/") + "/api/v1/auth/verify"
        self._client = httpx.Client(timeout=timeout_s, headers={"Authorization": f"Bearer {service_token}"})

    def verify(self, token: str) -> Operator:
        try:
            response = self._client.post(self.url, json={"token": token})
        except httpx.HTTPError as exc:
            raise TokenRefused(
                "unavailable", f"token check failed: the API at {self.url} is unreachable ({exc})"
            ) from None
        if response.status_code in (401, 403):
            detail = _detail(response)
            named = [r for r in ("unknown", "expired", "revoked") if r in detail.lower()]
            reason = named[0] if len(named) == 1 else "refused"  # the API may not say which
            raise TokenRefused(reason, f"token refused by the API: {detail}")
        if response.status_code != 200:
            raise TokenRefused("unavailable", f"token check failed: the API answered {response.status_code}")
        body = response.json()
        try:
            return Operator(
                id=str(body["operator_id"]),
                role=str(body["role"]),
                name=str(body.get("name") or body["operator_id"]),
                expires_at=_timestamp(body.get("expires_at")),
            )
        except (KeyError, ValueError) as exc:
            raise TokenRefused("unavailable", f"the API's token answer lacks {exc}: {body!r}") from None

    def close(self) -> None:
        self._client.close()


def _detail(response: httpx.Response) -> str:
    try:
        detail = response.json().get("detail", "")
    except (ValueError, AttributeError):
        detail = response.text
    return str(detail) or f"HTTP {response.status_code}"


class CachedVerifier:
    """Reuses successful verifications for ttl_s (bounded by the token's own expiry); refusals are not cached,
    so a token created a moment ago works at once."""

    def __init__(self, inner: TokenVerifier, ttl_s: float = 30.0, clock: Callable[[], float] = time.time) -> None:
        self.inner = inner
        self.ttl_s = ttl_s
        self.clock = clock
        self._cache: dict[str, tuple[float, Operator]] = {}
        self._lock = threading.Lock()

    def verify(self, token: str) -> Operator:
        key = token_hash(token)
        now = self.clock()
        with self._lock:
            hit = self._cache.get(key)
        if hit is not None and now < hit[0]:
            return hit[1]
        operator = self.inner.verify(token)
        until = now + self.ttl_s
        if operator.expires_at is not None:
            until = min(until, operator.expires_at)
        with self._lock:
            if len(self._cache) > 10_000:
                self._cache.clear()
            self._cache[key] = (until, operator)
        return operator
