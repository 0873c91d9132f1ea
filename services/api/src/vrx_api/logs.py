"""Structured logs: JSON lines on stderr (the sim-worker's formatter), one per request from the app."""

from __future__ import annotations

from vrx_sim.worker.logs import JsonFormatter, configure

__all__ = ["JsonFormatter", "configure"]
