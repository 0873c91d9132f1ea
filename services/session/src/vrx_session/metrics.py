"""Prometheus metrics of the session service, in a registry of its own (served on /metrics)."""

from __future__ import annotations

from dataclasses import dataclass, field

from prometheus_client import CollectorRegistry, Counter, Gauge, generate_latest

from vrx_session.limits import REASONS


@dataclass
class Metrics:
    registry: CollectorRegistry = field(default_factory=CollectorRegistry)

    def __post_init__(self) -> None:
        r = self.registry
        self.connections = Gauge("vrx_session_connections", "Open WebSocket connections.", registry=r)
        self.sessions = Gauge("vrx_session_sessions", "Sessions bound to a connection now.", registry=r)
        self.workers = Gauge("vrx_session_workers_live", "Sim-workers with a liveliness token.", registry=r)
        self.assignments = Counter(
            "vrx_session_assignments", "Sessions assigned to a worker.", ["kind"], registry=r
        )  # kind: opened, resumed, reassigned
        self.reassignments = Counter(
            "vrx_session_reassignments", "Sessions moved to another worker after a worker loss.", registry=r
        )
        self.refusals = Counter("vrx_session_refusals", "Requests refused.", ["reason"], registry=r)
        self.rejected = Counter(
            "vrx_session_rejected_messages", "Client messages rejected, by reason.", ["reason"], registry=r
        )
        self.inputs = Counter("vrx_session_inputs_forwarded", "Operator inputs forwarded to workers.", registry=r)
        self.states = Counter("vrx_session_states_sent", "Session states sent to clients.", registry=r)
        self.states_dropped = Counter(
            "vrx_session_states_dropped", "States not sent because a client's queue was full.", registry=r
        )
        for reason in REASONS:
            self.rejected.labels(reason)
        for kind in ("opened", "resumed", "reassigned"):
            self.assignments.labels(kind)

    def render(self) -> bytes:
        return generate_latest(self.registry)

    def value(self, name: str, **labels: str) -> float:
        """Current value of a sample (tests and health): value('vrx_session_rejected_messages_total', reason=...)."""
        v = self.registry.get_sample_value(name, labels or None)
        return 0.0 if v is None else v
