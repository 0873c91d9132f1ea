"""Operator tokens (file and API verifiers, cache) and resume tokens."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import ClassVar

import pytest

from vrx_session.auth import CachedVerifier, HttpTokenVerifier, LocalTokens, Operator, TokenRefused
from vrx_session.resume import ResumeClaims, ResumeRefused, ResumeSigner, load_secret


class Clock:
    def __init__(self, now: float = 1_700_000_000.0) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now


def test_local_tokens_admit_known_tokens_and_refuse_unknown_expired_and_revoked(tmp_path: Path) -> None:
    clock = Clock()
    tokens = LocalTokens(tmp_path / "tokens.json", clock=clock)
    good = tokens.add("op-1", name="Ada")
    short = tokens.add("op-2", expires_at=clock.now + 60)
    op = tokens.verify(good)
    assert op == Operator("op-1", "operator", "Ada", None)
    assert tokens.verify(short).expires_at == clock.now + 60
    assert good not in (tmp_path / "tokens.json").read_text()  # only hashes are stored
    with pytest.raises(TokenRefused, match="unknown token") as unknown:
        tokens.verify("not-a-token")
    assert unknown.value.reason == "unknown"
    clock.now += 61
    with pytest.raises(TokenRefused, match="expired") as expired:
        tokens.verify(short)
    assert expired.value.reason == "expired"
    tokens.revoke(good)
    with pytest.raises(TokenRefused, match="revoked"):
        tokens.verify(good)


def test_local_tokens_read_toml_with_iso_expiry(tmp_path: Path) -> None:
    import hashlib

    path = tmp_path / "tokens.toml"
    digest = hashlib.sha256(b"secret-1").hexdigest()
    path.write_text(
        f'[tokens.{digest}]\noperator_id = "op-7"\nrole = "admin"\nname = "Grace"\n'
        'expires_at = "2100-01-01T00:00:00Z"\n'
    )
    op = LocalTokens(path).verify("secret-1")
    assert (op.id, op.role, op.name) == ("op-7", "admin", "Grace") and op.expires_at == 4102444800.0


class FakeApi(BaseHTTPRequestHandler):
    """A tiny real HTTP server with the API's /api/v1/auth/verify contract (the API is not in the tree yet)."""

    calls: ClassVar[list[dict[str, str]]] = []

    def do_POST(self) -> None:
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        FakeApi.calls.append({"auth": self.headers.get("Authorization", ""), "token": body["token"]})
        if self.path != "/api/v1/auth/verify" or self.headers.get("Authorization") != "Bearer svc-secret":
            self._send(403, {"detail": "service token required"})
        elif body["token"] == "good":
            self._send(200, {"operator_id": "op-9", "role": "operator", "name": "Lin", "expires_at": None})
        elif body["token"] == "old":
            self._send(401, {"detail": "token expired"})
        else:
            self._send(401, {"detail": "the token is unknown, expired or revoked"})

    def _send(self, status: int, body: dict[str, object]) -> None:
        data = json.dumps(body).encode()
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def log_message(self, *_args: object) -> None:
        pass


@pytest.fixture
def api_url() -> Iterator[str]:
    server = ThreadingHTTPServer(("127.0.0.1", 0), FakeApi)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    FakeApi.calls.clear()
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    server.server_close()


def test_http_verifier_follows_the_api_contract(api_url: str) -> None:
    verifier = HttpTokenVerifier(api_url, "svc-secret")
    assert verifier.verify("good") == Operator("op-9", "operator", "Lin", None)
    assert FakeApi.calls[-1] == {"auth": "Bearer svc-secret", "token": "good"}
    with pytest.raises(TokenRefused, match="token expired") as old:
        verifier.verify("old")
    assert old.value.reason == "expired"
    with pytest.raises(TokenRefused, match="unknown, expired or revoked") as bad:
        verifier.verify("bad")
    assert bad.value.reason == "refused"  # the API did not say which
    with pytest.raises(TokenRefused, match="service token required"):
        HttpTokenVerifier(api_url, "wrong").verify("good")
    with pytest.raises(TokenRefused, match="unreachable") as down:
        HttpTokenVerifier("http://127.0.0.1:9", "svc-secret", timeout_s=1.0).verify("good")
    assert down.value.reason == "unavailable"


def test_cache_reuses_verifications_briefly_and_never_refusals(api_url: str) -> None:
    clock = Clock()
    cached = CachedVerifier(HttpTokenVerifier(api_url, "svc-secret"), ttl_s=30.0, clock=clock)
    for _ in range(3):
        cached.verify("good")
    assert len(FakeApi.calls) == 1
    clock.now += 31
    cached.verify("good")
    assert len(FakeApi.calls) == 2
    for _ in range(2):
        with pytest.raises(TokenRefused):
            cached.verify("bad")
    assert len(FakeApi.calls) == 4


def test_cache_stops_at_the_tokens_own_expiry(tmp_path: Path) -> None:
    clock = Clock()
    tokens = LocalTokens(tmp_path / "t.json", clock=clock)
    token = tokens.add("op-1", expires_at=clock.now + 5)
    cached = CachedVerifier(tokens, ttl_s=30.0, clock=clock)
    cached.verify(token)
    clock.now += 6
    with pytest.raises(TokenRefused, match="expired"):
        cached.verify(token)


def test_resume_tokens_carry_their_session_and_refuse_forgery_other_operators_and_age(tmp_path: Path) -> None:
    clock = Clock()
    secret = load_secret(tmp_path / "resume.key")
    assert load_secret(tmp_path / "resume.key") == secret  # survives a restart
    signer = ResumeSigner(secret, ttl_s=100.0, clock=clock)
    claims = ResumeClaims("s1", "w1", "op-1", "panda", "push", 1, "camp", issued_at=clock.now)
    token = signer.issue(claims)
    assert signer.read(token, "op-1") == claims
    with pytest.raises(ResumeRefused, match="another operator"):
        signer.read(token, "op-2")
    body, sig = token.split(".")
    with pytest.raises(ResumeRefused, match="not one this service issued"):
        signer.read(body[:-2] + "AA." + sig, "op-1")
    with pytest.raises(ResumeRefused, match="not one this service issued"):
        ResumeSigner(b"x" * 32, clock=clock).read(token, "op-1")
    clock.now += 101
    with pytest.raises(ResumeRefused, match="older than"):
        signer.read(token, "op-1")
