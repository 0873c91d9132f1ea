"""Session service: operator auth, assignment to sim-workers, WebSocket gateway, embedded Zenoh router.

Not built yet: see the open issue for this service and docs/architecture.md."""
