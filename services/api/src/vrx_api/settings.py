"""The API's settings (``VRX_API_*``): database, object store, queue, bootstrap secrets, listen address.

Secrets have no working default: outside development mode the API refuses to start without an admin and a
service token of at least 24 characters. In development mode (``VRX_API_DEV_MODE=1``) the fixed values
``DEV_ADMIN_TOKEN`` and ``DEV_SERVICE_TOKEN`` below are used where none is set; never deploy that way.
"""

from __future__ import annotations

from pathlib import Path
from typing import Final

from pydantic import Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict

from vrx_sim.storage.store import default_store_url

DEV_ADMIN_TOKEN: Final = "vrx-dev-admin-token-not-for-production"
DEV_SERVICE_TOKEN: Final = "vrx-dev-service-token-not-for-production"
MIN_SECRET_LENGTH: Final = 24


class SettingsError(ValueError):
    """The settings cannot run the API; the message says which variable to set."""


class ApiSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="VRX_API_", extra="ignore")

    data_dir: Path = Field(default=Path("data"), description="Folder of the embedded defaults.")
    database_url: str = Field(default="", description="SQLAlchemy URL; default sqlite:///<data_dir>/api.sqlite.")
    store_url: str = Field(default="", description="Object store; default file://<data_dir>/objects.")
    broker_url: str = Field(default="", description="Celery broker; default sqla+sqlite:///<data_dir>/queue.sqlite.")
    dev_mode: bool = False
    admin_token: SecretStr | None = None
    service_token: SecretStr | None = None
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)
    log_level: str = "INFO"
    dispatch_interval_s: float = Field(default=1.0, gt=0, description="Outbox poll period (woken on writes too).")
    worker_live_s: float = Field(default=10.0, gt=0, description="A worker seen within this is live.")
    presign_ttl_s: int = Field(default=900, gt=0, description="Lifetime of presigned download URLs (s3 stores).")

    def resolved_database_url(self) -> str:
        return self.database_url or f"sqlite:///{(self.data_dir / 'api.sqlite').resolve()}"

    def resolved_store_url(self) -> str:
        return self.store_url or default_store_url(self.data_dir)

    def resolved_broker_url(self) -> str:
        return self.broker_url or f"sqla+sqlite:///{(self.data_dir / 'queue.sqlite').resolve()}"

    def bootstrap_secrets(self) -> tuple[str, str]:
        """The admin and service secrets to install at start; SettingsError where they are unusable."""
        admin = self.admin_token.get_secret_value() if self.admin_token else ""
        service = self.service_token.get_secret_value() if self.service_token else ""
        if self.dev_mode:
            return admin or DEV_ADMIN_TOKEN, service or DEV_SERVICE_TOKEN
        problems = []
        for var, value in (("VRX_API_ADMIN_TOKEN", admin), ("VRX_API_SERVICE_TOKEN", service)):
            if not value:
                problems.append(f"{var} is not set")
            elif len(value) < MIN_SECRET_LENGTH or value in (DEV_ADMIN_TOKEN, DEV_SERVICE_TOKEN):
                problems.append(f"{var} must be a random secret of at least {MIN_SECRET_LENGTH} characters")
        if problems:
            raise SettingsError(
                "; ".join(problems) + " (generate one with `python -c 'import secrets; print(secrets.token_urlsafe"
                "(32))'`, or set VRX_API_DEV_MODE=1 for development only)"
            )
        return admin, service
