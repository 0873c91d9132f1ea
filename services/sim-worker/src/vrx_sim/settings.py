"""Settings of the sim-worker, from the environment (prefix VRX_SIM_) or a .env file: one class, one place."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from vrx_sim.scene import PhysicsOptions


class SimWorkerSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="VRX_SIM_", env_file=".env", extra="ignore")

    robot: str = Field("panda", description="Robot description used when a request names none.")
    data_dir: Path = Field(Path("data"), description="Where trajectories are spooled before upload.")
    flush_interval_ticks: int = Field(50, ge=1, le=100, description="Ticks per MCAP chunk (<= 1 s at 100 Hz).")
    max_sessions: int = Field(30, ge=1, description="Sessions one worker process hosts.")
    store_url: str = Field("", description="Object store for trajectories (file://, s3://); empty: data_dir/objects.")
    keep_uploaded: bool = Field(False, description="Keep spooled files after registration (in spool/done).")
    substeps: int = Field(
        PhysicsOptions.substeps,
        ge=1,
        le=50,
        description="Physics steps in each 100 Hz tick (the timestep is 1 / (100 * substeps) s): more is finer "
        "contact physics at proportionally more CPU a session. Every trajectory records its own.",
    )

    @property
    def physics(self) -> PhysicsOptions:
        """The simulation settings the sessions of this process run with."""
        return PhysicsOptions(substeps=self.substeps)

    @property
    def trajectory_dir(self) -> Path:
        """Where `vrobotix collect` writes trajectories (no spool, no upload)."""
        return self.data_dir / "trajectories"

    @property
    def spool_dir(self) -> Path:
        return self.data_dir / "spool"

    @property
    def registry_path(self) -> Path:
        """The embedded registry (SQLite) that stands in for the API's registration until the API exists."""
        return self.data_dir / "registry.sqlite"
