"""Settings of the worker runtime (VRX_WORKER_*) and of its Zenoh session (VRX_ZENOH_*), from the environment.

The simulation settings proper (robot, data dir, chunking, max sessions) stay in vrx_sim.settings
(SimWorkerSettings, VRX_SIM_*); these classes add what only a networked worker needs.
"""

from __future__ import annotations

import json
import os
import re
import socket
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Literal

import zenoh
from pydantic import Field, FilePath, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from vrx_sim.worker.keepawake import STEP_ASIDE_S

_NOT_ID = re.compile(r"[^A-Za-z0-9_\-]")


def default_worker_id() -> str:
    """host-pid, reduced to the characters a key id may hold."""
    return _NOT_ID.sub("-", f"{socket.gethostname()}-{os.getpid()}")[-64:]


def _split(value: object) -> object:
    """Comma-separated lists from the environment ("a,b"), JSON lists ('["a","b"]') or lists as they are."""
    if isinstance(value, str):
        text = value.strip()
        if text.startswith("["):
            return json.loads(text)
        return [part.strip() for part in text.split(",") if part.strip()]
    return value


def _unset_if_empty(value: object) -> object:
    """An empty variable (VRX_ZENOH_CONFIG_FILE=) means no file, as in compose files that leave one blank."""
    return None if isinstance(value, str) and not value.strip() else value


# The real-time priority infra/compose.yaml gives the workers (VRX_WORKER_REALTIME_PRIORITY), which the load
# benchmark's workers get too unless told otherwise: below the kernel's threaded interrupts (50), so that the
# machine's own real-time work goes first.
DEPLOYED_REALTIME_PRIORITY = 10


def spread_phase(index: int, count: int) -> str:
    """VRX_WORKER_TICK_PHASE of worker `index` of the `count` on one host: their ticks spread evenly over the
    period."""
    if not 0 <= index < count:
        raise ValueError(f"worker index {index} is not one of {count}")
    return repr(index / count)


ZenohMode = Literal["peer", "client", "router"]
# Batches Zenoh may queue on a link for data-priority messages (states, events, inputs) before it drops what is
# put (Zenoh's default: 2). When a worker's or a headset's threads wait for a core, a worker's states pile up: at
# 40 operators here, 7 of 22 runs with Zenoh's 2 dropped 4-201 states; with 16 (about 250 ms of one worker's
# states), none of 10, one of them through a 348 ms stall. Batches are allocated as they fill.
DATA_QUEUE_KEY = "transport/link/tx/queue/size/data"
DATA_QUEUE_BATCHES = 16
CONFIG_FILE_HELP = (
    "A Zenoh configuration file (JSON5, Zenoh's own format: transport queues and batching, TLS, access control) "
    "to start from; the mode, endpoints and scouting settings are applied on top of it."
)


def zenoh_config(
    mode: ZenohMode,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    multicast_scouting: bool = False,
    config_file: Path | None = None,
) -> zenoh.Config:
    """The Zenoh configuration of one of our processes: `config_file` (if any), then these settings over it. The
    data queue is DATA_QUEUE_BATCHES deep unless the file sets another depth than Zenoh's default."""
    if config_file is None:
        conf = zenoh.Config()
    else:
        try:
            conf = zenoh.Config.from_file(str(config_file))
        except Exception as exc:  # zenoh.ZError: not JSON5, or keys and values Zenoh does not know
            raise ValueError(f"the Zenoh configuration file {config_file} cannot be used: {exc}") from exc
    if config_file is None or conf.get_json(DATA_QUEUE_KEY) == zenoh.Config().get_json(DATA_QUEUE_KEY):
        conf.insert_json5(DATA_QUEUE_KEY, str(DATA_QUEUE_BATCHES))  # no file, or one that leaves Zenoh's depth
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(multicast_scouting))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return conf


class ZenohSettings(BaseSettings):
    """How this process joins the Zenoh network. Multicast scouting is off by default: peers find each other
    through the explicit endpoints only, which makes loopback tests and deployments deterministic."""

    model_config = SettingsConfigDict(env_prefix="VRX_ZENOH_", env_file=".env", extra="ignore")

    mode: ZenohMode = Field("peer", description="Zenoh session mode.")
    connect: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="Endpoints to connect to, e.g. tcp/127.0.0.1:7447 (comma-separated)."
    )
    listen: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="Endpoints to listen on; empty: Zenoh's default for the mode."
    )
    multicast_scouting: bool = Field(False, description="Discover peers by UDP multicast (off: explicit only).")
    config_file: FilePath | None = Field(None, description=CONFIG_FILE_HELP)

    @field_validator("connect", "listen", mode="before")
    @classmethod
    def _lists(cls, value: object) -> object:
        return _split(value)

    @field_validator("config_file", mode="before")
    @classmethod
    def _no_file(cls, value: object) -> object:
        return _unset_if_empty(value)

    def config(self) -> zenoh.Config:
        return zenoh_config(self.mode, self.listen, self.connect, self.multicast_scouting, self.config_file)


class WorkerSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="VRX_WORKER_", env_file=".env", extra="ignore")

    worker_id: str = Field(default_factory=default_worker_id, pattern=r"^[A-Za-z0-9_\-]{1,64}$")
    capacity: int | None = Field(None, ge=1, description="Sessions hosted at most; default VRX_SIM_MAX_SESSIONS.")
    tick_budget_pct: float = Field(
        90.0,
        gt=0.0,
        le=100.0,
        description="A new session is refused once one more, at the measured wall time of a session's tick, would "
        "make the ticks take more than this share of each period (the sessions hosted carry on): the capacity of "
        "a slower or shared host is then what it holds (see vrx_sim.worker.budget).",
    )
    drain_timeout_s: float = Field(60.0, ge=0.0, description="After SIGTERM, how long running episodes may go on.")
    idle_timeout_s: float = Field(
        120.0, gt=0.0, description="A session without input or control for this long is ended and closed."
    )
    late_tolerance_ms: float = Field(1.0, ge=0.0, description="A tick starting later than its deadline + this is late.")
    batch_helpers: bool = Field(
        True,
        description="Every thread of the worker but the tick thread runs SCHED_BATCH, so that none preempts a "
        "tick when it wakes (see vrx_sim.worker.cpu); false: all SCHED_OTHER.",
    )
    spin_wait: bool = Field(
        True,
        description="While episodes run, wait for the next tick yielding the CPU in a loop instead of sleeping "
        "(after sleeping, a tick cost up to 2.5x its CPU on the virtual machines measured, after yielding "
        "1.9x at most). The worker "
        "then holds its core while it has sessions; false: sleep, for machines shared with other work.",
    )
    realtime_priority: int = Field(
        0,
        ge=0,
        le=99,
        description="1-99: the tick thread runs real-time (SCHED_FIFO at this priority; needs CAP_SYS_NICE or "
        "root), sleeps between ticks and puts its sessions' states itself (see vrx_sim.worker.cpu); refused, it "
        "logs why and runs as with 0. 0: the fair scheduler (batch_helpers, spin_wait).",
    )
    realtime_gil_switch_ms: float = Field(
        0.5,
        gt=0.0,
        le=100.0,
        description="With a real-time tick thread: the interval after which a thread waiting for the GIL asks its "
        "holder to hand it over (Python's default 5 ms; a real-time tick woken while a helper thread held the GIL "
        "waited up to that long). The process's interval is this while the tick thread runs real-time.",
    )
    keep_cores_awake: bool = Field(
        True,
        description="With a real-time tick thread: one process per core the worker may use (all but "
        "keep_awake_headroom_cores of them) spins at the lowest priority (SCHED_IDLE, nice 19), so that those cores "
        "do not go idle between ticks; on a virtual machine an idle core "
        "goes back to the host, and a tick after that cost 1.4x and woke later (see vrx_sim.worker.keepawake). "
        "One per core on a machine, however many workers. False for machines shared with other work: the cores "
        "then show busy all the time.",
    )
    keep_awake_headroom_cores: int = Field(
        1,
        ge=0,
        le=64,
        description="With keep_cores_awake: how many of the worker's cores are left without a keeper (the "
        "highest numbered). A virtual machine's disk and network work runs on the host within the machine's CPU "
        "allowance; with every core spinning it went over it and the host held all the cores at once, 10-30 ms "
        "to the end of its 100 ms period (see vrx_sim.worker.keepawake). 0: every core, for bare metal.",
    )
    keep_awake_step_aside_s: float = Field(
        STEP_ASIDE_S,
        ge=0.0,
        le=60.0,
        description="With keep_cores_awake: how long a keeper sleeps once it finds it was starved (it waited 20 ms "
        "for its core, got under 6.3 % of it over the trailing 950 ms, or ran on 12 ms while the tick thread held "
        "on its core did not wake). Linux's deadline server for the fair scheduler (6.12 and later) otherwise ran "
        "the always runnable keeper for up to 50 ms at once at the end of each second that real-time work filled "
        "its core, and a tick held on that core waited it out (see vrx_sim.worker.keepawake). 1 s, the server's "
        "period, wakes it into a fresh one. 0: it never steps aside.",
    )
    realtime_tick_threads: int = Field(
        1,
        ge=0,
        le=64,
        description="With a real-time tick thread: how many threads run the ticks. 1: the tick thread alone, on any "
        "core (the kernel wakes it where it ran, or on a free core). More: each sleeps held on a core of its own "
        "and the first awake at a deadline runs the tick (a virtual machine's core now and then wakes its thread "
        "milliseconds late; see vrx_sim.worker.scheduler); 0: one per core the process may use. Racing, they run "
        "the ticks on either core by chance: 40 operators over Zenoh, nine alternating pairs, the thread "
        "alone had fewer late ticks in 8 (mean 0.93 against 2.18 %, p99 input-to-state median 17.0 against "
        "22.5 ms) and a session's tick cost it 6 % less.",
    )
    realtime_zenoh: bool = Field(
        False,
        description="With a real-time tick thread: Zenoh's threads (its runtime, started with the worker's "
        "session) run real-time one priority below it, so that inputs reach the tick and states leave while the "
        "cores are busy. For operators that reach the workers over Zenoh (40 operators, 2 workers, five "
        "alternating pairs: p99 input-to-state 13.2-29.2 against 16.3-27.9 ms, four of five lower, late ticks no "
        "higher); not where a gateway shares the workers' cores: it then waits behind them (p99 143 / 156 against "
        "85 / 68 ms, two pairs). False: SCHED_BATCH, as every other helper.",
    )
    tick_phase: float | None = Field(
        None,
        ge=0.0,
        lt=1.0,
        description="Where in the tick period this worker's ticks fall, as a fraction of it, on the host's "
        "monotonic clock: the workers of one host at 0, 1/n, 2/n, ... take turns on its cores instead of meeting "
        "on them by chance (`vrobotix up` and the load benchmark set it). Unset: from the worker's start.",
    )
    tick_group: int = Field(
        5,
        ge=0,
        description="Sessions ticked as one group: each group takes its inputs just before its physics and sends "
        "its states right after, so an input that arrives while the earlier groups tick is applied in this tick "
        "and a state does not wait for the later groups' physics (40 operators, 2 real-time workers, three "
        "alternating pairs: p50 input-to-state 7.3 against 9.5 ms, p99 15.6 against 19.3 ms, late ticks no "
        "higher). 0: one group (phase-by-phase batching over every session, its states out midway and at the end).",
    )
    preload: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="'robot/task' scenes compiled at start (comma-separated), e.g. panda/push."
    )
    log_level: str = Field("INFO", description="Logging level of the worker process.")
    api_url: str = Field(
        "", description="The API that registers trajectories (http://host:8000); empty: the local SQLite registry."
    )
    service_token: str = Field("", description="Bearer token of the service role, for the API (with api_url).")
    stats_interval_s: float = Field(30.0, gt=0.0, description="Tick statistics are logged this often.")
    metrics_port: int | None = Field(
        None,
        ge=0,
        le=65535,
        description="Serve /healthz, /readyz and Prometheus /metrics on this port (0: a free one, logged); unset: "
        "none (vrx_sim.worker.observe).",
    )
    metrics_host: str = Field("127.0.0.1", description="The address /metrics listens on (0.0.0.0: every one).")

    @field_validator("preload", mode="before")
    @classmethod
    def _lists(cls, value: object) -> object:
        return _split(value)

    @field_validator("preload")
    @classmethod
    def _scenes(cls, value: list[str]) -> list[str]:
        for scene in value:
            if scene.count("/") != 1:
                raise ValueError(f"preload entry {scene!r} must be 'robot/task', e.g. panda/push")
        return value
