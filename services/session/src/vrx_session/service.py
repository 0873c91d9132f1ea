"""SessionService: operators' sessions on sim-workers, independent of the transport that carries them.

For each session bound to a client (a Sink: the gateway's connection, anything with push/rebind) the service
holds the Zenoh entities that bridge it: subscribers on the session's state and events (forwarded to the sink as
ServerMessage bytes, unparsed) and a publisher of its inputs. Requests are assigned to the least-loaded live
worker (assign.rank_workers, counting the sessions other requests are opening meanwhile: assign.Reservations;
only the choice is serialized, each request then opens on its worker without waiting for the others); when a
worker's liveliness token goes, every session bound on it is told (Notice WORKER_LOST) and moved to a fresh
session on another worker (SessionAssigned, reason 'worker lost').

A client that reconnects presents its resume token (resume.py): the session goes on when its worker still
hosts it (the worker's control queryable answers), else a fresh session is opened for the same request. The
token is self-contained, so this works after a restart of the service too.

Blocking calls (Zenoh queries) run on the caller's thread: the gateway calls them off its event loop.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Protocol

import zenoh

from vrx.v1 import episode_pb2, gateway_pb2
from vrx_schemas import keys
from vrx_session import envelope
from vrx_session.assign import NoWorker, Reservations, WorkerDirectory, rank_workers
from vrx_session.auth import Operator, TokenRefused, TokenVerifier
from vrx_session.metrics import Metrics
from vrx_session.reporting import ApiReporter
from vrx_session.resume import ResumeClaims, ResumeRefused, ResumeSigner
from vrx_session.settings import SessionSettings
from vrx_sim.worker import protocol
from vrx_sim.worker.runtime import check_scene

log = logging.getLogger("vrx_session")


class SessionRefused(Exception):
    """A session request that cannot be served; the message says why and what to do."""


class Sink(Protocol):
    """Where a bound session's messages go (the gateway connection). Both are called from any thread."""

    def push(self, data: bytes, droppable: bool = False) -> None: ...

    def rebind(self, binding: Binding | None) -> None: ...


@dataclass(frozen=True)
class Request:
    robot: str
    task: str
    mode: int
    campaign_id: str

    def check(self) -> None:
        error = check_scene(self.robot, self.task)
        if error is None and self.mode not in protocol.MODE_NAMES:
            error = f"unknown control mode {self.mode}"
        if error is not None:
            raise SessionRefused(error)


@dataclass(eq=False)
class Binding:
    session_id: str
    worker_id: str
    operator: Operator
    request: Request
    sink: Sink
    resume_token: str = ""
    entities: list[Any] = field(default_factory=list)
    input_pub: Any = None
    active: bool = True
    # Held while the input publisher is used or undeclared: the gateway's event loop puts while a Zenoh thread
    # may detach the session (its worker lost). Unguarded, the undeclare raised "Already borrowed" (the publisher
    # stayed declared) or the put raised "Already mutably borrowed" (the operator's connection failed).
    _input_lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def put_input(self, payload: bytes) -> bool:
        """Publishes an operator input on the session's input key; False once the session is no longer bridged
        (its publisher undeclared, e.g. its worker was lost just now on another thread)."""
        with self._input_lock:
            pub = self.input_pub
            if pub is None:
                return False
            try:
                pub.put(payload)
            except zenoh.ZError:
                return False
            return True

    def close_input(self) -> None:
        """Undeclares the input publisher once no put is using it; put_input is False from then on."""
        with self._input_lock:
            pub, self.input_pub = self.input_pub, None
        if pub is not None:
            pub.undeclare()

    def assigned(self, resumed: bool, reason: str) -> gateway_pb2.SessionAssigned:
        r = self.request
        return gateway_pb2.SessionAssigned(
            session_id=self.session_id,
            worker_id=self.worker_id,
            resume_token=self.resume_token,
            resumed=resumed,
            robot=r.robot,
            task=r.task,
            mode=r.mode,  # type: ignore[arg-type]
            campaign_id=r.campaign_id,
            reason=reason,
        )


class SessionService:
    def __init__(
        self,
        settings: SessionSettings,
        session: zenoh.Session,
        verifier: TokenVerifier,
        signer: ResumeSigner,
        metrics: Metrics | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.settings = settings
        self.zenoh = session
        self.verifier = verifier
        self.signer = signer
        self.metrics = metrics or Metrics()
        self.clock = clock
        self.directory = WorkerDirectory(session, timeout_s=settings.open_timeout_s)
        self.directory.on_lost.append(self._worker_lost)
        self.directory.on_joined.append(lambda _wid: self._count_workers())
        self.bindings: dict[str, Binding] = {}
        self._lock = threading.Lock()
        self._assign_lock = threading.Lock()
        self.reservations = Reservations()
        self._moves = ThreadPoolExecutor(max_workers=4, thread_name_prefix="vrx-reassign")
        self.reporter: ApiReporter | None = None
        if settings.auth_url:  # the API that checks tokens also keeps the live view of sessions and workers
            self.reporter = ApiReporter(settings.auth_url, settings.auth_service_token, self.directory.loads)

    def start(self) -> None:
        self.directory.start()
        if self.reporter is not None:
            self.reporter.start()

    def close(self) -> None:
        """Stop bridging (worker sessions stay, so clients can resume on a restarted service)."""
        self._moves.shutdown(wait=True)
        for binding in list(self.bindings.values()):
            self.detach(binding)
        if self.reporter is not None:
            self.reporter.close()
        self.directory.close()

    def _count_workers(self) -> None:
        self.metrics.workers.set(len(self.directory.live()))

    # ---- authentication -----------------------------------------------------------------------------------
    def authenticate(self, token: str) -> Operator:
        """The token's operator; raises auth.TokenRefused (counted by reason)."""
        try:
            return self.verifier.verify(token)
        except TokenRefused as exc:
            self.metrics.refusals.labels(f"token_{exc.reason}").inc()
            raise

    # ---- binding -----------------------------------------------------------------------------------------------
    def _bind(self, session_id: str, worker_id: str, operator: Operator, request: Request, sink: Sink) -> Binding:
        claims = ResumeClaims(
            session_id,
            worker_id,
            operator.id,
            request.robot,
            request.task,
            request.mode,
            request.campaign_id,
            issued_at=self.clock(),
        )
        binding = Binding(session_id, worker_id, operator, request, sink, resume_token=self.signer.issue(claims))
        state_tag, event_tag, states = envelope.STATE_TAG, envelope.EVENT_TAG, self.metrics.states
        wrap = envelope.wrap

        def on_state(sample: zenoh.Sample) -> None:
            if binding.active:
                binding.sink.push(wrap(state_tag, sample.payload.to_bytes()), droppable=True)
                states.inc()

        def on_event(sample: zenoh.Sample) -> None:
            if binding.active:
                binding.sink.push(wrap(event_tag, sample.payload.to_bytes()))

        z = self.zenoh
        binding.entities = [
            z.declare_subscriber(keys.session_state(session_id), on_state),
            z.declare_subscriber(keys.session_events(session_id), on_event),
        ]
        # Not express: an express put cost this event loop ~36 us per input (a third of its time at 20 operators),
        # a batched one ~4 us; Zenoh still sends it at once when nothing else waits (late ticks at 20 operators
        # through the gateway: 33-43 % -> 24 %, p99 32-41 -> 27-30 ms).
        binding.input_pub = z.declare_publisher(keys.session_input(session_id))
        return binding

    def _register(self, binding: Binding) -> None:
        with self._lock:
            self.bindings[binding.session_id] = binding
            self.metrics.sessions.set(len(self.bindings))

    def detach(self, binding: Binding, close_on_worker: bool = False) -> None:
        """Stop bridging a session; close_on_worker also ends it on its worker (the operator left for good)."""
        binding.active = False
        with self._lock:
            if self.bindings.get(binding.session_id) is binding:
                del self.bindings[binding.session_id]
            self.metrics.sessions.set(len(self.bindings))
        for undeclare in [*(entity.undeclare for entity in binding.entities), binding.close_input]:
            try:
                undeclare()
            except Exception:
                log.debug("undeclare failed", exc_info=True)
        binding.entities = []
        if close_on_worker and self.directory.is_live(binding.worker_id):
            self.directory.close_session(binding.worker_id, binding.session_id)
        if close_on_worker and self.reporter is not None:
            self.reporter.session_state(binding.session_id, "ended")

    # ---- assignment ------------------------------------------------------------------------------------------
    def open(
        self, operator: Operator, request: Request, sink: Sink, exclude: tuple[str, ...] = (), kind: str = "opened"
    ) -> Binding:
        """A fresh session for request on the least-loaded live worker that can host it; raises SessionRefused."""
        request.check()
        session_id = uuid.uuid4().hex[:20]
        errors: list[str] = []
        asked_at = self.reservations.clock()
        loads = self.directory.loads()
        with self._assign_lock:  # the choice alone: concurrent requests then open on their workers side by side
            try:
                candidates = rank_workers(
                    loads, request.robot, request.task, exclude, self.reservations.pending(asked_at)
                )
            except NoWorker as exc:
                self.metrics.refusals.labels("no_worker").inc()
                raise SessionRefused(str(exc)) from None
            reserved = self.reservations.reserve(candidates[0])
        for i, worker_id in enumerate(candidates):
            if i:
                reserved = self.reservations.reserve(worker_id)
            try:
                binding = self._bind(session_id, worker_id, operator, request, sink)
                reply = self.directory.open_session(worker_id, session_id, operator.id)
            except BaseException:
                self.reservations.cancel(reserved)
                raise
            if reply.ok:
                self.reservations.answered(reserved)
                self._await_routable(session_id)
                self._register(binding)
                self.metrics.assignments.labels(kind).inc()
                if self.reporter is not None:
                    self.reporter.session_opened(session_id, operator.id, request.campaign_id, worker_id)
                log.info(
                    "session assigned",
                    extra={
                        "session_id": session_id,
                        "worker_id": worker_id,
                        "operator_id": operator.id,
                        "task": request.task,
                        "kind": kind,
                    },
                )
                return binding
            self.reservations.cancel(reserved)
            self.detach(binding)
            errors.append(f"{worker_id}: {reply.error}")
        self.metrics.refusals.labels("no_worker").inc()
        raise SessionRefused("no sim-worker took the session: " + "; ".join(errors))

    def _await_routable(self, session_id: str, timeout_s: float = 2.0) -> None:
        """Wait until the new session's control queryable answers through the network: the worker's open reply
        can arrive before its declarations have reached every router, and a start sent then would find nobody."""
        deadline = time.monotonic() + timeout_s
        while not self.directory.hosts(session_id) and time.monotonic() < deadline:
            time.sleep(0.01)

    def resume(self, operator: Operator, resume_token: str, sink: Sink) -> tuple[Binding, bool]:
        """(binding, resumed): the session of the token if it still exists, else a fresh one for its request."""
        try:
            claims = self.signer.read(resume_token, operator.id)
        except ResumeRefused:
            self.metrics.refusals.labels("resume").inc()
            raise
        request = Request(claims.robot, claims.task, claims.mode, claims.campaign_id)
        with self._lock:
            old = self.bindings.get(claims.session_id)
        if old is not None:  # the old connection has not noticed it is gone: this one takes over
            old.sink.rebind(None)
            self.detach(old)
        worker = claims.worker_id
        if not self.directory.is_live(worker):
            self.directory.wait_live(worker, self.settings.resume_wait_s)
        if self.directory.is_live(worker) and self.directory.hosts(claims.session_id):
            binding = self._bind(claims.session_id, worker, operator, request, sink)
            self._register(binding)
            self.metrics.assignments.labels("resumed").inc()
            log.info("session resumed", extra={"session_id": claims.session_id, "worker_id": worker})
            return binding, True
        log.info("session to resume is gone: a fresh one", extra={"session_id": claims.session_id})
        return self.open(operator, request, sink), False

    def _worker_lost(self, worker_id: str) -> None:
        """Liveliness callback (a Zenoh thread): move its sessions on other threads."""
        self._count_workers()
        with self._lock:
            lost = [b for b in self.bindings.values() if b.worker_id == worker_id]
        for binding in lost:
            try:
                self._moves.submit(self._move, binding, worker_id)
            except RuntimeError:  # shutting down
                return

    def _move(self, binding: Binding, worker_id: str) -> None:
        sink = binding.sink
        self.detach(binding)
        if self.reporter is not None:
            self.reporter.session_state(binding.session_id, "lost")
        notice = gateway_pb2.Notice(kind=gateway_pb2.NOTICE_KIND_WORKER_LOST, detail=f"worker {worker_id} is gone")
        sink.push(envelope.server(notice=notice))
        try:
            new = self.open(binding.operator, binding.request, sink, exclude=(worker_id,), kind="reassigned")
        except SessionRefused as exc:
            sink.push(envelope.error(f"worker {worker_id} is gone and no other can take the session: {exc}"))
            sink.rebind(None)
            return
        self.metrics.reassignments.inc()
        sink.rebind(new)
        sink.push(envelope.server(session=new.assigned(resumed=False, reason=f"worker lost: {worker_id}")))
        log.info(
            "session reassigned",
            extra={
                "from_worker": worker_id,
                "to_worker": new.worker_id,
                "old": binding.session_id,
                "new": new.session_id,
            },
        )

    # ---- traffic ----------------------------------------------------------------------------------------------
    def control(self, binding: Binding, request: episode_pb2.ControlRequest) -> bytes:
        """Forward a control request to the session's worker; ServerMessage bytes with its ControlReply."""
        if request.WhichOneof("request") == "start" and not request.start.robot:
            request.start.robot = binding.request.robot
        raw = self.directory.control(binding.session_id, request.SerializeToString(), self.settings.query_timeout_s)
        if raw is None:
            reply = episode_pb2.ControlReply(
                seq=request.seq, ok=False, error=f"worker {binding.worker_id} did not answer: try again"
            )
            raw = reply.SerializeToString()
        return envelope.wrap(envelope.CONTROL_TAG, raw)
