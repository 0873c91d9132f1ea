"""API: operators, campaigns, sessions, trajectories (registration, QA, downloads), datasets, exports, training
runs and the worker pool; the only writer of the database and the one place that enqueues replay work.

Entry point ``python -m vrx_api`` (settings ``VRX_API_*``, see ``settings``); the app is built by
``app.create_app``; one module per resource under ``routes``; the outbox dispatcher in ``queue``."""
