"""`python -m vrx_sim.worker`: one sim-worker process on the Zenoh network until SIGTERM or SIGINT.

Settings come from the environment: VRX_SIM_* (simulation, data dir, max sessions), VRX_WORKER_* (id, capacity,
drain timeout, preload; api_url + service_token register trajectories with the API instead of the local
registry) and VRX_ZENOH_* (mode, connect, listen, multicast scouting). SIGTERM or SIGINT drains (no new sessions
or episodes; running episodes get VRX_WORKER_DRAIN_TIMEOUT_S to finish, then end with reason 'worker
draining'); a second signal ends them at once. Exit status 0 after a drain.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
import time
from types import FrameType

import zenoh

from vrx_sim.settings import SimWorkerSettings
from vrx_sim.storage import LocalRegistry, Spool, TrajectoryStore, Uploader, default_store_url
from vrx_sim.storage.http_registry import HttpRegistry
from vrx_sim.storage.registry import TrajectoryRegistry
from vrx_sim.worker import cpu, logs
from vrx_sim.worker.keepawake import KeepAwake, cpu_quota, kept_cores
from vrx_sim.worker.observe import ObserveServer
from vrx_sim.worker.runtime import WorkerRuntime
from vrx_sim.worker.settings import WorkerSettings, ZenohSettings

log = logging.getLogger("vrx_sim.worker")
UPLOAD_DRAIN_S = 10.0


def open_zenoh(zenoh_settings: ZenohSettings, worker_settings: WorkerSettings) -> tuple[zenoh.Session, bool]:
    """The worker's Zenoh session, and whether its threads run real-time. Zenoh's runtime threads start with it
    and take the policy of the thread that opens it: real-time one priority below the tick thread where the tick
    thread runs real-time and `realtime_zenoh` says so, else the process's (SCHED_BATCH). Otherwise the inputs
    waited in the kernel and the states in Zenoh's queues for a core while the real-time ticks and the real-time
    headsets of the load benchmark ran."""
    before = cpu.policy_of_thread(0)
    tick_priority = worker_settings.realtime_priority
    realtime = worker_settings.realtime_zenoh and cpu.helper_thread(tick_priority, "Zenoh's threads")
    try:
        session = zenoh.open(zenoh_settings.config())
    finally:
        if realtime:
            cpu.set_thread_policy(before)  # the threads started from here on: helpers again
    if realtime:
        log.info("Zenoh's threads run real-time", extra={"priority": cpu.priority_below(tick_priority)})
    return session, realtime


def main() -> int:
    worker_settings = WorkerSettings()
    if worker_settings.batch_helpers:
        cpu.background_thread()  # before any thread starts: they all inherit it; the tick thread leaves it
    # The tick thread's records are written by a logging thread (a helper, as the others that take the GIL).
    tick_priority = worker_settings.realtime_priority
    logs.configure(
        worker_settings.log_level, behind=True, setup=lambda: cpu.helper_thread(tick_priority, "the log thread")
    )
    sim_settings = SimWorkerSettings()
    zenoh_settings = ZenohSettings()
    # Spool first: files a killed predecessor left behind become interrupted trajectories before any session.
    spool = Spool(sim_settings.spool_dir, keep_done=sim_settings.keep_uploaded)
    recovered = spool.recover()
    store = TrajectoryStore.from_url(sim_settings.store_url or default_store_url(sim_settings.data_dir))
    registry: TrajectoryRegistry
    if worker_settings.api_url:
        registry = HttpRegistry(worker_settings.api_url, worker_settings.service_token)
    else:
        registry = LocalRegistry(sim_settings.registry_path)
    uploader = Uploader(spool, store, registry)
    uploads_stop = threading.Event()

    def upload() -> None:
        # Beside real-time ticks, real-time just below them (it takes the GIL for each upload's bookkeeping): 40
        # operators over Zenoh, four alternating pairs: late ticks 0.10 / 0.08 / 0.16 / 0.10 % (the preparation
        # thread already real-time) -> 0.02 / 0.00 / 0.07 / 0.02 %.
        cpu.helper_thread(worker_settings.realtime_priority, "the upload thread")
        uploader.run(uploads_stop.is_set)

    uploads = threading.Thread(target=upload, name="vrx-upload", daemon=True)
    uploads.start()
    session, zenoh_realtime = open_zenoh(zenoh_settings, worker_settings)
    runtime = WorkerRuntime(
        sim_settings,
        session,
        worker_settings.worker_id,
        capacity=worker_settings.capacity,
        worker_settings=worker_settings,
        spool=spool,
        zenoh_realtime=zenoh_realtime,
    )
    observer = None
    if worker_settings.metrics_port is not None:
        try:  # bound before anything starts: a port taken is a setting to change, not a worker to half start
            observer = ObserveServer(runtime, worker_settings.metrics_host, worker_settings.metrics_port, spool)
        except OSError as exc:
            log.error(
                "cannot serve /metrics on %s:%s (VRX_WORKER_METRICS_HOST, VRX_WORKER_METRICS_PORT): %s; choose "
                "a free port (0: any) or leave VRX_WORKER_METRICS_PORT unset",
                worker_settings.metrics_host,
                worker_settings.metrics_port,
                exc,
            )
            session.close()  # type: ignore[no-untyped-call]
            uploads_stop.set()
            uploads.join()
            return 2
    signals = 0

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        nonlocal signals
        signals += 1
        name = signal.Signals(signum).name
        if signals == 1:
            log.info("draining", extra={"signal": name, "timeout_s": worker_settings.drain_timeout_s})
            runtime.drain()
        else:
            log.info("draining now", extra={"signal": name})
            runtime.drain(0.0)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    awake = bool(worker_settings.realtime_priority) and worker_settings.keep_cores_awake
    if awake and (quota := cpu_quota()) is not None:
        awake = False
        log.warning(
            "not keeping the cores awake between ticks: this cgroup has a CPU quota, which the spinning would use "
            "up (give the container whole cores without a quota, or set VRX_WORKER_KEEP_CORES_AWAKE=false)",
            extra={"quota_cores": round(quota, 3)},
        )
    cores = kept_cores(os.sched_getaffinity(0), worker_settings.keep_awake_headroom_cores) if awake else []
    # Where the worker holds a tick thread on each kept core (VRX_WORKER_REALTIME_TICK_THREADS not 1), each counts
    # its wake-ups for the keeper there, which steps aside when it goes on running without them: the kernel's
    # deadline server is running it (see keepawake.Starvation).
    held = set(cores) <= set(runtime.tick_cores())
    keepers = KeepAwake(cores, step_aside_s=worker_settings.keep_awake_step_aside_s, heartbeats=held)
    runtime.heartbeats = keepers.heartbeats
    keepers.start()
    runtime.start()
    if observer is not None:
        observer.start()
    log.info(
        "listening",
        extra={
            "worker_id": runtime.worker_id,
            "zid": str(session.zid()),
            "listen": zenoh_settings.listen,
            "connect": zenoh_settings.connect,
            "spool": str(sim_settings.spool_dir),
            "recovered": len(recovered.recovered),
            "quarantined": len(recovered.quarantined),
            "metrics": f"http://{worker_settings.metrics_host}:{observer.port}/metrics" if observer else None,
        },
    )
    while not runtime.wait(0.5):
        pass
    keepers.stop()
    session.close()  # type: ignore[no-untyped-call]
    uploads_stop.set()
    uploads.join()
    uploader.drain(time.time() + UPLOAD_DRAIN_S)  # one more try for what the episodes just closed
    if observer is not None:
        observer.stop()
    log.info("exited", extra={"worker_id": runtime.worker_id})
    return 0


if __name__ == "__main__":
    sys.exit(main())
