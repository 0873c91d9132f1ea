"""API: operators, campaigns, trajectories, QA, exports, training runs, dashboard.

Not built yet: see the open issue for this service and docs/architecture.md."""
