"""Session service: operator auth, assignment of sessions to sim-workers, the WebSocket gateway for browsers and
the embedded Zenoh router of the single-machine default.

Modules: settings (VRX_SESSION_*), auth (token verifiers), resume (resume tokens), assign (the worker directory:
liveliness and load), envelope (the gateway's wire envelope), limits (rate and input checks), metrics, router
(the embedded Zenoh router), service (sessions, assignment, reassignment), gateway (WebSocket connections),
client (a fake headset that speaks the browser's protocol), __main__ (`python -m vrx_session`).
"""
