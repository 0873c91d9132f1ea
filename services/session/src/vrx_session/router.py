"""The embedded Zenoh router of the single-machine default: the session service's own Zenoh session, opened in
router mode and listening on tcp/127.0.0.1:7447 (VRX_SESSION_ZENOH_*). Sim-workers and Zenoh fake headsets
connect to it (VRX_ZENOH_CONNECT=tcp/127.0.0.1:7447); in a distributed deployment the service joins zenohd
routers instead (VRX_SESSION_ZENOH_MODE=peer or client with VRX_SESSION_ZENOH_CONNECT). Zenoh's own tuning (transport
queues, TLS, access control) comes from a Zenoh configuration file, VRX_SESSION_ZENOH_CONFIG_FILE (for workers and
headsets VRX_ZENOH_CONFIG_FILE), under those settings."""

from __future__ import annotations

import logging

import zenoh

from vrx_session.settings import SessionSettings

log = logging.getLogger("vrx_session.router")


def open_zenoh(settings: SessionSettings) -> zenoh.Session:
    """The service's Zenoh session (a router by default); raises with the endpoints when it cannot listen."""
    conf = settings.zenoh_config()  # a bad VRX_SESSION_ZENOH_CONFIG_FILE raises here, naming the file
    try:
        session = zenoh.open(conf)
    except Exception as exc:
        raise RuntimeError(
            f"could not open Zenoh in {settings.zenoh_mode} mode on {settings.zenoh_listen} ({exc}); is another "
            "router on that port? Set VRX_SESSION_ZENOH_LISTEN to another endpoint."
        ) from exc
    log.info(
        "zenoh open",
        extra={
            "mode": settings.zenoh_mode,
            "listen": settings.zenoh_listen,
            "connect": settings.zenoh_connect,
            "zid": str(session.zid()),
        },
    )
    return session
