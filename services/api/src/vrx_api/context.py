"""What the app holds for its lifetime: settings, the database, the object store, the outbox dispatcher."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import sqlalchemy as sa
from sqlalchemy.orm import Session, sessionmaker

from vrx_api.auth import PrincipalCache
from vrx_api.settings import ApiSettings
from vrx_sim.storage.store import TrajectoryStore


@dataclass
class ApiContext:
    settings: ApiSettings
    engine: sa.Engine
    sessions: sessionmaker[Session]
    store: TrajectoryStore
    outbox_wakeup: threading.Event = field(default_factory=threading.Event)
    principals: PrincipalCache = field(default_factory=PrincipalCache)

    def outbox_written(self) -> None:
        """Wakes the dispatcher after a commit that wrote outbox rows (it polls anyway)."""
        self.outbox_wakeup.set()
