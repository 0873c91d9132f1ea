"""Token verification (for the session service), operators, their tokens and stats, and the caller itself."""

from __future__ import annotations

from typing import Annotated

import sqlalchemy as sa
from fastapi import APIRouter, Query
from sqlalchemy.orm import Session

from vrx_api import auth
from vrx_api.db import new_id
from vrx_api.deps import Admin, AnyRole, ContextDep, IdPath, PrincipalDep, Service, SessionDep
from vrx_api.errors import FORBIDDEN, Responses, forbidden, not_found, unauthorized
from vrx_api.pagination import before, encode
from vrx_api.schemas import (
    OperatorCreated,
    OperatorDetail,
    OperatorIn,
    OperatorOut,
    OperatorStats,
    Page,
    PrincipalOut,
    TokenIn,
    TokenSecretOut,
    TokenVerifyIn,
)
from vrx_schemas.db import utcnow
from vrx_schemas.db.models import Operator, Token, Trajectory

router = APIRouter(prefix="/api/v1")
UNAUTHORIZED: Responses = {401: {"description": "Missing, unknown, expired or revoked token."}}


@router.post(
    "/auth/verify",
    tags=["auth"],
    summary="Verify an operator's token (the session service admits operators with it)",
    response_model=PrincipalOut,
    responses=UNAUTHORIZED | FORBIDDEN,
)
def verify(body: TokenVerifyIn, session: SessionDep, _: Service) -> PrincipalOut:
    principal = auth.resolve(session, body.token)
    if principal is None:
        raise unauthorized("the token is unknown, expired or revoked, or its operator is disabled")
    return PrincipalOut(
        operator_id=principal.operator_id, role=principal.role, name=principal.name, expires_at=principal.expires_at
    )


@router.get("/me", tags=["auth"], summary="Who the token belongs to", response_model=PrincipalOut)
def me(principal: AnyRole) -> PrincipalOut:
    return PrincipalOut(
        operator_id=principal.operator_id, role=principal.role, name=principal.name, expires_at=principal.expires_at
    )


@router.post(
    "/operators",
    tags=["operators"],
    status_code=201,
    summary="Invite an operator (the first token's secret is shown once)",
    response_model=OperatorCreated,
    responses=FORBIDDEN,
)
def invite(body: OperatorIn, session: SessionDep, _: Admin) -> OperatorCreated:
    operator = Operator(id=new_id("op"), name=body.name, email=body.email, role=body.role, disabled=False)
    session.add(operator)
    session.flush()
    token, secret = auth.issue_token(session, operator.id)
    session.commit()
    return OperatorCreated(
        operator=OperatorOut.model_validate(operator),
        token=TokenSecretOut(id=token.id, operator_id=operator.id, secret=secret, expires_at=token.expires_at),
    )


@router.get("/operators", tags=["operators"], summary="List operators (newest first)", response_model=Page[OperatorOut])
def list_operators(
    session: SessionDep,
    _: Admin,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
    cursor: Annotated[str | None, Query(max_length=512)] = None,
) -> Page[OperatorOut]:
    query = sa.select(Operator).order_by(Operator.created_at.desc(), Operator.id.desc()).limit(limit + 1)
    if cursor:
        query = query.where(before(Operator.created_at, Operator.id, cursor))
    rows = list(session.scalars(query))
    more = len(rows) > limit
    rows = rows[:limit]
    return Page[OperatorOut](
        items=[OperatorOut.model_validate(r) for r in rows],
        next_cursor=encode(rows[-1].created_at, rows[-1].id) if more else None,
    )


def operator_stats(session: Session, operator_id: str) -> OperatorStats:
    n, successes, mean = session.execute(
        sa.select(
            sa.func.count(),
            sa.func.coalesce(sa.func.sum(sa.case((Trajectory.success, 1), else_=0)), 0),
            sa.func.avg(sa.case((Trajectory.success, Trajectory.duration_s))),
        ).where(Trajectory.operator_id == operator_id)
    ).one()
    return OperatorStats(
        trajectories=n,
        successes=successes,
        success_rate=successes / n if n else None,
        mean_completion_s=float(mean) if mean is not None else None,
    )


@router.get(
    "/operators/{operator_id}",
    tags=["operators"],
    summary="An operator with stats (admins: anyone; others: themselves)",
    response_model=OperatorDetail,
    responses=FORBIDDEN | {404: {"description": "No such operator."}},
)
def get_operator(operator_id: IdPath, session: SessionDep, principal: PrincipalDep) -> OperatorDetail:
    if principal.role != "admin" and principal.operator_id != operator_id:
        raise forbidden(("admin", "the operator itself"), principal.role)
    operator = session.get(Operator, operator_id)
    if operator is None:
        raise not_found("operator", operator_id)
    out = OperatorOut.model_validate(operator)
    return OperatorDetail(**out.model_dump(), stats=operator_stats(session, operator_id))


@router.post(
    "/operators/{operator_id}/tokens",
    tags=["operators"],
    status_code=201,
    summary="Issue a token for an operator (its secret is shown once)",
    response_model=TokenSecretOut,
    responses=FORBIDDEN | {404: {"description": "No such operator."}},
)
def issue(operator_id: IdPath, body: TokenIn, session: SessionDep, _: Admin) -> TokenSecretOut:
    if session.get(Operator, operator_id) is None:
        raise not_found("operator", operator_id)
    token, secret = auth.issue_token(session, operator_id, body.expires_in_s)
    session.commit()
    return TokenSecretOut(id=token.id, operator_id=operator_id, secret=secret, expires_at=token.expires_at)


@router.delete(
    "/tokens/{token_id}",
    tags=["operators"],
    status_code=204,
    summary="Revoke a token (at once, for every service that verifies it)",
    responses=FORBIDDEN | {404: {"description": "No such token."}},
)
def revoke(token_id: IdPath, session: SessionDep, context: ContextDep, _: Admin) -> None:
    token = session.get(Token, token_id)
    if token is None:
        raise not_found("token", token_id)
    if token.revoked_at is None:
        token.revoked_at = utcnow()
    session.commit()
    context.principals.clear()
