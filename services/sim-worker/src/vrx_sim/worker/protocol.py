"""The worker-level protocol beside vrx_schemas.keys: opening and closing a session on a worker.

A request is a Zenoh get on ``keys.worker_sessions(worker_id, verb)`` with selector parameters, and its reply is
a vrx.v1.ControlReply:

    vrx/workers/<worker_id>/sessions/open?session_id=<id>;operator_id=<op>   -> ControlReply{ok, error}
    vrx/workers/<worker_id>/sessions/close?session_id=<id>                  -> ControlReply{ok, error, episode_id}

Session ids are given by the caller (the session service assigns them); an open of a session the worker hosts
already is answered ok (a retry after a lost reply), so opening is idempotent.
"""

from __future__ import annotations

from typing import Literal

from vrx.v1 import episode_pb2
from vrx_schemas import keys

SessionVerb = Literal["open", "close"]
SESSION_ID = "session_id"
OPERATOR_ID = "operator_id"

# ControlMode of a StartEpisode -> the session's control mode name (unspecified: handheld controllers).
MODE_NAMES: dict[int, str] = {
    episode_pb2.CONTROL_MODE_UNSPECIFIED: "controller",
    episode_pb2.CONTROL_MODE_CONTROLLER: "controller",
    episode_pb2.CONTROL_MODE_POSTURE: "posture",
    episode_pb2.CONTROL_MODE_HANDLE: "handle",
    episode_pb2.CONTROL_MODE_HYBRID: "hybrid",
}
MODES: dict[str, int] = {
    "controller": episode_pb2.CONTROL_MODE_CONTROLLER,
    "posture": episode_pb2.CONTROL_MODE_POSTURE,
    "handle": episode_pb2.CONTROL_MODE_HANDLE,
    "hybrid": episode_pb2.CONTROL_MODE_HYBRID,
}

# Event kinds that end an episode: the outcome, published on keys.session_events(session_id).
OUTCOME_KINDS = frozenset(
    {episode_pb2.EVENT_KIND_SUCCEEDED, episode_pb2.EVENT_KIND_FAILED, episode_pb2.EVENT_KIND_ENDED}
)


def worker_session_key(worker_id: str, verb: SessionVerb) -> str:
    """The key of a worker's open/close queryable (spelled in vrx_schemas.keys)."""
    return keys.worker_sessions(worker_id, verb)


def session_selector(worker_id: str, verb: SessionVerb, session_id: str, operator_id: str = "") -> str:
    """The selector of an open/close request (ids are checked as keys.py checks them)."""
    keys.session_input(session_id)  # raises ValueError for an id a key cannot hold
    params = f"{SESSION_ID}={session_id}"
    if operator_id:
        if any(c in operator_id for c in ";=&#?"):
            raise ValueError(f"operator id {operator_id!r} may not contain any of ; = & # ?")
        params += f";{OPERATOR_ID}={operator_id}"
    return f"{worker_session_key(worker_id, verb)}?{params}"
