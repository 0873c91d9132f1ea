"""The dashboard's summary: success rate and completion time per task x control mode x operator, campaign
progress, live sessions and workers. Aggregated in SQL (GROUP BY), one query per part."""

from __future__ import annotations

from datetime import timedelta
from typing import Annotated

import sqlalchemy as sa
from fastapi import APIRouter, Query, Response

from vrx_api.deps import Admin, ContextDep, SessionDep
from vrx_api.responses import json_response
from vrx_api.routes.campaigns import progress_of
from vrx_api.schemas import CampaignProgress, GroupStats, StatsOut
from vrx_schemas.db import utcnow
from vrx_schemas.db.models import Campaign, Trajectory, Worker
from vrx_schemas.db.models import Session as SessionRow

router = APIRouter(prefix="/api/v1", tags=["stats"])


@router.get(
    "/stats",
    summary="Success rate and completion time per task x control mode x operator; campaign progress",
    response_model=StatsOut,
)
def stats(
    session: SessionDep,
    context: ContextDep,
    _: Admin,
    campaign_id: Annotated[str | None, Query(max_length=128, pattern=r"^[A-Za-z0-9_.\-]+$")] = None,
) -> Response:
    successes = sa.func.sum(sa.case((Trajectory.success, 1), else_=0))
    mean_completion = sa.func.avg(sa.case((Trajectory.success, Trajectory.duration_s)))
    query = sa.select(
        Trajectory.task, Trajectory.control_mode, Trajectory.operator_id, sa.func.count(), successes, mean_completion
    ).group_by(Trajectory.task, Trajectory.control_mode, Trajectory.operator_id)
    if campaign_id:
        query = query.where(Trajectory.campaign_id == campaign_id)
    groups = [
        GroupStats(
            task=task,
            control_mode=mode,
            operator_id=operator,
            trajectories=n,
            successes=int(ok),
            success_rate=int(ok) / n,
            mean_completion_s=float(mean) if mean is not None else None,
        )
        for task, mode, operator, n, ok, mean in session.execute(
            query.order_by(Trajectory.task, Trajectory.control_mode, Trajectory.operator_id)
        )
    ]
    per_campaign = (
        sa.select(Trajectory.campaign_id.label("cid"), sa.func.count().label("n"), successes.label("ok"))
        .group_by(Trajectory.campaign_id)
        .subquery()
    )
    campaigns = [
        CampaignProgress(
            campaign_id=c.id,
            name=c.name,
            state=c.state,
            **progress_of(int(ok or 0), int(n or 0), c.target_successes).model_dump(),
        )
        for c, n, ok in session.execute(
            sa.select(Campaign, per_campaign.c.n, per_campaign.c.ok)
            .outerjoin(per_campaign, per_campaign.c.cid == Campaign.id)
            .order_by(Campaign.created_at.desc())
            .limit(200)
        )
    ]
    live_sessions = session.scalar(
        sa.select(sa.func.count()).select_from(SessionRow).where(SessionRow.state.in_(("assigned", "active")))
    )
    horizon = utcnow() - timedelta(seconds=context.settings.worker_live_s)
    live_workers = session.scalar(sa.select(sa.func.count()).select_from(Worker).where(Worker.last_seen_at >= horizon))
    return json_response(
        StatsOut(
            trajectories=sum(g.trajectories for g in groups),
            successes=sum(g.successes for g in groups),
            groups=groups,
            campaigns=campaigns,
            live_sessions=live_sessions or 0,
            live_workers=live_workers or 0,
        )
    )
