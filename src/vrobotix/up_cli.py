"""`vrobotix up`: the whole collection stack on this machine (session service with its embedded Zenoh router
and WebSocket gateway, plus sim-worker processes) until Ctrl-C or SIGTERM; and the gateway variant of
`vrobotix bench load`."""

from __future__ import annotations

import signal
import time
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Annotated

import typer

from vrobotix.output import console, print_json_line

if TYPE_CHECKING:
    from vrx_sim.worker.loadbench import LoadBenchResult


def up(
    workers: Annotated[int, typer.Option(min=1, help="Sim-worker processes to start.")] = 2,
    data_dir: Annotated[Path, typer.Option(help="Spools, object store, registries, tokens and logs.")] = Path("data"),
    host: Annotated[
        str,
        typer.Option(help="Address the gateway and the Zenoh router bind (0.0.0.0: headsets, benchmarks on the LAN)."),
    ] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="Gateway port (WebSocket, /healthz, /metrics).")] = 8765,
    zenoh_port: Annotated[int, typer.Option(help="Port of the embedded Zenoh router (on --host).")] = 7447,
    capacity: Annotated[int, typer.Option(min=1, help="Sessions per worker.")] = 20,
    operator: Annotated[str, typer.Option(help="Operator id of the development token printed at start.")] = "dev",
    api: Annotated[
        bool,
        typer.Option(help="Also the API (+ dashboard) and a replay worker; tokens and trajectories go through it."),
    ] = True,
    api_port: Annotated[int, typer.Option(help="API port (http://127.0.0.1:PORT, dashboard at /dashboard).")] = 8000,
) -> None:
    """Start the API, a replay worker, the session service and N sim-workers; print where to connect and tokens."""
    from vrx_session.auth import LocalTokens
    from vrx_session.stack import UpStack

    stack = UpStack(
        data_dir, workers=workers, host=host, port=port, zenoh_port=zenoh_port, capacity=capacity,
        api_port=api_port if api else None,
    )  # fmt: skip
    stopping = False

    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        nonlocal stopping
        stopping = True

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        with console.status("starting the stack"):
            stack.start()
        api_info: dict[str, str] = {}
        if api:
            token = stack.operator_token(operator)
            api_info = {
                "api": stack.api_url,
                "dashboard": f"{stack.api_url}/dashboard/",
                "admin_token": stack.secrets["admin"],
            }
            console.print(
                f"API {api_info['api']} (dashboard {api_info['dashboard']}), admin token: {api_info['admin_token']}"
            )
        else:
            token = LocalTokens(stack.data_dir / "session" / "tokens.json").add(operator, name=f"{operator} (dev)")
        console.print(
            f"[bold]VRobotix is up[/]: gateway {stack.url} (health {stack.url.replace('ws', 'http', 1)}/healthz), "
            f"Zenoh router {stack.endpoint}, {workers} workers ({', '.join(stack.worker_ids())}; metrics "
            f"{', '.join(stack.worker_metrics_urls().values())}), data in {stack.data_dir}, logs in {stack.logs}\n"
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
                "worker_metrics": stack.worker_metrics_urls(),
                "data_dir": str(stack.data_dir),
                **api_info,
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


def bench_load(
    operators: Annotated[int, typer.Option(min=1, help="Fake headsets (scripted operators).")] = 8,
    seconds: Annotated[float, typer.Option(min=1.0, help="How long the operators play episodes.")] = 20.0,
    workers: Annotated[
        int | None, typer.Option(min=1, help="Sim-worker processes started on this machine (default 2).")
    ] = None,
    task: Annotated[str, typer.Option(help="Task the operators play.")] = "push",
    via: Annotated[
        str, typer.Option(help="zenoh: headsets on Zenoh directly; gateway: through the WebSocket gateway.")
    ] = ("zenoh"),
    inputs: Annotated[
        str,
        typer.Option(
            help="recorded: a scripted operator's inputs, recorded before the run, played back by each headset (a "
            "stand-in for a machine elsewhere that takes little of the workers' cores); scripted: a closed-loop "
            "operator per headset (its CPU taken from the same cores)."
        ),
    ] = "recorded",
    realtime: Annotated[
        bool,
        typer.Option(
            "--realtime/--fair",
            help="The workers started here tick real-time, as infra/compose.yaml deploys them (over Zenoh their "
            "Zenoh threads too), where this machine grants it (root or CAP_SYS_NICE; refused, they tick fair and "
            "the JSON line says realtime false); --fair: the fair scheduler, the workers' default. "
            "VRX_WORKER_REALTIME_PRIORITY and VRX_WORKER_REALTIME_ZENOH in the environment take precedence.",
        ),
    ] = True,
    connect: Annotated[
        str,
        typer.Option(
            help="Zenoh endpoints (comma-separated) of a running deployment, e.g. tcp/10.0.0.5:7447: only the "
            "headsets run here, on its workers (with --via gateway also --url and --token)."
        ),
    ] = "",
    url: Annotated[str, typer.Option(help="With --connect and --via gateway: its gateway, ws://host:port.")] = "",
    token: Annotated[
        str, typer.Option(envvar="VRX_BENCH_TOKEN", help="With --url: an operator token of that deployment.")
    ] = "",
    keep: Annotated[
        Path | None,
        typer.Option(
            help="Run in this folder (new or empty) and leave it: the workers' JSON logs (tick stats, long ticks), "
            "spools and stored trajectories, which a run otherwise removes once it has counted them."
        ),
    ] = None,
    sched_trace: Annotated[
        bool,
        typer.Option(
            help="Record the kernel's scheduler trace while the headsets play (Linux, root): the line then says "
            "how long the workers' ticks overlapped and how long their Zenoh threads waited for a core; the trace "
            "and its summary by thread are in the run's folder (sched-trace.txt, sched-trace.json: see --keep)."
        ),
    ] = False,
) -> None:
    """Worker processes and N fake headsets (over Zenoh, or through the gateway): tick rate, late ticks, latency.
    With --connect, the headsets alone on this machine against a running deployment (vrobotix up elsewhere)."""
    if via not in ("zenoh", "gateway"):
        raise typer.BadParameter(f"--via must be zenoh or gateway, not {via!r}")
    if inputs not in ("scripted", "recorded"):
        raise typer.BadParameter(f"--inputs must be scripted or recorded, not {inputs!r}")
    endpoints = [e.strip() for e in connect.split(",") if e.strip()]
    if endpoints and workers is not None:
        raise typer.BadParameter("--workers starts workers here; with --connect the deployment's workers play")
    if (url or token) and not endpoints:
        raise typer.BadParameter("--url and --token name a running deployment: give its Zenoh endpoints (--connect)")
    if endpoints and via == "gateway" and not (url and token):
        raise typer.BadParameter("--via gateway with --connect needs the gateway's --url and an operator --token")
    if (url or token) and via != "gateway":
        raise typer.BadParameter("--url and --token are the gateway's: add --via gateway")
    if keep is not None and endpoints:
        raise typer.BadParameter("--keep keeps the folder of workers started here; with --connect none is")
    if sched_trace and endpoints:
        raise typer.BadParameter("--sched-trace records this machine's cores; with --connect the workers are elsewhere")
    n_workers = 2 if workers is None else workers
    from vrx_sim.worker import schedtrace
    from vrx_sim.worker.loadbench import deployed_policy, environment, unfit_to_keep

    if sched_trace and (reason := schedtrace.unavailable()):
        raise typer.BadParameter(reason, param_hint="--sched-trace")

    if keep is not None and (unfit := unfit_to_keep(keep)):
        raise typer.BadParameter(unfit, param_hint="--keep")

    if via == "gateway":
        from vrx_session.loadbench import run_gateway_load_bench

        def run() -> LoadBenchResult:
            return run_gateway_load_bench(
                operators,
                seconds,
                n_workers,
                task,
                inputs,
                connect=endpoints,
                url=url,
                token=token,
                keep=keep,
                sched_trace=sched_trace,
            )
    else:
        from vrx_sim.worker.loadbench import run_load_bench

        def run() -> LoadBenchResult:
            return run_load_bench(
                operators, seconds, n_workers, task, inputs, connect=endpoints, keep=keep, sched_trace=sched_trace
            )

    where = f"the workers at {', '.join(endpoints)}" if endpoints else f"{n_workers} workers"
    policy = environment(deployed_policy(realtime, via_zenoh=via == "zenoh"))  # the workers' and headsets'
    with policy, console.status(f"{operators} operators ({inputs}, via {via}) on {where} for {seconds:.0f} s"):
        result = run()
    console.print(
        f"{result.episodes} episodes ({result.episodes_succeeded} succeeded),"
        f" tick rate {result.tick_rate_p50_hz:.1f} Hz,"
        f" late {result.late_ticks_pct:.2f} %, input->state p50 {result.input_to_state_ms_p50:.1f} ms"
        f" p99 {result.input_to_state_ms_p99:.1f} ms (bare Zenoh round trip {result.zenoh_rtt_us_p50:.0f} us)"
    )
    if result.realtime and result.realtime_cap_pct is None:
        console.print(
            "The kernel's cap on real-time threads was lifted: ticks were later with it lifted than under the"
            " default (kernel.sched_rt_runtime_us = 950000: infra/sysctl.d/90-vrobotix-worker.conf)"
        )
    if sched_trace:
        console.print(
            f"scheduler trace: the ticks of two workers overlapped {_pct(result.ticks_overlap_pct)} of the time;"
            f" the workers' Zenoh threads waited for a core {_ms(result.zenoh_wait_ms_p99)} at the p99, and of"
            f" their waits over 2 ms {_pct(result.zenoh_waits_behind_ticks_pct)} while every core ran a tick"
        )
    if keep is not None:
        console.print(f"the run's folder is kept: {keep}")
    print_json_line({**result.to_json(), "via": via, "inputs": inputs})


def _pct(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1f} %"


def _ms(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1f} ms"
