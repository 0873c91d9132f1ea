"""`vrobotix up`: the whole collection stack on this machine (session service with its embedded Zenoh router
and WebSocket gateway, plus sim-worker processes) until Ctrl-C or SIGTERM; and the gateway variant of
`vrobotix bench load`."""

from __future__ import annotations

import signal
import time
from pathlib import Path
from types import FrameType
from typing import Annotated

import typer

from vrobotix.output import console, print_json_line


def up(
    workers: Annotated[int, typer.Option(min=1, help="Sim-worker processes to start.")] = 2,
    data_dir: Annotated[Path, typer.Option(help="Spools, object store, registries, tokens and logs.")] = Path("data"),
    host: Annotated[str, typer.Option(help="Address the gateway binds (0.0.0.0 for headsets on the LAN).")] = (
        "127.0.0.1"
    ),
    port: Annotated[int, typer.Option(help="Gateway port (WebSocket, /healthz, /metrics).")] = 8765,
    zenoh_port: Annotated[int, typer.Option(help="Port of the embedded Zenoh router (loopback).")] = 7447,
    capacity: Annotated[int, typer.Option(min=1, help="Sessions per worker.")] = 20,
    operator: Annotated[str, typer.Option(help="Operator id of the development token printed at start.")] = "dev",
) -> None:
    """Start the session service and N sim-workers; print where to connect and a development token."""
    from vrx_session.auth import LocalTokens
    from vrx_session.stack import UpStack

    stack = UpStack(data_dir, workers=workers, host=host, port=port, zenoh_port=zenoh_port, capacity=capacity)
    token = LocalTokens(stack.data_dir / "session" / "tokens.json").add(operator, name=f"{operator} (development)")
    stopping = False

    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        nonlocal stopping
        stopping = True

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        with console.status("starting the session service and workers"):
            stack.start()
        console.print(
            f"[bold]VRobotix is up[/]: gateway {stack.url} (health {stack.url.replace('ws', 'http', 1)}/healthz), "
            f"Zenoh router {stack.endpoint}, {workers} workers ({', '.join(stack.worker_ids())}), "
            f"data in {stack.data_dir}, logs in {stack.logs}\n"
            f"operator token for '{operator}': [bold]{token}[/]\nCtrl-C stops everything."
        )
        print_json_line(
            {
                "gateway": stack.url,
                "health": stack.url.replace("ws", "http", 1) + "/healthz",
                "zenoh": stack.endpoint,
                "token": token,
                "operator_id": operator,
                "workers": stack.worker_ids(),
                "data_dir": str(stack.data_dir),
            }
        )
        while not stopping:
            for wid in stack.supervise():
                console.print(f"worker {wid} exited: restarted on its spool")
            time.sleep(0.5)
    finally:
        with console.status("stopping: workers drain and upload, then the service"):
            stack.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    console.print("stopped")
