"""Replay worker: kinematic replay of trajectories into RGB-D datasets and exporters.

Not built yet: see the open issue for this service and docs/architecture.md."""
