"""FastAPI dependencies as ``Annotated`` aliases: the database session, the caller, role checks, common ids."""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Iterator
from typing import Annotated

from fastapi import Depends, Path, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from vrx_api import auth
from vrx_api.context import ApiContext
from vrx_api.errors import forbidden, unauthorized

ID_PATTERN = r"^[A-Za-z0-9_][A-Za-z0-9_.\-]{0,127}$"

_bearer = HTTPBearer(auto_error=False, description="A token secret: `Authorization: Bearer <secret>`.")


async def get_context(request: Request) -> ApiContext:
    context: ApiContext = request.app.state.context
    return context


ContextDep = Annotated[ApiContext, Depends(get_context)]


def get_session(context: ContextDep) -> Iterator[Session]:
    with context.sessions() as session:
        yield session


SessionDep = Annotated[Session, Depends(get_session)]


def _load_principal(context: ApiContext, secret: str) -> auth.Principal | None:
    with context.sessions() as session:
        return context.principals.load(session, secret)


async def get_principal(
    context: ContextDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> auth.Principal:
    """The caller: from the token cache without leaving the event loop, else from the database (in a thread)."""
    if credentials is None or not credentials.credentials:
        raise unauthorized("missing bearer token: send `Authorization: Bearer <token>`")
    secret = credentials.credentials
    principal = context.principals.peek(secret) or await run_in_threadpool(_load_principal, context, secret)
    if principal is None:
        raise unauthorized("the token is unknown, expired or revoked (or its operator is disabled): ask for a new one")
    return principal


PrincipalDep = Annotated[auth.Principal, Depends(get_principal)]


def require(*roles: str) -> Callable[..., Awaitable[auth.Principal]]:
    """A dependency admitting only `roles` (403 otherwise, naming them)."""

    async def check(principal: PrincipalDep) -> auth.Principal:
        if principal.role not in roles:
            raise forbidden(roles, principal.role)
        return principal

    return check


Admin = Annotated[auth.Principal, Depends(require("admin"))]
Service = Annotated[auth.Principal, Depends(require("service"))]
AdminOrService = Annotated[auth.Principal, Depends(require("admin", "service"))]
AnyRole = Annotated[auth.Principal, Depends(require("admin", "operator", "consumer", "service"))]
Reader = Annotated[auth.Principal, Depends(require("admin", "consumer"))]
TrajectoryReader = Annotated[auth.Principal, Depends(require("admin", "operator", "consumer", "service"))]
CampaignReader = Annotated[auth.Principal, Depends(require("admin", "operator", "service"))]

IdPath = Annotated[str, Path(pattern=ID_PATTERN, max_length=128, description="An id (letters, digits, _ . -).")]
