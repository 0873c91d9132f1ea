"""Trainer: MoE-LSTM behaviour cloning and LeRobot policies, evaluation campaigns.

Not built yet: see the open issue for this service and docs/architecture.md."""
