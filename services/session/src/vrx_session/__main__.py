"""`python -m vrx_session`: the session service (embedded Zenoh router + WebSocket gateway) until SIGTERM/SIGINT.

Settings from VRX_SESSION_*. On SIGTERM or SIGINT every connection is closed with 1012 (service restart) and
the worker sessions stay up, so clients that reconnect to the restarted service resume them.
"""

from __future__ import annotations

import asyncio
import gc
import logging
import signal
import sys

from vrx_session import eventloop
from vrx_session.app import build
from vrx_session.settings import SessionSettings
from vrx_sim.worker import logs

log = logging.getLogger("vrx_session")


async def serve(settings: SessionSettings) -> None:
    app = build(settings)
    await app.start()
    gc.freeze()  # what start-up loaded lives as long as the process: full collections no longer stall the gateway
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    log.info(
        "listening",
        extra={
            "gateway": f"ws://{settings.host}:{app.gateway.port}",
            "health": f"http://{settings.host}:{app.gateway.port}/healthz",
            "zenoh": settings.zenoh_listen,
        },
    )
    await stop.wait()
    log.info("stopping")
    await app.stop()
    log.info("exited")


def main() -> int:
    settings = SessionSettings()
    logs.configure(settings.log_level, behind=True)  # the event loop never waits on stderr
    try:
        eventloop.run(serve(settings), settings.event_loop)
    except RuntimeError as exc:
        log.error("cannot start", extra={"error": str(exc)})
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
