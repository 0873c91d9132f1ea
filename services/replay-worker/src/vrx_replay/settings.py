"""Settings of the replay workers (VRX_REPLAY_*), from the environment.

The embedded default needs none of them: the object store is ``<data_dir>/objects`` (the same folder the
sim-workers upload to), the queue is Celery's SQLAlchemy transport on a SQLite file in the data dir, and results
are not reported anywhere but the logs. The distributed deployment sets ``store_url`` (s3://...), ``broker_url``
(redis://...), ``api_url`` and ``service_token``.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from vrx_schemas.tasks import default_broker_url
from vrx_sim.storage.store import default_store_url


class ReplaySettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="VRX_REPLAY_", env_file=".env", extra="ignore")

    data_dir: Path = Field(Path("data"), description="The embedded default's data folder.")
    store_url: str = Field("", description="Object store of trajectories and exports; empty: data_dir/objects.")
    broker_url: str = Field("", description="Celery broker (redis://...); empty: SQLite queue in data_dir.")
    api_url: str = Field("", description="The API that receives progress and results; empty: logs only.")
    service_token: str = Field("", description="Bearer token of the service role, for the API.")
    work_dir: Path | None = Field(None, description="Staging of exports and downloads; default data_dir/replay-work.")
    visibility_timeout_s: float = Field(
        3600.0,
        gt=0,
        description="Redis broker: a task taken by a worker that died unacknowledged is delivered again after "
        "this long. Must exceed the longest export.",
    )
    render_quality: str = Field("fast", pattern="^(fast|high)$", description="fast: no shadows/MSAA (CPU).")

    def resolved_store_url(self) -> str:
        return self.store_url or default_store_url(self.data_dir)

    def resolved_broker_url(self) -> str:
        return self.broker_url or default_broker_url(self.data_dir)

    def resolved_work_dir(self) -> Path:
        return self.work_dir or self.data_dir / "replay-work"
