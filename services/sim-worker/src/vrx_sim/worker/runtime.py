"""WorkerRuntime: many operators' SimSessions in one process, ticked together at 100 Hz, behind Zenoh.

Threads and who owns what:

- the tick thread (one) owns every SimSession: it drains each session's inputs from its Zenoh ring channel,
  parses them (malformed bytes are counted and dropped) and offers them (offer_input), ticks the sessions, renders
  their states, and executes control requests. Nothing else calls into a session that is ticking. Inputs wait in
  Zenoh's own (native) ring buffer rather than in a Python callback, so Zenoh's threads do not take the GIL once
  per input (72 Hz per operator) from the tick thread; the ring keeps the newest INBOX_LIMIT inputs of a session
  whose ticks stall.
- the sending thread makes the Zenoh calls the tick thread would wait on: every state and event put, then the
  undeclaring of a closed session's entities, from one FIFO (so a session's states, its outcome event and its
  undeclaring keep their order), handed over as one list per tick (one GIL hand-over per tick).
- Zenoh's threads run the callbacks of the rare messages: control requests go to the tick thread's command queue
  (queue.SimpleQueue); the load queryable answers from counters directly.
- one preparation thread does what would stall a tick: declaring a session's Zenoh entities, compiling a (robot,
  task) world the process has not compiled yet, creating a SimSession and starting its episode (which writes the
  trajectory header and the model attachments, 3 MB). A session being prepared is marked pending by the tick
  thread, which leaves it alone until the result comes back on the command queue.
- one closing thread does the end of closing an episode's file (its fsync, which can wait most of a second for the
  file system's journal, and the spool commit), so that no open or start waits on the disk.
- beside a real-time tick thread, the sending, preparation and closing threads run real-time one priority below it
  (cpu.helper_thread): they hold the GIL the tick thread waits for.

Per hosted session (keys from vrx_schemas.keys): a subscriber on session_input (OperatorInput), a publisher on
session_state (SessionState every tick of a running episode, and the initial state at start), a queryable on
session_control (ControlRequest -> ControlReply) and a publisher on session_events (EpisodeEvent: started, and
the outcome: succeeded / failed / ended with the reason). Per worker: a liveliness token
keys.worker_liveliness(id), a load queryable keys.worker_load(id) answering WorkerLoad, and the open/close
queryables of protocol.worker_session_key.

drain() (SIGTERM) stops accepting sessions and episodes, lets running episodes finish until the drain deadline,
ends the rest with reason 'worker draining' (their files are closed with that outcome), undeclares everything
and stops the tick thread; wait() returns once that is done.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import gc
import logging
import os
import queue
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import zenoh

from vrx.v1 import episode_pb2, input_pb2, worker_pb2
from vrx_schemas import keys
from vrx_sim.errors import VrxSimError, attempt
from vrx_sim.robots.description import is_packaged, known_robots
from vrx_sim.session import SimSession, TickResult, advance_many, warm_up
from vrx_sim.settings import SimWorkerSettings
from vrx_sim.storage import Spool
from vrx_sim.tasks import TASKS
from vrx_sim.tasks.base import TaskStep
from vrx_sim.worker import budget, cpu, protocol, schedstat
from vrx_sim.worker.keepawake import Heartbeats
from vrx_sim.worker.render import session_state_bytes
from vrx_sim.worker.scheduler import NS_PER_S, DeadlineScheduler, SchedulerStats, TickInfo
from vrx_sim.worker.settings import WorkerSettings
from vrx_sim.world import World, shared_world

log = logging.getLogger("vrx_sim.worker")

INBOX_LIMIT = 256  # inputs waiting for one session's next tick beyond this are dropped (a stalled tick thread)
DRAINING = "worker draining"
STAGES = ("commands", "inputs", "control", "physics", "task", "record", "render", "publish")
MIDWAY_FLUSH_MIN_SESSIONS = 4  # from this many sessions on, the states also go out halfway through a tick


def _stage_ns(sim: SimSession) -> tuple[int, int, int, int]:
    """The session's time so far in the stages it times itself: control, physics, task, record (ns)."""
    tm = sim.timings
    return tm.control_ns, tm.physics_ns, tm.task_ns, tm.record_ns


def check_scene(robot: str, task: str) -> str | None:
    """Why (robot, task) cannot be started, or None. Robots are names of packaged descriptions only: a client
    must not make the worker read a file by path."""
    if task not in TASKS:
        return f"unknown task {task!r}; choose one of {', '.join(TASKS)}"
    if not is_packaged(robot):
        return f"unknown robot {robot!r}; known robots: {', '.join(known_robots())}"
    return None


@dataclass(frozen=True)
class StartParams:
    robot: str
    task: str
    seed: int
    mode: str
    campaign_id: str


@dataclass(eq=False)
class HostedSession:
    """One operator's session on this worker: its SimSession (tick thread) and Zenoh entities."""

    session_id: str
    operator_id: str
    sim: SimSession | None = None
    pending: bool = False  # the preparation thread holds it (start/reset in progress): the tick thread waits
    closed: bool = False
    last_start: StartParams | None = None
    episode_id: str = ""
    last_activity_ns: int = 0  # monotonic; any input or control request
    # counters (the tick thread writes them)
    received: int = 0
    malformed: int = 0
    offered: int = 0
    accepted: int = 0
    states: int = 0
    subscriber: Any = None  # a ring channel of input samples, drained by the tick thread
    state_pub: Any = None
    events_pub: Any = None
    control_q: Any = None

    @property
    def running(self) -> bool:
        return self.sim is not None and not self.pending and self.sim.active

    def counters(self) -> dict[str, int]:
        return {
            "received": self.received,
            "malformed": self.malformed,
            "offered": self.offered,
            "accepted": self.accepted,
            "states": self.states,
        }


# ---- commands for the tick thread -----------------------------------------------------------------------------
@dataclass(frozen=True)
class _Attach:
    hosted: HostedSession


@dataclass(frozen=True)
class _Close:
    hosted: HostedSession
    reason: str
    query: Any = None


@dataclass(frozen=True)
class _Control:
    hosted: HostedSession
    request: episode_pb2.ControlRequest
    query: Any


@dataclass(frozen=True)
class _Prepared:
    hosted: HostedSession
    seq: int
    query: Any
    sim: SimSession | None
    error: str = ""


_Command = _Attach | _Close | _Control | _Prepared


def warm_up_scene(world: World) -> None:
    """What a worker computes when it compiles a scene (on its preparation thread), so that no tick thread waits
    on it: the session's lazy parts (vrx_sim.session.warm_up) and the state encoder's numba kernel, which its
    first call loads (or compiles): 25 ms of the tick thread's first tick with an episode, a few late ticks on
    every worker's start."""
    session, result = warm_up(world)
    session_state_bytes(session, None)
    session_state_bytes(session, result)


def _reply(query: Any, seq: int, ok: bool, error: str = "", episode_id: str = "") -> None:
    if query is None:
        return
    msg = episode_pb2.ControlReply(seq=seq, ok=ok, error=error, episode_id=episode_id)
    try:
        query.reply(query.key_expr, msg.SerializeToString())
        query.drop()
    except Exception:  # the querier is gone or the session closed: nothing to answer
        log.debug("could not reply to a query", exc_info=True)


class WorkerRuntime:
    def __init__(
        self,
        settings: SimWorkerSettings,
        session: zenoh.Session,
        worker_id: str,
        capacity: int | None = None,
        worker_settings: WorkerSettings | None = None,
        clock: Callable[[], int] = time.perf_counter_ns,
        sleep: Callable[[float], None] = time.sleep,
        spool: Spool | None = None,
        zenoh_realtime: bool = False,
    ) -> None:
        keys.worker_liveliness(worker_id)  # validates the id
        self.spool = spool  # sessions write into spool/recording and commit closed files for upload
        self.settings = settings
        self.worker_settings = worker_settings or WorkerSettings(worker_id=worker_id)
        self.zenoh = session
        self.worker_id = worker_id
        self.capacity = capacity or self.worker_settings.capacity or settings.max_sessions
        self.session_cost = budget.SessionTickCost()  # what a session's tick costs here now (see budget)
        self.physics = settings.physics
        self.clock = clock
        self.scheduler = DeadlineScheduler(
            period_s=1.0 / self.physics.tick_hz,
            tolerance_s=self.worker_settings.late_tolerance_ms / 1e3,
            clock=clock,
            sleep=sleep,
            stages=STAGES,
            spin=self.worker_settings.spin_wait,
            phase=self.worker_settings.tick_phase,
            usage=schedstat.reader(),
        )
        self.sessions: dict[str, HostedSession] = {}  # registry, under _lock (reserved on open, removed on close)
        self._lock = threading.Lock()
        self._ticking: list[HostedSession] = []  # tick thread only
        self._commands: queue.SimpleQueue[_Command] = queue.SimpleQueue()
        self._prep = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vrx-prep", initializer=self._prep_policy)
        # The ends of closing episode files (their fsync, the spool commit), apart from the preparation thread: an
        # fsync waits for the file system's journal, which another file's writes can hold for most of a second (40
        # operators through the gateway: 21 fsyncs of 0.3-0.8 s in four runs), and opens and starts queued behind.
        priority = self.worker_settings.realtime_priority
        closing_policy = functools.partial(cpu.helper_thread, priority, "the closing thread")
        self._closer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vrx-close", initializer=closing_policy)
        # Zenoh calls for the sending thread (puts, undeclares), one list per tick in the order the tick thread made
        # them; None stops it. _batch collects the current tick's (tick thread only).
        self._outgoing: queue.SimpleQueue[list[Callable[[], object]] | None] = queue.SimpleQueue()
        self._batch: list[Callable[[], object]] = []
        self._sender: threading.Thread | None = None
        self.realtime = False  # the tick thread runs real-time (then it puts its states itself: see _send)
        self.zenoh_realtime = zenoh_realtime  # the session's Zenoh threads run real-time (worker.__main__.open_zenoh)
        self._scenes: set[str] = set()
        self._draining = False
        self._drain_deadline_ns: int | None = None
        self._stopped = threading.Event()
        self._stats_every = max(1, round(self.worker_settings.stats_interval_s * self.physics.tick_hz))
        self._thread: threading.Thread | None = None
        self._tick_lock = threading.Lock()  # real-time tick threads: the one that runs a tick holds it
        # Where the tick thread held on each core counts its wake-ups for that core's keeper (None: no keepers
        # watch them; see keepawake.Starvation). Set before start.
        self.heartbeats: Heartbeats | None = None
        self._token: Any = None
        self._worker_entities: list[Any] = []
        self.inputs_received = 0  # every session, since start (tick thread)
        self.malformed_inputs = 0
        self.episodes_started = 0
        self.episodes_ended = 0

    # ---- lifecycle ----------------------------------------------------------------------------------------
    def start(self) -> None:
        """Declare the worker's Zenoh entities and start the tick thread."""
        if self._thread is not None:
            raise RuntimeError("the worker runtime is started already")
        z = self.zenoh
        wid = self.worker_id
        self._worker_entities = [
            z.declare_queryable(keys.worker_load(wid), self._on_load),
            z.declare_queryable(protocol.worker_session_key(wid, "open"), self._on_open),
            z.declare_queryable(protocol.worker_session_key(wid, "close"), self._on_close),
        ]
        # Its threads start here, with the starting thread's policy (a worker process's: SCHED_BATCH), not with
        # that of whichever thread first gives the preparation thread work (the tick thread, a Zenoh thread).
        self._prep.submit(lambda: None)
        for scene in self.worker_settings.preload:
            robot, task = scene.split("/")
            self._prep.submit(self._preload, robot, task)
        self.scheduler.start()
        self._sender = threading.Thread(target=self._send_loop, name=f"vrx-send-{wid}", daemon=True)
        self._sender.start()
        self._thread = threading.Thread(target=self._run, name=f"vrx-tick-{wid}", daemon=True)
        self._thread.start()
        self._token = z.liveliness().declare_token(keys.worker_liveliness(wid))
        log.info("worker started", extra={"worker_id": wid, "capacity": self.capacity})

    def drain(self, timeout_s: float | None = None) -> None:
        """Stop accepting sessions and episodes; end running episodes after timeout_s (default: the settings'
        drain timeout). Safe to call from a signal handler: it only sets flags. A second call can shorten it."""
        timeout = self.worker_settings.drain_timeout_s if timeout_s is None else timeout_s
        deadline = self.clock() + round(timeout * NS_PER_S)
        if self._drain_deadline_ns is None or deadline < self._drain_deadline_ns:
            self._drain_deadline_ns = deadline
        self._draining = True

    @property
    def draining(self) -> bool:
        return self._draining

    @property
    def alive(self) -> bool:
        """Whether the tick loop runs: started, and neither stopped nor failed."""
        return self._thread is not None and self._thread.is_alive() and not self._stopped.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the runtime has drained and stopped (True) or timeout passes (False)."""
        return self._stopped.wait(timeout)

    def close(self, timeout_s: float = 0.0) -> None:
        """Drain (ending episodes after timeout_s) and wait for the runtime to stop."""
        if self._thread is None:
            return
        self.drain(timeout_s)
        self._stopped.wait()
        self._thread.join()

    def __enter__(self) -> WorkerRuntime:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # ---- observation ----------------------------------------------------------------------------------------
    def stats(self) -> SchedulerStats:
        return self.scheduler.stats()

    def room(self, hosted: int) -> tuple[int, float | None]:
        """(the sessions it accepts at most now, the measured wall time of a session's tick in ns or None): its
        capacity, or fewer where its tick budget holds fewer (see budget)."""
        cost = self.session_cost.median_ns()
        period = self.scheduler.period_ns
        return budget.budget_capacity(self.capacity, hosted, cost, period, self.worker_settings.tick_budget_pct), cost

    def load(self) -> worker_pb2.WorkerLoad:
        st = self.scheduler.stats()
        with self._lock:
            n = len(self.sessions)
            scenes = sorted(self._scenes)
        capacity, cost = self.room(n)
        return worker_pb2.WorkerLoad(
            worker_id=self.worker_id,
            sessions=n,
            capacity=capacity,
            session_tick_us=cost / 1e3 if cost is not None else None,
            scenes=scenes,
            tick_rate_hz=st.tick_rate_hz,
            late_ticks_pct=st.late_pct,
            draining=self._draining,
            tick_busy_pct=st.busy_pct,
            working_ticks=st.working_ticks,
            late_ticks=st.late_ticks,
            late_ticks_host=st.late_host_ticks,
            late_ticks_behind=st.late_behind_ticks,
            tick_oncpu_pct=st.oncpu_pct,
            realtime=self.realtime,
            tick_phase=self.worker_settings.tick_phase,
            zenoh_realtime=self.zenoh_realtime,
            realtime_cap_pct=cpu.realtime_cap_pct(),  # read each time: an operator may lift it meanwhile
        )

    # ---- Zenoh callbacks (Zenoh threads) --------------------------------------------------------------------
    def _on_load(self, query: zenoh.Query) -> None:
        # On its own key, not the query's: a wildcard query (every worker's load) gets one distinct reply each.
        query.reply(keys.worker_load(self.worker_id), self.load().SerializeToString())

    def _on_open(self, query: zenoh.Query) -> None:
        params = query.parameters
        sid = params.get(protocol.SESSION_ID) or ""
        operator = params.get(protocol.OPERATOR_ID) or "anonymous"
        try:
            keys.session_input(sid)
        except ValueError as exc:
            _reply(query, 0, False, f"open: {exc}")
            return
        with self._lock:
            if sid in self.sessions:
                _reply(query, 0, True)  # idempotent: a retry after a lost reply
                return
            if self._draining:
                _reply(query, 0, False, f"{DRAINING}: no new sessions")
                return
            hosted_now = len(self.sessions)
            room, cost = self.room(hosted_now)  # the configured capacity, or fewer by the tick budget
            if hosted_now >= room:
                if cost is not None and room < self.capacity:  # the tick budget, not the capacity, is the bound
                    budget_pct = self.worker_settings.tick_budget_pct
                    reason = budget.refusal(hosted_now, cost, self.scheduler.period_ns, budget_pct)
                else:
                    reason = f"worker full: {hosted_now} of {self.capacity} sessions hosted"
                _reply(query, 0, False, reason)
                return
            hosted = HostedSession(sid, operator, last_activity_ns=self.clock())
            self.sessions[sid] = hosted
        try:
            self._prep.submit(self._declare, hosted, query)
        except RuntimeError:  # the runtime is stopping: its preparation thread is shut down
            with self._lock:
                self.sessions.pop(sid, None)
            _reply(query, 0, False, f"{DRAINING}: no new sessions")

    def _on_close(self, query: zenoh.Query) -> None:
        sid = query.parameters.get(protocol.SESSION_ID) or ""
        with self._lock:
            hosted = self.sessions.get(sid)
        if hosted is None or self._stopped.is_set():
            _reply(query, 0, False, f"close: session {sid!r} is not hosted by worker {self.worker_id}")
            return
        self._commands.put(_Close(hosted, "session closed", query))

    def _on_control(self, hosted: HostedSession, query: zenoh.Query) -> None:
        hosted.last_activity_ns = self.clock()
        payload = query.payload
        try:
            req = episode_pb2.ControlRequest.FromString(payload.to_bytes() if payload is not None else b"")
        except Exception as exc:
            _reply(query, 0, False, f"malformed control request: {exc}")
            return
        if req.WhichOneof("request") is None:
            _reply(query, req.seq, False, "empty control request: set start, reset or end")
            return
        self._commands.put(_Control(hosted, req, query))

    # ---- preparation thread ----------------------------------------------------------------------------------
    def _preload(self, robot: str, task: str) -> None:
        error = check_scene(robot, task)
        if error is not None:
            log.error("preload skipped", extra={"scene": f"{robot}/{task}", "error": error})
            return
        self._world(robot, task)

    def _prep_policy(self) -> None:
        """The preparation thread holds the GIL for a few ms of each episode start: beside a real-time tick thread
        it runs real-time just below it (cpu.helper_thread). 40 operators over Zenoh, four alternating pairs:
        late ticks 0.96 / 0.22 / 0.15 / 0.21 % -> 0.21 / 0.07 / 0.10 / 0.10 %, most of them gone from the moments
        many episodes start at once. Compiling a scene (seconds of CPU) goes back to SCHED_BATCH (see _world)."""
        cpu.helper_thread(self.worker_settings.realtime_priority, "the preparation thread")

    def _world(self, robot: str, task: str) -> World:
        t0 = time.perf_counter()
        scene = f"{robot}/{task}"
        with self._lock:
            new = scene not in self._scenes
        if not new:
            return shared_world(robot, task, self.physics)
        with cpu.batch_while():  # the scene's load reply lists it once its first episode has nothing to compile
            world = shared_world(robot, task, self.physics)
            warm_up_scene(world)
            with self._lock:
                self._scenes.add(scene)
            # Everything loaded so far (modules, the compiled world) lives as long as the process: into the
            # collector's permanent generation, so that a full collection no longer scans it (it stopped every
            # thread, the tick thread too, for ~70 ms). Sessions are not frozen: a frozen cycle is never freed.
            gc.freeze()
            log.info("scene compiled", extra={"scene": scene, "seconds": round(time.perf_counter() - t0, 3)})
        return world

    def _declare(self, hosted: HostedSession, query: zenoh.Query) -> None:
        z, sid = self.zenoh, hosted.session_id
        try:
            with self._as_zenoh():
                hosted.state_pub = z.declare_publisher(keys.session_state(sid))
                hosted.events_pub = z.declare_publisher(keys.session_events(sid))
                inputs_key = keys.session_input(sid)
                hosted.subscriber = z.declare_subscriber(inputs_key, zenoh.handlers.RingChannel(INBOX_LIMIT))
                hosted.control_q = z.declare_queryable(keys.session_control(sid), lambda q: self._on_control(hosted, q))
        except Exception as exc:
            log.exception("could not declare the session's entities", extra={"session_id": sid})
            self._undeclare(hosted)
            with self._lock:
                self.sessions.pop(sid, None)
            _reply(query, 0, False, f"open: {exc}")
            return
        self._commands.put(_Attach(hosted))
        log.info("session opened", extra={"session_id": sid, "operator_id": hosted.operator_id})
        _reply(query, 0, True)

    def _as_zenoh(self) -> contextlib.AbstractContextManager[None]:
        """Around the calls that declare and undeclare Zenoh entities: the threads Zenoh starts for them (one per
        session, a runtime's workers) take the calling thread's policy, and a real-time helper is not one of
        Zenoh's threads: unless those run real-time (zenoh_realtime), the calls are made under SCHED_BATCH."""
        return contextlib.nullcontext() if self.zenoh_realtime else cpu.batch_while()

    def _undeclare(self, hosted: HostedSession) -> None:
        with self._as_zenoh():
            for name in ("control_q", "subscriber", "state_pub", "events_pub"):
                entity = getattr(hosted, name)
                if entity is not None:
                    try:
                        entity.undeclare()
                    except Exception:
                        log.debug("undeclare failed", exc_info=True)
                    setattr(hosted, name, None)

    def _prepare(self, hosted: HostedSession, params: StartParams, seq: int, query: Any) -> None:
        """Compile or reuse the world, make or reuse the SimSession, start the episode (tick thread waits)."""
        try:
            world = self._world(params.robot, params.task)
            sim = hosted.sim
            if sim is None or sim.world is not world or sim.mode != params.mode:
                sim = SimSession(
                    world,
                    mode=params.mode,
                    operator_id=hosted.operator_id,
                    out_dir=self.spool.recording_dir if self.spool else self.settings.trajectory_dir,
                    campaign_id=params.campaign_id,
                    flush_interval_ticks=self.settings.flush_interval_ticks,
                    on_closed=self.spool.commit if self.spool else None,
                    finisher=self._finish_file,
                )
            sim.campaign_id = params.campaign_id
            sim.start_episode(params.seed)
        except (VrxSimError, OSError, ValueError) as exc:
            self._commands.put(_Prepared(hosted, seq, query, None, f"start: {exc}"))
            return
        except Exception as exc:  # a bug: refuse this start, keep the worker
            log.exception("start failed", extra={"session_id": hosted.session_id})
            self._commands.put(_Prepared(hosted, seq, query, None, f"start: internal error: {exc}"))
            return
        self._commands.put(_Prepared(hosted, seq, query, sim))

    def _finish_file(self, finish: Callable[[], None]) -> None:
        """Runs the end of an episode file's closing (fsync, spool commit) on the closing thread, in the order the
        episodes ended; inline once that thread is shut down (the runtime is stopping)."""

        def logged() -> None:
            try:
                finish()
            except Exception:
                log.exception("closing a trajectory file failed")

        try:
            self._closer.submit(logged)
        except RuntimeError:
            logged()

    # ---- sending thread --------------------------------------------------------------------------------------
    def _send(self, publisher: Any, payload: bytes) -> None:
        """Queues a state or event for the sending thread. An express put from the tick thread took 40-75 us at
        the median and up to milliseconds under load; a batched (non-express) put takes ~4 us alone, but putting
        the states on the tick thread at 20 operators cut p99 latency to 14-16 ms while late ticks went from 5 %
        to 16-29 %, so they stay here. One FIFO keeps every session's states, events and finally the undeclaring
        of its entities in the order the tick thread made them; the calls go over as one list twice per tick
        (see _flush_sends), so the two threads rarely trade the GIL.

        A real-time tick thread puts them itself: the Zenoh threads a put wakes cannot preempt it, and no sending
        thread then holds the GIL when the tick thread wakes for its deadline (a batch thread holding it while
        the fair scheduler has it waiting made real-time ticks late; 40 operators: late ticks 11 -> 6.6 %, p99
        49 -> 33 ms). The undeclaring still goes through the FIFO, after the puts already made."""
        if publisher is None:
            return
        if self.realtime:
            try:
                publisher.put(payload)
            except Exception:  # as in the sending thread: a publisher that is gone, nobody listens any more
                log.debug("a put of the tick thread failed", exc_info=True)
        else:
            self._batch.append(functools.partial(publisher.put, payload))

    def _flush_sends(self) -> None:
        """Hands the tick's queued calls over: midway through the sessions and at the end of the tick. Handing
        them over much more often (every 1 ms) made both threads trade the GIL often enough to slow every stage
        of the tick by ~30 % (14 operators: 21 % late ticks instead of 5 %)."""
        if self._batch:
            self._outgoing.put(self._batch)
            self._batch = []

    def _send_loop(self) -> None:
        cpu.helper_thread(self.worker_settings.realtime_priority, "the sending thread")
        outgoing = self._outgoing
        while (batch := outgoing.get()) is not None:
            for call in batch:
                try:
                    call()
                except Exception:  # e.g. a put on a publisher that is gone: nobody listens any more
                    log.debug("a Zenoh call of the sending thread failed", exc_info=True)

    # ---- tick thread ---------------------------------------------------------------------------------------
    def _run(self) -> None:
        cpu.name_thread()  # vrx-tick-<worker>: the kernel's name, which its scheduler trace shows
        ws = self.worker_settings
        switch_s = sys.getswitchinterval()
        if ws.realtime_priority and cpu.realtime_thread(ws.realtime_priority):
            self.realtime = True
            self.scheduler.spin = False  # yielding, a real-time thread would leave its core to nobody else
            # Woken for its deadline while a helper thread holds the GIL, the tick waits until the holder is asked
            # to hand it over: after the switch interval. 40 operators, six alternating pairs: late ticks
            # 0.5-4.0 % (mean 1.8) at 0.5 ms against 1.6-4.5 % (mean 2.9) at Python's 5 ms.
            sys.setswitchinterval(ws.realtime_gil_switch_ms / 1e3)
            log.info("tick thread runs real-time", extra={"priority": ws.realtime_priority})
            if cpu.realtime_cap_pct() is None:  # a real-time thread runs on Linux: its cap is lifted
                log.warning(
                    "the kernel's cap on real-time threads is lifted: ticks were later with it lifted than under "
                    "the default (docs/architecture.md); set kernel.sched_rt_runtime_us back to 950000 "
                    "(infra/sysctl.d/90-vrobotix-worker.conf)",
                    extra={"setting": "kernel.sched_rt_runtime_us"},
                )
        elif ws.batch_helpers:
            cpu.deadline_thread()
        cores = self.tick_cores() if self.realtime else []
        others = [
            threading.Thread(target=self._run_on, args=(core,), name=f"vrx-tick{k + 1}-{self.worker_id}", daemon=True)
            for k, core in enumerate(cores[1:])
        ]
        try:
            if cores:
                for thread in others:
                    thread.start()
                self._run_on(cores[0])
            else:
                self.scheduler.run(self._tick, self._drained, self._working)
        except Exception:
            log.exception("tick loop failed: ending every episode")
        finally:
            for thread in others:
                if thread.is_alive():
                    thread.join()
            self._finish()
            sys.setswitchinterval(switch_s)

    def tick_cores(self) -> list[int]:
        """The cores the real-time tick threads sleep on, one thread each (see realtime_tick_threads); [] for the
        tick thread alone, unpinned."""
        affinity = getattr(os, "sched_getaffinity", None)
        cores = sorted(affinity(0)) if affinity is not None and hasattr(os, "sched_setaffinity") else []
        wanted = self.worker_settings.realtime_tick_threads or len(cores)
        return cores[:wanted] if wanted > 1 and len(cores) > 1 else []

    def _run_on(self, core: int) -> None:
        """One of the real-time tick threads: held on `core` (its sleeps wake by that core's timer), it runs the
        ticks it is the first awake for (DeadlineScheduler.run_shared). When one stops (the drain, a failure),
        they all do."""
        primary = threading.current_thread() is self._thread
        if not primary:
            cpu.name_thread()
            if not cpu.realtime_thread(self.worker_settings.realtime_priority):
                return  # refused for this one (logged): the others run the ticks
        try:
            os.sched_setaffinity(0, {core})
            hb = self.heartbeats
            beat = functools.partial(hb.beat, core) if hb is not None and core < len(hb) else None
            self.scheduler.run_shared(self._tick, self._drained, self._working, self._tick_lock, beat)
        except Exception:
            if primary:
                raise
            log.exception("tick loop failed: ending every episode")
        finally:
            self.scheduler.stop_shared()

    def _working(self) -> bool:
        """Whether the next tick simulates anything (an episode is running): only those ticks can be late."""
        return any(h.running for h in self._ticking)

    def _tick(self, info: TickInfo) -> None:
        clock, sched = time.perf_counter_ns, self.scheduler
        t0 = clock()
        self._process_commands()
        sched.add_stage("commands", clock() - t0)
        ticking = self._ticking
        group = self.worker_settings.tick_group
        simulated = 0
        if group and len(ticking) > group:
            for start in range(0, len(ticking), group):
                simulated += self._tick_group(ticking[start : start + group], flush_midway=False)
                self._flush_sends()
        else:
            simulated = self._tick_group(ticking, flush_midway=True)
        if info.index % self.physics.tick_hz == 0:
            self._reap_idle()
        self._flush_sends()
        self.session_cost.add(clock() - t0, simulated)
        if info.index % self._stats_every == 0 and info.index and self._ticking:
            log.info("tick stats", extra={"sessions": len(self._ticking), **self.scheduler.stats().to_json()})
        if self.scheduler.long_ticks:  # those before this one: what made a tick long is then in the logs
            long, self.scheduler.long_ticks = self.scheduler.long_ticks, []
            log.warning("long ticks", extra={"ticks": [dataclasses.asdict(t) for t in long]})

    def _tick_group(self, group: list[HostedSession], flush_midway: bool) -> int:
        """Inputs, `advance_many` and each session's end of tick (recording, state) for a group of sessions;
        returns how many it simulated (those with an episode running)."""
        clock, sched = time.perf_counter_ns, self.scheduler
        # The states of the first half go out while the second half ticks: a state no longer waits for the whole
        # round (20 operators: p50 input-to-state 9.2-9.6 -> 8.5 ms, p99 26-28 -> 21-23 ms, late ticks as before).
        t1 = clock()
        running = [(h, sim) for h in group if (sim := self._take_inputs(h)) is not None]
        if group:
            sched.add_stage("inputs", clock() - t1, len(group))
        sims = [sim for _, sim in running]
        seen = [_stage_ns(sim) for sim in sims]
        stepped = advance_many(sims)
        midway = (len(running) - 1) // 2 if flush_midway and len(running) >= MIDWAY_FLUSH_MIN_SESSIONS else -1
        for k, ((hosted, sim), before, step) in enumerate(zip(running, seen, stepped, strict=True)):
            self._tick_session(hosted, sim, before, step)
            if k == midway:
                self._flush_sends()
        return len(running)

    def _inputs(self, hosted: HostedSession) -> list[tuple[input_pb2.OperatorInput, bytes]]:
        """The inputs that arrived since the last tick, parsed, with their bytes (the recorder keeps those);
        malformed ones are counted and dropped."""
        subscriber = hosted.subscriber
        if subscriber is None:
            return []
        out: list[tuple[input_pb2.OperatorInput, bytes]] = []
        before = hosted.received
        while (sample := subscriber.try_recv()) is not None:
            hosted.received += 1
            try:
                wire = sample.payload.to_bytes()
                out.append((input_pb2.OperatorInput.FromString(wire), wire))
            except Exception as exc:  # DecodeError and anything a garbled buffer raises: count, drop, carry on
                hosted.malformed += 1
                self.malformed_inputs += 1
                if hosted.malformed == 1:
                    log.warning(
                        "malformed operator input dropped (further ones are only counted)",
                        extra={"session_id": hosted.session_id, "error": str(exc), "bytes": len(sample.payload)},
                    )
        if hosted.received > before:
            hosted.last_activity_ns = self.clock()
            self.inputs_received += hosted.received - before
        return out

    def _take_inputs(self, hosted: HostedSession) -> SimSession | None:
        """Drain the session's inputs into its gate; its simulation if it has an episode to tick."""
        sim = hosted.sim
        inputs = self._inputs(hosted)
        if sim is None or hosted.pending or not sim.active:
            return None  # between episodes: the headset streams on, nothing to apply them to
        accepted = 0
        for msg, wire in inputs:
            accepted += sim.offer_input(msg, wire)
        hosted.offered += len(inputs)
        hosted.accepted += accepted
        return sim

    def _tick_session(
        self,
        hosted: HostedSession,
        sim: SimSession,
        before: tuple[int, int, int, int],
        step: TaskStep | TickResult | Exception,
    ) -> None:
        """The last part of the session's tick (`advance_many` did the rest): recording, its state rendered
        and queued, the stage times since `before` (`_stage_ns`) counted."""
        clock, sched = time.perf_counter_ns, self.scheduler
        result = attempt(sim.record_tick, step) if isinstance(step, TaskStep) else step
        if isinstance(result, Exception):  # a bug in one session must not take the others down
            log.error(
                "tick failed: episode ended",
                extra={"session_id": hosted.session_id},
                exc_info=(type(result), result, result.__traceback__),
            )
            if sim.active:
                sim.end_episode("failed", f"internal error: {result}")
            self._publish_outcome(hosted)
            return
        t2 = clock()
        state = session_state_bytes(sim, result)
        t3 = clock()
        self._send(hosted.state_pub, state)
        hosted.states += 1
        t4 = clock()
        now = _stage_ns(sim)
        for name, was, spent in zip(("control", "physics", "task", "record"), before, now, strict=True):
            sched.add_stage(name, spent - was)
        sched.add_stage("render", t3 - t2)
        sched.add_stage("publish", t4 - t3)
        if result.done:
            self._publish_outcome(hosted)

    def _process_commands(self) -> None:
        commands = self._commands
        while not commands.empty():
            cmd = commands.get_nowait()
            try:
                self._execute(cmd)
            except Exception:
                log.exception("command failed", extra={"command": type(cmd).__name__})

    def _execute(self, cmd: _Command) -> None:
        if isinstance(cmd, _Attach):
            if not cmd.hosted.closed:
                self._ticking.append(cmd.hosted)
        elif isinstance(cmd, _Close):
            self._close_session(cmd.hosted, cmd.reason, cmd.query)
        elif isinstance(cmd, _Prepared):
            self._on_prepared(cmd)
        else:
            self._control(cmd.hosted, cmd.request, cmd.query)

    def _control(self, hosted: HostedSession, req: episode_pb2.ControlRequest, query: Any) -> None:
        kind, seq = req.WhichOneof("request"), req.seq
        if hosted.closed:
            _reply(query, seq, False, "session closed")
            return
        if hosted.pending:
            _reply(query, seq, False, "a start is in progress: wait for its reply")
            return
        if kind == "end":
            if not hosted.running:
                _reply(query, seq, False, "no episode is running")
                return
            assert hosted.sim is not None
            hosted.sim.end_episode("ended", req.end or "ended by operator")
            self._publish_outcome(hosted)
            _reply(query, seq, True, episode_id=hosted.episode_id)
            return
        if self._draining:
            _reply(query, seq, False, f"{DRAINING}: no new episodes")
            return
        if kind == "start":
            s = req.start
            robot = s.robot or self.settings.robot
            error = check_scene(robot, s.task)
            mode = protocol.MODE_NAMES.get(int(s.mode))
            if error is None and mode is None:
                error = f"unknown control mode {int(s.mode)}"
            if error is None and hosted.running:
                error = "an episode is running: end it before starting another"
            if error is not None:
                _reply(query, seq, False, error)
                return
            assert mode is not None
            params = StartParams(robot, s.task, int(s.seed), mode, s.campaign_id)
        else:  # reset: the same scene and seed again, ending the running episode first
            if hosted.last_start is None:
                _reply(query, seq, False, "nothing to reset: no episode was started in this session")
                return
            if hosted.running:
                assert hosted.sim is not None
                hosted.sim.end_episode("ended", "reset by operator")
                self._publish_outcome(hosted)
            params = hosted.last_start
        hosted.pending = True
        hosted.last_start = params
        self._prep.submit(self._prepare, hosted, params, seq, query)

    def _on_prepared(self, cmd: _Prepared) -> None:
        hosted, sim = cmd.hosted, cmd.sim
        hosted.pending = False
        if sim is None:
            _reply(cmd.query, cmd.seq, False, cmd.error)
            return
        hosted.sim = sim
        header = sim.header
        assert header is not None
        if hosted.closed or self._draining:
            sim.end_episode("ended", "session closed" if hosted.closed else DRAINING)
            _reply(cmd.query, cmd.seq, False, "session closed" if hosted.closed else f"{DRAINING}: no new episodes")
            return
        hosted.episode_id = header.episode_id
        self._inputs(hosted)  # inputs sent before the start belong to no episode
        self.episodes_started += 1
        self._publish_event(hosted, episode_pb2.EVENT_KIND_STARTED, f"task={header.task} seed={header.seed}")
        self._send(hosted.state_pub, session_state_bytes(sim, None))  # tick 0: before any input
        _reply(cmd.query, cmd.seq, True, episode_id=header.episode_id)
        log.info(
            "episode started",
            extra={
                "session_id": hosted.session_id,
                "episode_id": header.episode_id,
                "task": header.task,
                "robot": header.robot,
                "seed": header.seed,
                "mode": header.control_mode,
            },
        )

    def _publish_event(self, hosted: HostedSession, kind: int, detail: str) -> None:
        sim = hosted.sim
        tick, t = (sim.tick_count, sim.episode_time) if sim is not None else (0, 0.0)
        ev = episode_pb2.EpisodeEvent(tick=tick, time=t, kind=kind, detail=detail)  # type: ignore[arg-type]
        if hosted.events_pub is not None:
            self._send(hosted.events_pub, ev.SerializeToString())

    def _publish_outcome(self, hosted: HostedSession) -> None:
        sim = hosted.sim
        assert sim is not None
        out = sim.outcome
        if out is None:
            return
        kind = {"succeeded": episode_pb2.EVENT_KIND_SUCCEEDED, "failed": episode_pb2.EVENT_KIND_FAILED}.get(
            out.status, episode_pb2.EVENT_KIND_ENDED
        )
        self.episodes_ended += 1
        self._publish_event(hosted, kind, out.reason)
        log.info(
            "episode ended",
            extra={
                "session_id": hosted.session_id,
                "episode_id": hosted.episode_id,
                "status": out.status,
                "reason": out.reason,
                "ticks": out.ticks,
                "path": str(sim.path) if sim.path is not None else None,
                **hosted.counters(),
            },
        )

    def _close_session(self, hosted: HostedSession, reason: str, query: Any = None) -> None:
        if hosted.closed:
            _reply(query, 0, True, episode_id=hosted.episode_id)
            return
        hosted.closed = True
        if hosted.running:
            assert hosted.sim is not None
            hosted.sim.end_episode("ended", reason)
            self._publish_outcome(hosted)
        if hosted in self._ticking:
            self._ticking.remove(hosted)
        with self._lock:
            self.sessions.pop(hosted.session_id, None)
        self._batch.append(functools.partial(self._undeclare, hosted))  # after its last event went out
        _reply(query, 0, True, episode_id=hosted.episode_id)
        log.info("session closed", extra={"session_id": hosted.session_id, "reason": reason, **hosted.counters()})

    def _reap_idle(self) -> None:
        now = self.clock()
        limit = round(self.worker_settings.idle_timeout_s * NS_PER_S)
        for hosted in list(self._ticking):
            if not hosted.pending and now - hosted.last_activity_ns > limit:
                self._close_session(hosted, f"operator idle for {self.worker_settings.idle_timeout_s:.0f} s")

    def _drained(self) -> bool:
        """The loop's stop condition: draining, and every episode over or the drain deadline passed."""
        if not self._draining:
            return False
        deadline = self._drain_deadline_ns
        if deadline is not None and self.clock() >= deadline:
            return True
        return not any(h.running or h.pending for h in self._ticking)

    def _finish(self) -> None:
        """End every episode with 'worker draining', close every session, undeclare, stop."""
        self._draining = True
        try:
            self._process_commands()
            for hosted in list(self._ticking):
                self._close_session(hosted, DRAINING)
            self._prep.shutdown(wait=True)  # preparations in flight finish; their results are refused below
            while not self._commands.empty():
                cmd = self._commands.get_nowait()
                if isinstance(cmd, _Prepared) and cmd.sim is not None and cmd.sim.active:
                    cmd.sim.end_episode("ended", DRAINING)
                if isinstance(cmd, _Control):
                    _reply(cmd.query, cmd.request.seq, False, f"{DRAINING}: no new episodes")
                elif isinstance(cmd, _Prepared):
                    _reply(cmd.query, cmd.seq, False, f"{DRAINING}: no new episodes")
                elif isinstance(cmd, _Attach | _Close):
                    cmd.hosted.closed = True
                    self._undeclare(cmd.hosted)
                    _reply(cmd.query if isinstance(cmd, _Close) else None, 0, True)
            self._closer.shutdown(wait=True)  # every file ended above is committed to the spool, for the uploader
            with self._lock:
                leftover = list(self.sessions.values())
                self.sessions.clear()
            for hosted in leftover:
                self._undeclare(hosted)
            for entity in self._worker_entities:
                try:
                    entity.undeclare()
                except Exception:
                    log.debug("undeclare failed", exc_info=True)
            self._worker_entities = []
            if self._token is not None:
                self._token.undeclare()
                self._token = None
            st = self.scheduler.stats()
            log.info("worker stopped", extra={"worker_id": self.worker_id, **st.to_json()})
        finally:
            self._flush_sends()
            self._outgoing.put(None)
            if self._sender is not None:
                self._sender.join(5.0)
            self._stopped.set()
