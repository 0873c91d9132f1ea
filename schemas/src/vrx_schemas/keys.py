"""Zenoh key expressions: the only module that spells them. Everything else calls these functions."""

from __future__ import annotations

import re

ROOT = "vrx"
_ID = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def _checked(kind: str, ident: str) -> str:
    if not _ID.match(ident):
        raise ValueError(f"{kind} id {ident!r} must be 1-64 characters of letters, digits, '_' or '-'")
    return ident


def session_input(session_id: str) -> str:
    """Operator input for one session (client -> worker)."""
    return f"{ROOT}/session/{_checked('session', session_id)}/input"


def session_state(session_id: str) -> str:
    """Rendering state of one session (worker -> clients)."""
    return f"{ROOT}/session/{_checked('session', session_id)}/state"


def session_control(session_id: str) -> str:
    """Control requests of one session: start, reset, end episode (queryable on the worker)."""
    return f"{ROOT}/session/{_checked('session', session_id)}/control"


def session_events(session_id: str) -> str:
    """Episode events of one session (worker -> session service, clients)."""
    return f"{ROOT}/session/{_checked('session', session_id)}/events"


def worker_liveliness(worker_id: str) -> str:
    """Liveliness token a sim-worker holds while it is alive."""
    return f"{ROOT}/workers/{_checked('worker', worker_id)}"


def worker_load(worker_id: str) -> str:
    """Queryable that describes a worker's capacity and load."""
    return f"{ROOT}/workers/{_checked('worker', worker_id)}/load"


def worker_sessions(worker_id: str, verb: str) -> str:
    """Queryable of a worker that opens or closes sessions on it (verb: 'open' or 'close')."""
    if verb not in ("open", "close"):
        raise ValueError(f"verb must be 'open' or 'close', not {verb!r}")
    return f"{ROOT}/workers/{_checked('worker', worker_id)}/sessions/{verb}"


ALL_WORKERS = f"{ROOT}/workers/*"
ALL_WORKER_LOADS = f"{ROOT}/workers/*/load"
"""Every worker's load queryable: one get collects the load of the whole pool."""


def worker_id_of(key: str) -> str:
    """The worker id in a key of the vrx/workers/<id>[/...] family (a liveliness token or a load reply)."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT or parts[1] != "workers":
        raise ValueError(f"{key!r} is not a worker key (vrx/workers/<id>...)")
    return _checked("worker", parts[2])
