"""Bearer tokens: secrets are 256-bit random strings shown once; the database keeps only their sha256.

A request's token resolves to a ``Principal`` (operator id, role, name); a token that is unknown, expired or
revoked, or that belongs to a disabled operator, resolves to None (401). Routes state the roles they admit
(``deps.require``), which answers 403 naming the roles needed.
"""

from __future__ import annotations

import hashlib
import secrets
import threading
import time
from dataclasses import dataclass
from datetime import datetime, timedelta

import sqlalchemy as sa
from sqlalchemy.orm import Session

from vrx_api.db import new_id
from vrx_schemas.db import utcnow
from vrx_schemas.db.models import Operator, Token

TOKEN_PREFIX = "vrx_"


@dataclass(frozen=True)
class Principal:
    operator_id: str
    role: str
    name: str
    token_id: str
    expires_at: datetime | None


def hash_secret(secret: str) -> str:
    return hashlib.sha256(secret.encode()).hexdigest()


def new_secret() -> str:
    return TOKEN_PREFIX + secrets.token_urlsafe(32)


def resolve(session: Session, secret: str) -> Principal | None:
    """The principal a secret stands for, None if it admits nobody (unknown, expired, revoked, disabled)."""
    row = session.execute(
        sa.select(Token.id, Token.expires_at, Token.revoked_at, Operator.id, Operator.role, Operator.name)
        .join(Operator, Operator.id == Token.operator_id)
        .where(Token.token_hash == hash_secret(secret), Operator.disabled.is_(False))
    ).first()
    if row is None:
        return None
    token_id, expires_at, revoked_at, operator_id, role, name = row
    if revoked_at is not None or (expires_at is not None and expires_at <= utcnow()):
        return None
    return Principal(operator_id, role, name, token_id, expires_at)


def issue_token(session: Session, operator_id: str, expires_in_s: int | None = None) -> tuple[Token, str]:
    """A new token of an operator, and its secret (the only time the secret exists outside the client)."""
    secret = new_secret()
    expires = utcnow() + timedelta(seconds=expires_in_s) if expires_in_s else None
    token = Token(id=new_id("tok"), operator_id=operator_id, token_hash=hash_secret(secret), expires_at=expires)
    session.add(token)
    return token, secret


def ensure_bootstrap(session: Session, operator_id: str, name: str, role: str, secret: str) -> None:
    """Installs a configured secret (the admin's, the services') for a fixed operator, once."""
    if session.get(Operator, operator_id) is None:
        session.add(Operator(id=operator_id, name=name, role=role))
        session.flush()
    digest = hash_secret(secret)
    if session.scalar(sa.select(Token.id).where(Token.token_hash == digest)) is None:
        session.add(Token(id=new_id("tok"), operator_id=operator_id, token_hash=digest))


class PrincipalCache:
    """Resolved bearer tokens, kept `ttl_s` seconds so a busy client (a sim-worker registering trajectories)
    costs no token query per request. Revocation through this process clears it at once; a token revoked or an
    operator disabled elsewhere stops working within `ttl_s`. ``POST /auth/verify`` never uses it."""

    def __init__(self, ttl_s: float = 2.0, max_entries: int = 10_000) -> None:
        self.ttl_s = ttl_s
        self.max_entries = max_entries
        self._entries: dict[str, tuple[float, Principal]] = {}
        self._lock = threading.Lock()

    def peek(self, secret: str) -> Principal | None:
        """The cached principal of `secret` while fresh (no database access), else None."""
        with self._lock:
            hit = self._entries.get(hash_secret(secret))
        if hit is None or time.monotonic() - hit[0] >= self.ttl_s:
            return None
        principal = hit[1]
        return principal if principal.expires_at is None or principal.expires_at > utcnow() else None

    def load(self, session: Session, secret: str) -> Principal | None:
        """Resolves `secret` in the database and caches the answer."""
        principal = resolve(session, secret)
        key = hash_secret(secret)
        with self._lock:
            if principal is None:
                self._entries.pop(key, None)
            else:
                if len(self._entries) >= self.max_entries:
                    self._entries.clear()
                self._entries[key] = (time.monotonic(), principal)
        return principal

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()
