"""Settings of the session service (VRX_SESSION_*), from the environment or a .env file: one class, one place.

The service's own Zenoh session is the embedded router by default (mode router, listening on
tcp/127.0.0.1:7447); `zenoh_mode=peer` or `client` with `zenoh_connect` joins an existing zenohd network instead.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import zenoh
from pydantic import Field, FilePath, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from vrx_session.eventloop import DEFAULT as DEFAULT_LOOP
from vrx_session.eventloop import EventLoopKind
from vrx_sim.worker.settings import CONFIG_FILE_HELP, ZenohMode, _split, _unset_if_empty, zenoh_config


class SessionSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="VRX_SESSION_", env_file=".env", extra="ignore")

    host: str = Field("127.0.0.1", description="Address the WebSocket gateway and its HTTP endpoints bind.")
    port: int = Field(8765, ge=0, le=65535, description="Port of the gateway (WebSocket, /healthz, /metrics).")
    data_dir: Path = Field(Path("data/session"), description="Tokens file and resume secret of the embedded default.")
    zenoh_mode: ZenohMode = Field("router", description="router: the embedded router.")
    zenoh_listen: Annotated[list[str], NoDecode] = Field(
        default_factory=lambda: ["tcp/127.0.0.1:7447"], description="Zenoh endpoints to listen on (comma-separated)."
    )
    zenoh_connect: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="Zenoh endpoints to connect to (a zenohd network), comma-separated."
    )
    zenoh_config_file: FilePath | None = Field(None, description=CONFIG_FILE_HELP)
    tokens_file: Path | None = Field(None, description="LocalTokens file (JSON); default data_dir/tokens.json.")
    auth_url: str = Field("", description="API base URL: verify tokens with POST {auth_url}/api/v1/auth/verify.")
    auth_service_token: str = Field("", description="Bearer token of this service towards the API.")
    auth_cache_s: float = Field(30.0, ge=0.0, description="How long a token verification is reused.")
    resume_secret: str = Field("", description="HMAC key of resume tokens; default: data_dir/resume.key.")
    resume_ttl_s: float = Field(43200.0, gt=0.0, description="How long after its issue a resume token is honoured.")
    resume_wait_s: float = Field(
        8.0, ge=0.0, description="On resume, how long to wait for the session's worker to reappear (after a restart)."
    )
    default_robot: str = Field("panda", description="Robot of a session request that names none.")
    inputs_per_s: float = Field(200.0, gt=0.0, description="Sustained operator inputs per second per connection.")
    input_burst: int = Field(100, ge=1, description="Inputs a connection may send at once above the rate.")
    max_message_bytes: int = Field(64 * 1024, ge=1024, description="Larger WebSocket messages close the connection.")
    hello_timeout_s: float = Field(10.0, gt=0.0, description="A connection that sends no Hello in time is closed.")
    open_timeout_s: float = Field(10.0, gt=0.0, description="How long a worker may take to open a session.")
    query_timeout_s: float = Field(10.0, gt=0.0, description="Timeout of control requests forwarded to workers.")
    event_loop: EventLoopKind = Field(
        DEFAULT_LOOP,
        description="The gateway's event loop: uvloop (less CPU a message: see vrx_session.eventloop) or asyncio.",
    )
    log_level: str = Field("INFO", description="Logging level of the service process.")

    @field_validator("zenoh_listen", "zenoh_connect", mode="before")
    @classmethod
    def _lists(cls, value: object) -> object:
        return _split(value)

    @field_validator("zenoh_config_file", mode="before")
    @classmethod
    def _no_file(cls, value: object) -> object:
        return _unset_if_empty(value)

    @property
    def tokens_path(self) -> Path:
        return self.tokens_file or self.data_dir / "tokens.json"

    def zenoh_config(self) -> zenoh.Config:
        return zenoh_config(self.zenoh_mode, self.zenoh_listen, self.zenoh_connect, config_file=self.zenoh_config_file)
