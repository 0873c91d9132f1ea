"""Resume tokens: what a reconnecting client presents to get its session back, even from a restarted service.

A token is self-contained and signed (HMAC-SHA256 with the service's secret): base64url(JSON claims) + "." +
base64url(signature). The claims say which session on which worker belongs to which operator, and what was
requested, so a service that restarted (and lost its memory) can resume the session on its worker, or open a
fresh one with the same request when the session is gone. The secret is kept in a file of the data dir by
default, so it survives a restart.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import secrets
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path


class ResumeRefused(Exception):
    """The resume token is malformed, forged, expired, or belongs to another operator."""


@dataclass(frozen=True)
class ResumeClaims:
    session_id: str
    worker_id: str
    operator_id: str
    robot: str
    task: str
    mode: int
    campaign_id: str
    issued_at: float


def _b64(data: bytes) -> str:
    return base64.urlsafe_b64encode(data).rstrip(b"=").decode()


def _unb64(text: str) -> bytes:
    return base64.urlsafe_b64decode(text + "=" * (-len(text) % 4))


def load_secret(path: Path) -> bytes:
    """The secret in path, created (32 random bytes, mode 0600) if missing."""
    if path.exists():
        return bytes.fromhex(path.read_text().strip())
    path.parent.mkdir(parents=True, exist_ok=True)
    key = secrets.token_bytes(32)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(key.hex())
    tmp.chmod(0o600)
    tmp.replace(path)
    return key


class ResumeSigner:
    def __init__(self, secret: bytes, ttl_s: float = 43200.0, clock: Callable[[], float] = time.time) -> None:
        if len(secret) < 16:
            raise ValueError("the resume secret must be at least 16 bytes")
        self.secret = secret
        self.ttl_s = ttl_s
        self.clock = clock

    def _sign(self, body: str) -> str:
        return _b64(hmac.new(self.secret, body.encode(), hashlib.sha256).digest())

    def issue(self, claims: ResumeClaims) -> str:
        body = _b64(json.dumps(asdict(claims), separators=(",", ":")).encode())
        return f"{body}.{self._sign(body)}"

    def read(self, token: str, operator_id: str) -> ResumeClaims:
        """The claims of a token issued by this service (this secret) for operator_id; raises ResumeRefused."""
        body, _, signature = token.partition(".")
        if not body or not hmac.compare_digest(signature, self._sign(body)):
            raise ResumeRefused("resume token is not one this service issued: open a new session")
        try:
            claims = ResumeClaims(**json.loads(_unb64(body)))
        except (ValueError, TypeError) as exc:
            raise ResumeRefused(f"resume token is malformed ({exc}): open a new session") from None
        if claims.operator_id != operator_id:
            raise ResumeRefused("resume token belongs to another operator")
        if self.clock() - claims.issued_at > self.ttl_s:
            raise ResumeRefused(f"resume token is older than {self.ttl_s:.0f} s: open a new session")
        return claims
