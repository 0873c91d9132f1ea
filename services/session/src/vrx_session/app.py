"""Assembling the service from its settings: verifier, resume signer, Zenoh, SessionService and Gateway."""

from __future__ import annotations

from dataclasses import dataclass

import zenoh

from vrx_session.auth import CachedVerifier, HttpTokenVerifier, LocalTokens, TokenVerifier
from vrx_session.gateway import Gateway
from vrx_session.metrics import Metrics
from vrx_session.resume import ResumeSigner, load_secret
from vrx_session.router import open_zenoh
from vrx_session.service import SessionService
from vrx_session.settings import SessionSettings


def make_verifier(settings: SessionSettings) -> TokenVerifier:
    """The API's verifier when VRX_SESSION_AUTH_URL is set, else the tokens file; cached either way."""
    inner: TokenVerifier
    if settings.auth_url:
        inner = HttpTokenVerifier(settings.auth_url, settings.auth_service_token)
    else:
        inner = LocalTokens(settings.tokens_path)
    return CachedVerifier(inner, ttl_s=settings.auth_cache_s) if settings.auth_cache_s > 0 else inner


def make_signer(settings: SessionSettings) -> ResumeSigner:
    secret = (
        settings.resume_secret.encode() if settings.resume_secret else load_secret(settings.data_dir / "resume.key")
    )
    return ResumeSigner(secret, ttl_s=settings.resume_ttl_s)


@dataclass
class App:
    settings: SessionSettings
    zenoh: zenoh.Session
    service: SessionService
    gateway: Gateway

    async def start(self) -> None:
        self.service.start()
        await self.gateway.start()

    async def stop(self) -> None:
        await self.gateway.shutdown()
        self.service.close()
        self.zenoh.close()  # type: ignore[no-untyped-call]


def build(settings: SessionSettings, verifier: TokenVerifier | None = None) -> App:
    session = open_zenoh(settings)
    service = SessionService(settings, session, verifier or make_verifier(settings), make_signer(settings), Metrics())
    return App(settings, session, service, Gateway(service))
