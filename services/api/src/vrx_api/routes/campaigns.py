"""Campaigns: what to collect (robot, task, control mode, randomisation) and how many successes are wanted."""

from __future__ import annotations

from typing import Annotated

import sqlalchemy as sa
from fastapi import APIRouter, Query
from sqlalchemy.orm import Session

from vrx_api.db import new_id
from vrx_api.deps import Admin, CampaignReader, IdPath, SessionDep
from vrx_api.errors import FORBIDDEN, Responses, not_found
from vrx_api.pagination import before, encode
from vrx_api.schemas import CampaignDetail, CampaignIn, CampaignOut, CampaignPatch, Page, Progress
from vrx_schemas.db.models import Campaign, Trajectory

router = APIRouter(prefix="/api/v1", tags=["campaigns"])
NOT_FOUND: Responses = {404: {"description": "No such campaign (operators see active campaigns only)."}}


def progress_of(successes: int, trajectories: int, target: int) -> Progress:
    fraction = 1.0 if target == 0 else min(1.0, successes / target)
    return Progress(successes=successes, trajectories=trajectories, target=target, fraction=fraction)


def campaign_progress(session: Session, campaign: Campaign) -> Progress:
    n, successes = session.execute(
        sa.select(sa.func.count(), sa.func.coalesce(sa.func.sum(sa.case((Trajectory.success, 1), else_=0)), 0)).where(
            Trajectory.campaign_id == campaign.id
        )
    ).one()
    return progress_of(int(successes), int(n), campaign.target_successes)


def detail(session: Session, campaign: Campaign) -> CampaignDetail:
    return CampaignDetail(
        **CampaignOut.model_validate(campaign).model_dump(), progress=campaign_progress(session, campaign)
    )


@router.post(
    "/campaigns",
    status_code=201,
    summary="Create a campaign",
    response_model=CampaignDetail,
    responses=FORBIDDEN | {409: {"description": "A campaign of that name exists."}},
)
def create(body: CampaignIn, session: SessionDep, _: Admin) -> CampaignDetail:
    campaign = Campaign(id=new_id("cmp"), **body.model_dump())
    session.add(campaign)
    session.commit()
    return detail(session, campaign)


@router.get(
    "/campaigns",
    summary="List campaigns (admins and services: all; operators: active ones)",
    response_model=Page[CampaignOut],
)
def list_campaigns(
    session: SessionDep,
    principal: CampaignReader,
    state: Annotated[str | None, Query(pattern="^(draft|active|paused|done)$")] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
    cursor: Annotated[str | None, Query(max_length=512)] = None,
) -> Page[CampaignOut]:
    query = sa.select(Campaign).order_by(Campaign.created_at.desc(), Campaign.id.desc()).limit(limit + 1)
    if principal.role == "operator":
        query = query.where(Campaign.state == "active")
    if state:
        query = query.where(Campaign.state == state)
    if cursor:
        query = query.where(before(Campaign.created_at, Campaign.id, cursor))
    rows = list(session.scalars(query))
    more = len(rows) > limit
    rows = rows[:limit]
    return Page[CampaignOut](
        items=[CampaignOut.model_validate(r) for r in rows],
        next_cursor=encode(rows[-1].created_at, rows[-1].id) if more else None,
    )


@router.get(
    "/campaigns/{campaign_id}",
    summary="A campaign with its progress toward the target",
    response_model=CampaignDetail,
    responses=FORBIDDEN | NOT_FOUND,
)
def get_campaign(campaign_id: IdPath, session: SessionDep, principal: CampaignReader) -> CampaignDetail:
    campaign = session.get(Campaign, campaign_id)
    if campaign is None or (principal.role == "operator" and campaign.state != "active"):
        raise not_found("campaign", campaign_id)
    return detail(session, campaign)


@router.patch(
    "/campaigns/{campaign_id}",
    summary="Change a campaign (state, target, ...)",
    response_model=CampaignDetail,
    responses=FORBIDDEN | NOT_FOUND | {409: {"description": "A campaign of that name exists."}},
)
def patch_campaign(campaign_id: IdPath, body: CampaignPatch, session: SessionDep, _: Admin) -> CampaignDetail:
    campaign = session.get(Campaign, campaign_id)
    if campaign is None:
        raise not_found("campaign", campaign_id)
    for key, value in body.model_dump(exclude_unset=True).items():
        if value is not None:
            setattr(campaign, key, value)
    session.commit()
    return detail(session, campaign)
