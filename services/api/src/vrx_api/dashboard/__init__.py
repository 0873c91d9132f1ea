"""The live dashboard of the API: pages for lab admins (overview, trajectory browser with a 3D replay and QA,
exports and training runs), served by the API itself from ``static/`` with no CDN, and the JSON routes the
pages need besides the resource routes (a trajectory's scene, the exports list).

Wire it into an app with ``mount(app)`` after the resource routers.
"""

from __future__ import annotations

from fastapi import APIRouter, FastAPI
from fastapi.staticfiles import StaticFiles

from vrx_api.dashboard.routes import STATIC, DashboardState, api, pages

router = APIRouter()
router.include_router(api)
router.include_router(pages)


def mount(app: FastAPI) -> None:
    """Adds the dashboard's routes, its static files under /dashboard/static, and its caches to `app`."""
    app.state.dashboard = DashboardState()
    app.include_router(router)
    app.mount("/dashboard/static", StaticFiles(directory=STATIC), name="dashboard-static")


__all__ = ["mount", "router"]
